//! The player: opens a session, reads its state frames into the cache
//! (two seconds of session time a window), and moves the cursor: seeks,
//! playback, following a live session. Its state is [`super::state`].
//!
//! A seek shows its frame first, read from the [`MOMENT_NS`] under the
//! cursor (a chunk or two), then reads its window and the history behind
//! it. The page has one thread, so history that a newer seek has left
//! behind is abandoned before it is unpacked: measured on a generated hour
//! (`--bench replay`, 60 seeks), seeks went from p50 54 / p95 139 ms to
//! p50 41 / p95 109 ms.

use std::rc::Rc;

use leptos::prelude::*;
use tandem_shared::protocol::PROTOCOL_VERSION;
use tandem_shared::protocol::{Hello, Role, StateFrame, ThresholdRange};
use tandem_shared::session::topics;

use super::state::{Cache, Calls, HISTORY_NS, MAX_TICK_MS, MOMENT_NS, Opened, RecordedConfig, Replay, TICK, WINDOW_NS};
use crate::perf;
use crate::recording::{Recording, Source, fetch_text};

/// The state frames of `/tandem/state` messages, by log time (a message
/// that does not parse is left out).
fn state_frames(messages: Vec<crate::recording::Message>) -> Vec<(u64, StateFrame)> {
    messages.into_iter().filter_map(|m| serde_json::from_slice(&m.data).ok().map(|f| (m.log_time, f))).collect()
}

/// What a replay does once its session is open.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Then {
    Stay,
    /// Follow its live end.
    Follow,
    /// Put the cursor at this session ns (a link to a trial's start).
    Seek(u64),
}

impl Replay {
    pub(super) fn open(self, source: Source, name: String) {
        self.open_then(source, name, Then::Stay);
    }

    /// Opens a session, then does `then`.
    pub(super) fn open_then(self, source: Source, name: String, then: Then) {
        let started = perf::now_ms();
        self.playing.set(false);
        self.following.set(false);
        self.whatif.set(None);
        self.generation.update_value(|g| *g += 1);
        self.calls.set_value(Calls::default());
        self.error.set(None);
        self.busy.set(Some(format!("opening {name}")));
        leptos::task::spawn_local(async move {
            match self.load(source, name).await {
                Ok(()) => {
                    perf::record("replay_open_ms", perf::now_ms() - started);
                    // performance.now() counts from the page's navigation.
                    perf::record("replay_first_frame_since_load_ms", perf::now_ms());
                    match then {
                        Then::Stay => {}
                        Then::Follow => self.follow(true),
                        Then::Seek(ns) => self.seek(ns),
                    }
                }
                Err(e) => self.error.set(Some(e)),
            }
            self.busy.set(None);
        });
    }

    pub(super) async fn load(self, source: Source, name: String) -> Result<(), String> {
        let recording = Rc::new(Recording::open(source).await?);
        let config = recording.messages(&[topics::CONFIG], 0, recording.start_ns + 1).await?;
        let config: RecordedConfig = config
            .first()
            .ok_or("the session has no /tandem/config message")
            .and_then(|m| serde_json::from_slice(&m.data).map_err(|_| "its /tandem/config does not parse"))?;
        self.link.hello.set(Some(Hello {
            protocol: PROTOCOL_VERSION,
            role: Role::Observer,
            simulated: config.simulated,
            workcell: config.layout,
            trees: config.trees,
            thresholds: config.thresholds,
            threshold_ranges: ThresholdRange::all(),
            state_rate_hz: 30.0,
            study: None,
            system: config.system,
            study_progress: None,
        }));
        self.opened.set(Some(Opened {
            name,
            start_ns: recording.start_ns,
            end_ns: recording.end_ns,
            size: recording.size(),
            indexed: recording.indexed(),
            trial_starts: recording.index.trial_starts.clone(),
            decisions: recording.index.decisions.clone(),
            actions: recording.index.actions.clone(),
            notes: recording.index.notes.clone(),
            trials: recording.index.trials.clone(),
            recorded_thresholds: config.thresholds,
            part: recording.index.part.clone(),
        }));
        self.live.set(recording.live);
        let start = recording.start_ns;
        // A later part begins with the config, a frame period before its
        // first frame (the part before ended with the frame of that
        // moment): it opens at that first frame.
        let first_frame = match recording.index.part.as_ref().filter(|p| p.number > 1) {
            Some(_) => {
                recording.messages(&[topics::STATE], start, start + MOMENT_NS).await?.first().map(|m| m.log_time)
            }
            None => None,
        };
        self.recording.set_value(Some(recording));
        self.cache.set_value(Cache::default());
        self.seek_now(first_frame.unwrap_or(start)).await
    }

    /// Starts or stops following a live session's end; starting jumps there.
    pub(super) fn follow(self, on: bool) {
        self.following.set(on);
        if on {
            self.playing.set(false);
            self.refresh();
        }
    }

    /// Opens the newer view of a live session (one at a time): the index
    /// and the end grow, the window the old end fell in is read again, and
    /// a following cursor moves to the new end; a followed session that
    /// rolls over is followed into its next part. Called every second.
    pub(super) fn refresh(self) {
        if !self.live.get_untracked() || self.refreshing.get_value() {
            return;
        }
        self.refreshing.set_value(true);
        leptos::task::spawn_local(async move {
            if let Err(e) = self.refresh_now().await {
                self.error.set(Some(e));
            }
            self.refreshing.set_value(false);
        });
    }

    async fn refresh_now(self) -> Result<(), String> {
        let Some(old) = self.recording() else { return Ok(()) };
        let recording = Rc::new(Recording::open(old.source().clone()).await?);
        let still_open = self.recording().is_some_and(|now| Rc::ptr_eq(&now, &old));
        if !still_open {
            return Ok(()); // another session was opened meanwhile
        }
        let finished = old.live && !recording.live;
        if recording.size() > old.size() || finished {
            let stale = self.window_of(old.end_ns);
            self.cache.update_value(|c| c.loaded.retain(|w| *w < stale));
            self.opened.update(|o| {
                if let Some(o) = o {
                    o.end_ns = recording.end_ns;
                    o.size = recording.size();
                    o.trial_starts = recording.index.trial_starts.clone();
                    o.decisions = recording.index.decisions.clone();
                    o.actions = recording.index.actions.clone();
                    o.notes = recording.index.notes.clone();
                    o.trials = recording.index.trials.clone();
                    o.part = recording.index.part.clone();
                }
            });
            if recording.live != self.live.get_untracked() {
                self.live.set(recording.live); // the session has finished
            }
            self.recording.set_value(Some(recording.clone()));
        }
        // A session that rolled over goes on in its next part: a page
        // following it goes on there.
        if finished && self.following.get_untracked() {
            return self.follow_into_next_part(&recording).await;
        }
        if self.following.get_untracked() {
            self.seek_now(recording.end_ns).await?;
        }
        Ok(())
    }

    /// Opens and follows the part that goes on from `finished`, if the
    /// server lists one (else the page stays at the finished end).
    async fn follow_into_next_part(self, finished: &Recording) -> Result<(), String> {
        let Source::Server { id } = finished.source() else { return Ok(()) };
        let listed = fetch_text("/api/sessions").await?;
        let listed: Vec<super::ListedSession> = serde_json::from_str(&listed).map_err(|e| e.to_string())?;
        let next = listed.into_iter().find(|s| s.part.as_ref().and_then(|p| p.previous.as_ref()) == Some(id));
        if let Some(next) = next {
            self.open_then(Source::Server { id: next.id.clone() }, next.id, Then::Follow);
        }
        Ok(())
    }

    pub(super) fn window_of(self, ns: u64) -> u64 {
        let start = self.opened.with_untracked(|o| o.as_ref().map_or(0, |o| o.start_ns));
        ns.saturating_sub(start) / WINDOW_NS
    }

    /// Reads the frames of the [`MOMENT_NS`] up to `ns` into the cache,
    /// without marking a window read; true when one was found.
    async fn read_moment(self, ns: u64) -> Result<bool, String> {
        let Some(recording) = self.recording() else { return Ok(false) };
        let messages = recording.messages(&[topics::STATE], ns.saturating_sub(MOMENT_NS), ns + 1).await?;
        let frames = state_frames(messages);
        let found = !frames.is_empty();
        self.cache.update_value(|c| c.frames.extend(frames));
        Ok(found)
    }

    /// Reads one window of frames, unless it is cached or on its way.
    pub(super) async fn ensure_window(self, window: u64) -> Result<(), String> {
        self.ensure_window_while(window, &|| true).await
    }

    /// Reads one window of frames while the views need it: while it lies in
    /// the history of the cursor, wherever a newer seek has moved it (see
    /// [`Recording::messages_while`]). A window left unread stays unread.
    pub(super) async fn ensure_window_near_cursor(self, window: u64) -> Result<(), String> {
        let near_cursor = move || {
            let cursor = self.cursor_ns.get_untracked();
            (self.window_of(cursor.saturating_sub(HISTORY_NS))..=self.window_of(cursor)).contains(&window)
        };
        self.ensure_window_while(window, &near_cursor).await
    }

    async fn ensure_window_while(self, window: u64, wanted: &dyn Fn() -> bool) -> Result<(), String> {
        let needed = self.cache.with_value(|c| !c.loaded.contains(&window) && !c.loading.contains(&window));
        let Some(recording) = self.recording().filter(|_| needed) else { return Ok(()) };
        self.cache.update_value(|c| {
            c.loading.insert(window);
        });
        let from = recording.start_ns + window * WINDOW_NS;
        let messages = recording.messages_while(&[topics::STATE], from, from + WINDOW_NS, wanted).await;
        self.cache.update_value(|c| {
            c.loading.remove(&window);
        });
        let Some(messages) = messages? else { return Ok(()) };
        let frames = state_frames(messages);
        self.cache.update_value(|c| {
            c.frames.extend(frames);
            c.loaded.insert(window);
        });
        Ok(())
    }

    /// Moves the cursor and shows the frame there as soon as its window is
    /// read; the 30 s of history behind it follow. This is the user's seek:
    /// it stops following a live session's end.
    pub(super) fn seek(self, ns: u64) {
        self.following.set(false);
        leptos::task::spawn_local(async move {
            if let Err(e) = self.seek_now(ns).await {
                self.error.set(Some(e));
            }
        });
    }

    pub(super) async fn seek_now(self, ns: u64) -> Result<(), String> {
        let started = perf::now_ms();
        let ns = self.clamp(ns);
        self.cursor_ns.set(ns);
        let window = self.window_of(ns);
        let cached = self.cache.with_value(|c| c.loaded.contains(&window));
        // The frame first, from the chunk under the cursor; its whole
        // window only if that moment holds none (a gap in the session).
        if !cached && !self.read_moment(ns).await? {
            self.ensure_window(window).await?;
        }
        let read = perf::now_ms();
        self.show(ns, true);
        let shown = perf::now_ms();
        perf::record("replay_seek_read_ms", read - started);
        perf::record("replay_seek_show_ms", shown - read);
        perf::record("replay_seek_ms", shown - started);
        perf::count("replay_seeks");
        // The window and the history behind it, while the cursor stays: a
        // newer seek (or playback) that has moved on stops them.
        self.ensure_window_near_cursor(window).await?;
        let first = self.window_of(ns.saturating_sub(HISTORY_NS));
        for window in (first..self.window_of(ns)).rev() {
            if self.cursor_ns.get_untracked() != ns {
                return Ok(());
            }
            self.ensure_window_near_cursor(window).await?;
        }
        if self.cursor_ns.get_untracked() == ns {
            self.show(ns, true);
        }
        Ok(())
    }

    pub(super) fn clamp(self, ns: u64) -> u64 {
        self.opened.with_untracked(|o| o.as_ref().map_or(ns, |o| ns.clamp(o.start_ns, o.end_ns)))
    }

    /// Hands the views the frame at `ns` (the last one at or before it):
    /// `fresh` rebuilds the history behind it, otherwise the frames since
    /// the last one shown are added.
    pub(super) fn show(self, ns: u64, fresh: bool) {
        let from = match (fresh, self.shown_ns.get_value()) {
            (false, Some(shown)) if shown <= ns => shown + 1,
            _ => ns.saturating_sub(HISTORY_NS),
        };
        let (frames, newest) = self.cache.with_value(|c| {
            let range = c.frames.range(from..=ns);
            (range.clone().map(|(_, f)| f.clone()).collect::<Vec<_>>(), range.last().map(|(k, _)| *k))
        });
        if newest.is_some() {
            self.shown_ns.set_value(newest);
        }
        self.link.show_frames(frames, from == ns.saturating_sub(HISTORY_NS));
        // Log times are whole nanoseconds: a microsecond of slack keeps in
        // the log what a jump to it lands on.
        let session_s = ns as f64 / 1e9 + 1e-6;
        let events = self.opened.with_untracked(|o| {
            o.as_ref().map_or_else(Vec::new, |o| {
                let upto = o.decisions.partition_point(|d| d.session_s <= session_s);
                o.decisions[upto.saturating_sub(200)..upto].iter().map(|d| d.event.clone()).collect()
            })
        });
        self.link.events.set(events);
        let actions = self.opened.with_untracked(|o| {
            o.as_ref().map_or_else(Vec::new, |o| {
                let upto = o.actions.partition_point(|a| a.session_s <= session_s);
                o.actions[upto.saturating_sub(200)..upto].iter().map(|a| (a.action.t, a.action.describe())).collect()
            })
        });
        self.link.actions.set(actions);
        let notes = self.opened.with_untracked(|o| {
            o.as_ref().map_or_else(Vec::new, |o| {
                let upto = o.notes.partition_point(|n| n.session_s <= session_s);
                o.notes[upto.saturating_sub(200)..upto].iter().map(|n| (n.note.t, n.note.describe())).collect()
            })
        });
        self.link.notes.set(notes);
        perf::record("replay_frames_cached", self.cache.with_value(|c| c.frames.len()) as f64);
        if let Some(r) = self.recording() {
            perf::record("replay_fetched_bytes", r.fetched.get() as f64);
        }
    }

    /// One playback tick: the cursor moves by the wall time since the last
    /// tick (by the page's clock, at most [`MAX_TICK_MS`]) times the speed.
    pub(super) fn tick(self) {
        let now_ms = perf::now_ms();
        if !self.playing.get_untracked() {
            self.last_tick_ms.set_value(None);
            return;
        }
        let wall_ms = self
            .last_tick_ms
            .get_value()
            .map_or(TICK.as_secs_f64() * 1e3, |last| (now_ms - last).clamp(0.0, MAX_TICK_MS));
        self.last_tick_ms.set_value(Some(now_ms));
        let end = self.opened.with_untracked(|o| o.as_ref().map_or(0, |o| o.end_ns));
        let advance = (wall_ms * 1e6 * self.speed.get_untracked()) as u64;
        let ns = (self.cursor_ns.get_untracked() + advance).min(end);
        self.cursor_ns.set(ns);
        if ns >= end {
            self.playing.set(false);
        }
        let window = self.window_of(ns);
        leptos::task::spawn_local(async move {
            // This window, and the next one before it is needed.
            for w in [window, window + 1] {
                if let Err(e) = self.ensure_window(w).await {
                    self.error.set(Some(e));
                }
            }
        });
        self.show(ns, false);
    }

    /// To the next frame after the cursor.
    pub(super) fn step(self) {
        self.playing.set(false);
        self.following.set(false);
        leptos::task::spawn_local(async move {
            let cursor = self.cursor_ns.get_untracked();
            for _ in 0..2 {
                let next = self.cache.with_value(|c| c.frames.range(cursor + 1..).next().map(|(k, _)| *k));
                if let Some(next) = next {
                    self.cursor_ns.set(next);
                    self.show(next, false);
                    return;
                }
                if let Err(e) = self.ensure_window(self.window_of(cursor) + 1).await {
                    self.error.set(Some(e));
                }
            }
        });
    }
}
