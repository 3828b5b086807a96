//! A session's index, and the records it is made of: what a recording
//! writes once at its end (`tandem.index`), so that a replay of an
//! hour-long file lists and jumps to its events without reading the file;
//! the part of a session in parts; and who did what. Plain data, read by
//! the replay ([`crate::session::replay`]) and the channels
//! ([`crate::session::topics`]) alike.

use serde::{Deserialize, Serialize};

use crate::flow::calls::{Call, PackedCalls};
use crate::flow::itvt::{Event, Mode, Tree};
use crate::protocol::study::{LoggedNote, Note, Study};
use crate::protocol::trial::{LoggedMark, TrialMark};

/// A decision with the session time it was made at.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Decision {
    /// Session time (s).
    pub session_s: f64,
    /// Which trial of the session (0 is the first).
    pub trial: usize,
    pub event: Event,
}

/// The mode and tree from a session time on.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ModeSpan {
    pub session_s: f64,
    pub tree: Tree,
    pub mode: Mode,
}

/// The name of the MCAP metadata record that indexes a session: what a
/// replay needs before any message (every decision, each trial's start).
pub const INDEX_METADATA: &str = "tandem.index";

/// A session's index: small (decisions are rare), written once at the end
/// of a recording so that a replay of an hour-long file can list and jump
/// to its events without reading the file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SessionIndex {
    /// Session time (s) at which each trial starts.
    pub trial_starts: Vec<f64>,
    pub decisions: Vec<Decision>,
    /// Who did what, in order (sessions recorded before 0.1 have none).
    #[serde(default)]
    pub actions: Vec<Logged>,
    /// The researchers' notes, in session-time order (older sessions have none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub notes: Vec<LoggedNote>,
    /// The trials' starts, ends and failure marks, in session-time order
    /// (older sessions have none).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub trials: Vec<LoggedMark>,
    /// The study the session belongs to, as last set while recording;
    /// a sidecar `<id>.study.json` written after the fact overrides it
    /// (`tandem serve`'s `PUT /api/sessions/{id}/study`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub study: Option<Study>,
    /// Where this file lies in a session recorded in parts; `None` for a
    /// session in one file. Its trial starts are the whole session's so
    /// far (a trial may have begun in an earlier part), its decisions and
    /// actions its own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub part: Option<SessionPart>,
}

/// A part of a session that rolled over into several files (`tandem serve
/// --session-part-s`). Every part is a complete MCAP file that opens on
/// its own, and all are on the session's one clock: a part's log times go
/// on from the one before, and its session times count from the first
/// part's start ([`SessionPart::origin_unix_ns`]), so that a part that
/// starts an hour in shows 3600 s. A part ends after a state frame; the
/// next begins with the session's config (with the thresholds of that
/// moment) and goes on with the calls into the flow where they were, in
/// the middle of a trial as like as not: re-running a part feeds the
/// calls of every part before it first ([`SessionPart::previous`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SessionPart {
    /// The session's id: its first part's.
    pub session: String,
    /// This part's number, from 1.
    pub number: u32,
    /// The id of the part before this one (in the same folder).
    pub previous: Option<String>,
    /// The session clock's zero (Unix epoch ns): the first part's config's
    /// log time.
    pub origin_unix_ns: u64,
    /// Where this part begins on the session clock (s): the time of the
    /// last frame of the part before (0 for the first).
    pub from_s: f64,
    /// When each trial before this part began (s): the part's decisions
    /// are numbered by the session's trials.
    #[serde(default)]
    pub trial_starts: Vec<f64>,
}

impl SessionPart {
    /// The part a `/tandem/config` message names, if any.
    pub fn of_config(data: &[u8]) -> Result<Option<SessionPart>, serde_json::Error> {
        #[derive(Deserialize)]
        struct PartOf {
            #[serde(default)]
            part: Option<SessionPart>,
        }
        Ok(serde_json::from_slice::<PartOf>(data)?.part)
    }

    /// Whether a decision at `session_s` of a re-run from the session's
    /// start belongs to this part, not to one before it. The part before
    /// ended with a frame at [`SessionPart::from_s`], and everything of
    /// that moment (its calls, its events) came before the frame, so it is
    /// that part's; everything later is this part's or a later one's.
    pub fn holds(&self, session_s: f64) -> bool {
        self.number <= 1 || session_s > self.from_s
    }

    /// A re-run from the session's start, cut to this part: its decisions
    /// within the part, and its modes from the one the part opens in.
    pub fn window(&self, decisions: &[Decision], modes: &[ModeSpan]) -> (Vec<Decision>, Vec<ModeSpan>) {
        let decisions = decisions.iter().filter(|d| self.holds(d.session_s)).cloned().collect();
        let opening = modes.iter().rposition(|m| !self.holds(m.session_s));
        let modes = modes[opening.unwrap_or(0)..]
            .iter()
            .map(|m| ModeSpan { session_s: m.session_s.max(self.from_s), ..*m })
            .collect();
        (decisions, modes)
    }
}

/// `/tandem/actions`: a command that took effect, and who sent it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Action {
    /// Sample time of the newest frame when it took effect (s, the trial's clock).
    pub t: f64,
    /// The protocol's command type: `estop`, `resume`, `reset_trial`,
    /// `sim_control`, `set_system`.
    pub command: String,
    /// What it set, where the type alone does not say (`set_system`: the system).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
    /// `operator@127.0.0.1:50123`, `observer@...`.
    pub by: String,
}

impl Action {
    /// As the event log shows it: `estop by observer@127.0.0.1:50123`.
    pub fn describe(&self) -> String {
        match &self.detail {
            Some(detail) => format!("{} {detail} by {}", self.command, self.by),
            None => format!("{} by {}", self.command, self.by),
        }
    }
}

/// An action at its session time (s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Logged {
    pub session_s: f64,
    pub action: Action,
}

impl SessionIndex {
    /// Notes a recorded batch (a trial may start in it).
    pub fn note_batch(&mut self, batch: &PackedCalls) {
        if batch.calls.contains(&(Call::Start as u8)) {
            self.trial_starts.push(batch.trial_start_s);
        }
    }

    /// Notes a recorded note at session time `session_s`.
    pub fn add_note(&mut self, session_s: f64, note: &Note) {
        self.notes.push(LoggedNote { session_s, note: note.clone() });
    }

    /// Notes a recorded trial mark at session time `session_s`.
    pub fn add_mark(&mut self, session_s: f64, mark: &TrialMark) {
        self.trials.push(LoggedMark { session_s, mark: mark.clone() });
    }

    /// Notes a recorded action at session time `session_s`.
    pub fn note_action(&mut self, session_s: f64, action: &Action) {
        self.actions.push(Logged { session_s, action: action.clone() });
    }

    /// Notes a recorded event of the current trial.
    pub fn note_event(&mut self, event: &Event) {
        let trial = self.trial_starts.len().saturating_sub(1);
        let session_s = self.trial_starts.last().copied().unwrap_or(0.0) + event.t;
        self.decisions.push(Decision { session_s, trial, event: event.clone() });
    }
}
