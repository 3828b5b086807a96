//! The player: the open session, a cache of its state frames (two seconds
//! of session time a window), the cursor and playback, and the what-if run
//! of the whole session. The components read it through signals.
//!
//! A seek shows its frame first, read from the [`MOMENT_NS`] under the
//! cursor (a chunk or two), then reads its window and the history behind
//! it. The page has one thread, so history that a newer seek has left
//! behind is abandoned before it is unpacked: measured on a generated hour
//! (`--bench replay`, 60 seeks), seeks went from p50 54 / p95 139 ms to
//! p50 41 / p95 109 ms.

use std::collections::{BTreeMap, BTreeSet};
use std::rc::Rc;
use std::time::Duration;

use leptos::prelude::*;
use serde::Deserialize;
use tandem_shared::flow::calls::{CallLog, packed};
use tandem_shared::flow::itvt::Flow;
use tandem_shared::protocol::{Hello, Role, StateFrame, ThresholdRange, Trees, WorkcellLayout};
use tandem_shared::session::replay::{Decision, RerunOutcome, SessionPart, WhatIf, rerun_session};
use tandem_shared::session::topics;
use tandem_shared::{Thresholds, protocol::PROTOCOL_VERSION};

use super::what_if::WhatIfRun;
use crate::link::{Link, as_map};
use crate::perf;
use crate::recording::{Recording, Source, fetch_text};
use crate::thresholds::patch;

/// Session time per cached window of frames (ns).
pub(super) const WINDOW_NS: u64 = 2_000_000_000;
/// The history views show this much before the cursor (ns).
pub(super) const HISTORY_NS: u64 = 30_000_000_000;
/// A seek first reads only this much before the cursor (ns), to show its
/// frame: three frames at 30 Hz, one chunk (a second) or two. The window
/// and the history behind it follow.
pub(super) const MOMENT_NS: u64 = 100_000_000;
/// Playback ticks this often.
pub(super) const TICK: Duration = Duration::from_millis(40);
/// The most wall time one tick counts. Playback follows the page's clock
/// (`performance.now()`), not the number of ticks: a page busy unpacking
/// history, or a timer the browser delays, still plays at the chosen
/// speed. A gap longer than this (a hidden tab's timers run once a
/// second) counts as this much, so the cursor never leaps ahead.
pub(super) const MAX_TICK_MS: f64 = 1000.0;
/// A live session's view is opened again this often.
pub(super) const REFRESH: Duration = Duration::from_secs(1);
/// The speeds offered.
pub(super) const SPEEDS: [f64; 7] = [0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0];

/// The frames read so far, and which windows they cover.
#[derive(Default)]
pub(super) struct Cache {
    pub(super) frames: BTreeMap<u64, StateFrame>,
    pub(super) loaded: BTreeSet<u64>,
    pub(super) loading: BTreeSet<u64>,
}

/// The open session's flow inputs, packed for what-if, and how far they
/// have been read (session ns).
#[derive(Default)]
pub(super) struct Calls {
    pub(super) log: CallLog,
    read_to_ns: u64,
    reading: bool,
}

/// What the page knows of the open session (plain data, for signals).
#[derive(Clone, PartialEq)]
pub(super) struct Opened {
    pub(super) name: String,
    pub(super) start_ns: u64,
    pub(super) end_ns: u64,
    pub(super) size: u64,
    pub(super) indexed: bool,
    pub(super) trial_starts: Vec<f64>,
    pub(super) decisions: Vec<Decision>,
    /// Who did what, from the session's index.
    pub(super) actions: Vec<tandem_shared::session::replay::Logged>,
    /// The researchers' notes, from the session's index.
    pub(super) notes: Vec<tandem_shared::protocol::study::LoggedNote>,
    pub(super) recorded_thresholds: Thresholds,
    /// Which part of its session this file is, if the session rolled over.
    pub(super) part: Option<SessionPart>,
}

/// A session time (s) as the cursor's session ns, to the nearest, as the
/// recorder rounds log times: a jump to a decision or a note lands on the
/// frame of its moment, not the one before.
pub(super) fn ns_of(session_s: f64) -> u64 {
    (session_s.max(0.0) * 1e9).round() as u64
}

/// The state frames of `/tandem/state` messages, by log time (a message
/// that does not parse is left out).
fn state_frames(messages: Vec<crate::recording::Message>) -> Vec<(u64, StateFrame)> {
    messages.into_iter().filter_map(|m| serde_json::from_slice(&m.data).ok().map(|f| (m.log_time, f))).collect()
}

/// Waits `ms` on a timer (the page goes on meanwhile).
async fn pause_ms(ms: i32) {
    let promise = js_sys::Promise::new(&mut |resolve, _| {
        let timer =
            web_sys::window().and_then(|w| w.set_timeout_with_callback_and_timeout_and_arguments_0(&resolve, ms).ok());
        if timer.is_none() {
            let _ = resolve.call0(&wasm_bindgen::JsValue::NULL);
        }
    });
    let _ = wasm_bindgen_futures::JsFuture::from(promise).await;
}

/// The `/tandem/config` fields a replay needs.
#[derive(Deserialize)]
pub(super) struct RecordedConfig {
    pub(super) layout: WorkcellLayout,
    pub(super) trees: Trees,
    pub(super) thresholds: Thresholds,
    #[serde(default)]
    pub(super) simulated: bool,
}

#[derive(Clone, Copy)]
pub(super) struct Replay {
    pub(super) link: Link,
    pub(super) recording: StoredValue<Option<Rc<Recording>>, LocalStorage>,
    pub(super) cache: StoredValue<Cache, LocalStorage>,
    pub(super) opened: RwSignal<Option<Opened>>,
    pub(super) cursor_ns: RwSignal<u64>,
    /// The newest frame handed to the views.
    pub(super) shown_ns: StoredValue<Option<u64>>,
    pub(super) playing: RwSignal<bool>,
    pub(super) speed: RwSignal<f64>,
    pub(super) error: RwSignal<Option<String>>,
    pub(super) busy: RwSignal<Option<String>>,
    pub(super) whatif: RwSignal<Option<WhatIfRun>>,
    pub(super) calls: StoredValue<Calls, LocalStorage>,
    /// Counts the sessions opened: a read for an earlier one stops.
    generation: StoredValue<u64>,
    /// The open session is being recorded ([`Recording::live`]), and the
    /// cursor follows its end as it grows (until the user moves it).
    pub(super) live: RwSignal<bool>,
    pub(super) following: RwSignal<bool>,
    refreshing: StoredValue<bool>,
    /// The page's clock at the last playback tick (ms), while playing.
    last_tick_ms: StoredValue<Option<f64>>,
}

impl Replay {
    pub(super) fn new() -> Self {
        Replay {
            link: Link::detached(),
            recording: StoredValue::new_local(None),
            cache: StoredValue::new_local(Cache::default()),
            opened: RwSignal::new(None),
            cursor_ns: RwSignal::new(0),
            shown_ns: StoredValue::new(None),
            playing: RwSignal::new(false),
            speed: RwSignal::new(1.0),
            error: RwSignal::new(None),
            busy: RwSignal::new(None),
            whatif: RwSignal::new(None),
            calls: StoredValue::new_local(Calls::default()),
            generation: StoredValue::new(0),
            live: RwSignal::new(false),
            following: RwSignal::new(false),
            refreshing: StoredValue::new(false),
            last_tick_ms: StoredValue::new(None),
        }
    }

    pub(super) fn open(self, source: Source, name: String) {
        self.open_and_follow(source, name, false);
    }

    /// Opens a session, and (`follow`) follows its live end once open.
    fn open_and_follow(self, source: Source, name: String, follow: bool) {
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
                    if follow {
                        self.follow(true);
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
            self.open_and_follow(Source::Server { id: next.id.clone() }, next.id, true);
        }
        Ok(())
    }

    pub(super) fn recording(self) -> Option<Rc<Recording>> {
        self.recording.with_value(|r| r.clone())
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

    /// Re-runs the whole session with the given thresholds (and flow and
    /// κ, when changed), from its flow inputs as packed once
    /// ([`Replay::read_calls`]).
    pub(super) fn what_if(self, draft: BTreeMap<String, f64>, flow: Option<Flow>, kappa: Option<f64>) {
        let Some(opened) = self.opened.get_untracked() else { return };
        let thresholds = patch(&draft, &as_map(&opened.recorded_thresholds)).unwrap_or_default();
        let what_if = WhatIf { thresholds, flow, kappa };
        self.busy.set(Some("re-running the session".into()));
        leptos::task::spawn_local(async move {
            let started = perf::now_ms();
            let result = match self.read_calls().await {
                Ok(()) if self.calls.with_value(|c| c.log.is_empty()) => {
                    Err("this session recorded no flow inputs: it cannot be re-run".into())
                }
                Ok(()) => {
                    let rerun_started = perf::now_ms();
                    // A later part: the re-run from the session's start, cut to it.
                    let part = opened.part.as_ref();
                    let result = self.calls.with_value(|c| rerun_session(&c.log, what_if, &opened.decisions, part));
                    perf::record("whatif_rerun_ms", perf::now_ms() - rerun_started);
                    result.map_err(|e| e.to_string())
                }
                Err(e) => Err(e),
            };
            match result {
                Ok(RerunOutcome { decisions, modes, differences }) => {
                    let trials = opened.trial_starts.len();
                    self.whatif.set(Some(WhatIfRun { trials, end_ns: opened.end_ns, modes, decisions, differences }));
                    perf::record("whatif_ms", perf::now_ms() - started);
                }
                Err(e) => self.error.set(Some(e)),
            }
            self.busy.set(None);
        });
    }

    /// Reads the flow inputs logged since the last read into the packed
    /// log: the whole session the first time, a live session's new chunks
    /// after that. Only the chunks that hold flow inputs are unpacked (a
    /// session writes them apart), and each request's worth is decoded
    /// (protobuf, or an older session's JSON) and packed at once, so an
    /// hour's messages are never held whole. One read at a
    /// time: a second caller waits for the first, then reads what is left.
    pub(super) async fn read_calls(self) -> Result<(), String> {
        while self.calls.with_value(|c| c.reading) {
            pause_ms(50).await;
        }
        let Some(recording) = self.recording() else { return Ok(()) };
        let generation = self.generation.get_value();
        let (from, to) = (self.calls.with_value(|c| c.read_to_ns), recording.end_ns + 1);
        if from >= to {
            return Ok(());
        }
        let started = perf::now_ms();
        let fetch_ms = recording.fetch_ms.get();
        let mut decode_ms = 0.0;
        self.calls.update_value(|c| c.reading = true);
        let same_session = move || self.generation.get_value() == generation;
        let mut failed = None;
        let mut pack = |run: Vec<crate::recording::Message>| {
            let decoding = perf::now_ms();
            if failed.is_none() {
                failed = self.pack(&run).err();
            }
            decode_ms += perf::now_ms() - decoding;
        };
        // A later part of a session goes on from the flow of the parts
        // before it: their calls first, the first time.
        let earlier = if from == 0 { self.read_earlier_parts(&recording, &same_session).await } else { Ok(true) };
        let read = match earlier {
            Ok(true) => recording.each_run(&[topics::FLOW_INPUTS], from, to, &same_session, &mut pack).await,
            other => other,
        };
        if !same_session() {
            return Ok(()); // another session was opened meanwhile: its log is new
        }
        self.calls.update_value(|c| {
            c.reading = false;
            if matches!(read, Ok(true)) && failed.is_none() {
                c.read_to_ns = to;
            } else {
                // Read again from the start next time.
                c.log = CallLog::default();
                c.read_to_ns = 0;
            }
        });
        // The read's time is the fetches', the decoding's and the rest
        // (unpacking the chunks, mostly).
        perf::record("whatif_read_ms", perf::now_ms() - started);
        perf::record("whatif_fetch_ms", recording.fetch_ms.get() - fetch_ms);
        perf::record("whatif_decode_ms", decode_ms);
        perf::record("replay_fetched_bytes", recording.fetched.get() as f64);
        perf::record("whatif_calls", self.calls.with_value(|c| c.log.len()) as f64);
        match (read, failed) {
            (Err(e), _) | (_, Some(e)) => Err(e),
            _ => Ok(()),
        }
    }

    /// Decodes a run of flow-input messages (protobuf, or an older
    /// session's JSON) onto the packed log.
    fn pack(self, run: &[crate::recording::Message]) -> Result<(), String> {
        for m in run {
            packed::decode(&m.channel.message_encoding, &m.data)
                .and_then(|batch| self.calls.try_update_value(|c| c.log.push(&batch)).unwrap_or(Ok(())))
                .map_err(|e| format!("the flow inputs at {:.3} s: {e}", m.log_time as f64 / 1e9))?;
        }
        Ok(())
    }

    /// Of a later part of a session, the calls of every part before it,
    /// oldest first, onto the log: each opened from the server by the id
    /// its successor names (`SessionPart::previous`). `Ok(false)` when
    /// another session was opened meanwhile.
    async fn read_earlier_parts(self, recording: &Recording, wanted: &dyn Fn() -> bool) -> Result<bool, String> {
        let Some(part) = recording.index.part.clone().filter(|p| p.number > 1) else { return Ok(true) };
        if !matches!(recording.source(), Source::Server { .. }) {
            return Err(format!(
                "this file is part {} of session {}: a what-if re-runs the session from its first part, which the \
                 server's copy can reach (or `tandem replay` beside the other parts), not a file opened here",
                part.number, part.session
            ));
        }
        let mut earlier = Vec::new();
        let mut previous = part.previous.clone();
        // At most the parts before it: a chain that loops is damage.
        while let Some(id) = previous.filter(|_| earlier.len() + 1 < part.number as usize) {
            let opened = Recording::open(Source::Server { id: id.clone() })
                .await
                .map_err(|e| format!("{id}, the part this one goes on from: {e}"))?;
            previous = opened.index.part.as_ref().and_then(|p| p.previous.clone());
            earlier.push(opened);
        }
        if earlier.len() + 1 != part.number as usize {
            return Err(format!(
                "part {} of session {} names {} parts before it",
                part.number,
                part.session,
                earlier.len()
            ));
        }
        let mut failed = None;
        let mut pack = |run: Vec<crate::recording::Message>| {
            if failed.is_none() {
                failed = self.pack(&run).err();
            }
        };
        for before in earlier.iter().rev() {
            if !before.each_run(&[topics::FLOW_INPUTS], 0, before.end_ns + 1, wanted, &mut pack).await? {
                return Ok(false);
            }
        }
        failed.map_or(Ok(true), Err)
    }
}
