//! The replay page's shared state: the open session, its cache of state
//! frames, its flow inputs for what-if, the cursor and playback, and the
//! what-if run. The player ([`super::player`]) reads frames and moves the
//! cursor; [`super::calls`] reads the flow inputs and re-runs them; the
//! components read it all through signals.

use std::collections::{BTreeMap, BTreeSet};
use std::rc::Rc;
use std::time::Duration;

use leptos::prelude::*;
use serde::Deserialize;
use tandem_shared::Thresholds;
use tandem_shared::flow::calls::CallLog;
use tandem_shared::protocol::{StateFrame, Trees, WorkcellLayout};
use tandem_shared::session::index::{Decision, ModeSpan, SessionPart};
use tandem_shared::session::replay::Difference;

use crate::link::Link;
use crate::recording::Recording;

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
    pub(super) read_to_ns: u64,
    pub(super) reading: bool,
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
    pub(super) actions: Vec<tandem_shared::session::index::Logged>,
    /// The researchers' notes, from the session's index.
    pub(super) notes: Vec<tandem_shared::protocol::study::LoggedNote>,
    /// The trials' marks, from the session's index.
    pub(super) trials: Vec<tandem_shared::protocol::trial::LoggedMark>,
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

/// The `/tandem/config` fields a replay needs.
#[derive(Deserialize)]
pub(super) struct RecordedConfig {
    pub(super) layout: WorkcellLayout,
    pub(super) trees: Trees,
    pub(super) thresholds: Thresholds,
    #[serde(default)]
    pub(super) simulated: bool,
    /// The system at the file's start (frames carry each change).
    #[serde(default)]
    pub(super) system: tandem_shared::robot::controller::System,
}

/// The result of a what-if run over the whole session.
#[derive(Clone, PartialEq)]
pub(super) struct WhatIfRun {
    pub(super) trials: usize,
    /// Where the session re-run ends on the session clock (ns).
    pub(super) end_ns: u64,
    pub(super) modes: Vec<ModeSpan>,
    pub(super) decisions: Vec<Decision>,
    pub(super) differences: Vec<Difference>,
}

/// Waits `ms` on a timer (the page goes on meanwhile).
pub(super) async fn pause_ms(ms: i32) {
    let promise = js_sys::Promise::new(&mut |resolve, _| {
        let timer =
            web_sys::window().and_then(|w| w.set_timeout_with_callback_and_timeout_and_arguments_0(&resolve, ms).ok());
        if timer.is_none() {
            let _ = resolve.call0(&wasm_bindgen::JsValue::NULL);
        }
    });
    let _ = wasm_bindgen_futures::JsFuture::from(promise).await;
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
    pub(super) generation: StoredValue<u64>,
    /// The open session is being recorded ([`Recording::live`]), and the
    /// cursor follows its end as it grows (until the user moves it).
    pub(super) live: RwSignal<bool>,
    pub(super) following: RwSignal<bool>,
    pub(super) refreshing: StoredValue<bool>,
    /// The page's clock at the last playback tick (ms), while playing.
    pub(super) last_tick_ms: StoredValue<Option<f64>>,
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

    pub(super) fn recording(self) -> Option<Rc<Recording>> {
        self.recording.with_value(|r| r.clone())
    }
}
