//! [`SessionClock`]: where each message of a session goes on its one clock.
//!
//! The cell's times are trial times: each simulated trial counts from 0.
//! The session clock keeps counting across trials: session time is the
//! trial's start on the session clock plus the trial time, and a trial
//! time smaller than the last one seen starts a new trial. A message's log
//! time is the session's start (Unix epoch ns) plus its session time, so
//! that tools that show wall-clock times (Foxglove) show when it happened.
//!
//! Three kinds of message take their session time three ways:
//! - a sample of the trial ([`SessionClock::trial`]) at its own time, and
//!   it may start a new trial;
//! - a change (a threshold change, a command: [`SessionClock::change`]) at
//!   its own time or the latest trial time, whichever is later, and never
//!   the start of a trial. A threshold change is stamped with the control
//!   thread's time when it took effect, before the flow calls of that
//!   moment are handed on: taken as a trial time, their earlier times would
//!   read as a new trial, and the session clock would leap ahead;
//! - a note ([`SessionClock::note`]) at the moment it is about, which may
//!   be a little before the newest message, never in an earlier trial.
//!
//! A session in parts has one clock: a part begins where the last frame of
//! the part before it was ([`SessionClock::next_part`]), and nothing in a
//! part is logged before its start ([`SessionClock::in_part`]).

/// A chunk holds at most this much session time (s): a live session's
/// recorder closes one every wall-clock second anyway (and syncs it), and
/// a faster simulation gets the same layout, so that its seeks read what a
/// real session's do.
pub const CHUNK_S: f64 = 1.0;

/// The session clock of one open file.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct SessionClock {
    /// The session clock's zero, in Unix epoch ns.
    origin_ns: u64,
    /// Session time at the start of the current trial (s).
    trial_start_s: f64,
    /// The last trial time seen (s): a smaller one means a new trial.
    last_trial_t: f64,
    /// Where this file begins on the session clock (s): 0, or a later
    /// part's start.
    from_s: f64,
    /// The latest session time logged (s).
    latest_s: f64,
    /// Where the open chunk began (s): a chunk is closed every [`CHUNK_S`]
    /// of session time, so a session simulated at 100 times real time has
    /// the chunks of a real one.
    chunk_from_s: f64,
    /// The session time of the last frame written (s): a part ends there.
    last_frame_s: f64,
}

impl SessionClock {
    /// A session's first file, whose clock starts at `origin_ns`.
    pub(super) fn new(origin_ns: u64) -> SessionClock {
        SessionClock {
            origin_ns,
            trial_start_s: 0.0,
            last_trial_t: 0.0,
            from_s: 0.0,
            latest_s: 0.0,
            chunk_from_s: 0.0,
            last_frame_s: 0.0,
        }
    }

    /// The clock of the session's next part: the same zero and trial, from
    /// this part's last frame.
    pub(super) fn next_part(&self) -> SessionClock {
        let from_s = self.last_frame_s;
        SessionClock { from_s, latest_s: from_s, chunk_from_s: from_s, last_frame_s: from_s, ..self.clone() }
    }

    /// Session time (s) of a trial time `t`, noticing a new trial.
    pub(super) fn trial(&mut self, t: f64) -> f64 {
        if t + 1e-9 < self.last_trial_t {
            // After everything logged so far: a change stamped after the
            // trial's last sample (its end mark) stays before the next.
            self.trial_start_s = (self.trial_start_s + self.last_trial_t).max(self.latest_s);
        }
        self.last_trial_t = t;
        self.trial_start_s + t
    }

    /// Session time (s) of a change stamped `t`.
    pub(super) fn change(&self, t: f64) -> f64 {
        self.trial_start_s + t.max(self.last_trial_t)
    }

    /// Session time (s) of a note about the moment `t`.
    pub(super) fn note(&self, t: f64) -> f64 {
        (self.trial_start_s + t.min(self.last_trial_t)).max(self.from_s)
    }

    /// Session time at the start of the current trial (s).
    pub(super) fn trial_start_s(&self) -> f64 {
        self.trial_start_s
    }

    /// Where this file begins on the session clock (s).
    pub(super) fn start_s(&self) -> f64 {
        self.from_s
    }

    /// `session_s`, or the part's start if it is earlier.
    pub(super) fn in_part(&self, session_s: f64) -> f64 {
        session_s.max(self.from_s)
    }

    /// The log time (Unix epoch ns) of session time `session_s`.
    pub(super) fn log_time(&self, session_s: f64) -> u64 {
        self.origin_ns + (session_s.max(0.0) * 1e9).round() as u64
    }

    /// The session clock's zero (Unix epoch ns).
    pub(super) fn origin_ns(&self) -> u64 {
        self.origin_ns
    }

    /// Whether a message at `session_s` belongs in a new chunk.
    pub(super) fn chunk_due(&self, session_s: f64) -> bool {
        session_s >= self.chunk_from_s + CHUNK_S
    }

    /// A message was logged at `session_s`.
    pub(super) fn logged(&mut self, session_s: f64) {
        self.latest_s = self.latest_s.max(session_s);
    }

    /// The open chunk was closed: the next one begins at the latest time.
    pub(super) fn chunk_closed(&mut self) {
        self.chunk_from_s = self.latest_s;
    }

    /// A frame was written at `session_s`.
    pub(super) fn frame(&mut self, session_s: f64) {
        self.last_frame_s = session_s;
    }

    /// How much session time this file holds, to its last frame (s).
    pub(super) fn part_span_s(&self) -> f64 {
        self.last_frame_s - self.from_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trials_follow_one_another_and_changes_never_start_one() {
        let mut clock = SessionClock::new(1_000_000_000);
        assert_eq!(clock.trial(0.5), 0.5);
        assert_eq!(clock.trial(2.0), 2.0);
        assert_eq!(clock.change(1.0), 2.0, "a change stamped earlier goes at the latest trial time");
        assert_eq!(clock.note(1.0), 1.0, "a note goes at the moment it is about");
        assert_eq!(clock.trial(0.25), 2.25, "a smaller trial time starts the next trial");
        assert_eq!(clock.trial_start_s(), 2.0);
        assert_eq!(clock.log_time(2.25), 1_000_000_000 + 2_250_000_000);
    }

    #[test]
    fn a_trial_starts_after_the_end_mark_stamped_after_the_last_sample() {
        let mut clock = SessionClock::new(0);
        let sample = clock.trial(0.004);
        clock.logged(sample);
        // The end mark comes 6 ms after the last sample (no frame between).
        let end = clock.change(0.010);
        clock.logged(end);
        assert_eq!(end, 0.010);
        let start = clock.trial(0.0);
        assert!(start >= end, "the next trial starts at {start}, after the end at {end}");
    }

    #[test]
    fn a_part_goes_on_from_the_last_frame_on_the_same_clock() {
        let mut clock = SessionClock::new(7);
        clock.trial(3.0);
        clock.frame(3.0);
        let next = clock.next_part();
        assert_eq!((next.start_s(), next.part_span_s(), next.origin_ns()), (3.0, 0.0, 7));
        assert_eq!(next.in_part(2.0), 3.0, "nothing before the part's start");
        assert_eq!(next.note(1.0), 3.0);
        assert!(!next.chunk_due(3.0) && next.chunk_due(3.0 + CHUNK_S));
    }
}
