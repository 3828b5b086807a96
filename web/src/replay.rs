//! The replay page (`#/replay`, or `#/replay/{id}` to open one session): a
//! recorded session drives every live view, and what-if re-runs a trial's
//! recorded inputs with other thresholds, in this browser.
//!
//! Data flow: [`Recording`] (ranged reads of the .mcap) → a cache of state
//! frames, two seconds of session time per window → a detached [`Link`] →
//! the live page's views. The cursor moves by playing (0.1x to 10x), by
//! stepping one frame, by clicking the timeline, or by jumping to an event
//! of the session's index. Nothing is computed on the server.
//!
//! What-if: the trial under the cursor's `/tandem/flow_inputs` → the shared
//! [`Rerun`] → decisions and modes drawn under the recorded ones on the
//! timeline, every difference marked and listed (`replay::differences`).

use std::collections::{BTreeMap, BTreeSet};
use std::rc::Rc;
use std::time::Duration;

use leptos::prelude::*;
use serde::Deserialize;
use tandem_shared::flow::calls::FlowInputs;
use tandem_shared::flow::itvt::Flow;
use tandem_shared::flow::itvt::{EventKind, Mode};
use tandem_shared::protocol::{Hello, Role, StateFrame, ThresholdRange, Trees, WorkcellLayout};
use tandem_shared::session::replay::{Decision, Difference, ModeSpan, Rerun, WhatIf, differences};
use tandem_shared::session::topics;
use tandem_shared::{Thresholds, protocol::PROTOCOL_VERSION};

use crate::link::{Link, as_map};
use crate::live::{EventLog, ForcePlot, IntentionPanel, Ribbons, WorkcellView, fixed};
use crate::perf;
use crate::recording::{Recording, Source, fetch_text};
use crate::thresholds::{patch, range_text};

/// Session time per cached window of frames (ns).
const WINDOW_NS: u64 = 2_000_000_000;
/// The history views show this much before the cursor (ns).
const HISTORY_NS: u64 = 30_000_000_000;
/// Playback ticks this often.
const TICK: Duration = Duration::from_millis(40);
/// The speeds offered.
const SPEEDS: [f64; 7] = [0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0];

/// The frames read so far, and which windows they cover.
#[derive(Default)]
struct Cache {
    frames: BTreeMap<u64, StateFrame>,
    loaded: BTreeSet<u64>,
    loading: BTreeSet<u64>,
}

/// What the page knows of the open session (plain data, for signals).
#[derive(Clone, PartialEq)]
struct Opened {
    name: String,
    start_ns: u64,
    end_ns: u64,
    size: u64,
    indexed: bool,
    trial_starts: Vec<f64>,
    decisions: Vec<Decision>,
    recorded_thresholds: Thresholds,
}

/// The result of a what-if run over one trial.
#[derive(Clone, PartialEq)]
struct WhatIfRun {
    trial: usize,
    /// The trial's span on the session clock (ns).
    span: (u64, u64),
    modes: Vec<ModeSpan>,
    decisions: Vec<Decision>,
    differences: Vec<Difference>,
}

/// The `/tandem/config` fields a replay needs.
#[derive(Deserialize)]
struct RecordedConfig {
    layout: WorkcellLayout,
    trees: Trees,
    thresholds: Thresholds,
    #[serde(default)]
    simulated: bool,
}

#[derive(Clone, Copy)]
struct Replay {
    link: Link,
    recording: StoredValue<Option<Rc<Recording>>, LocalStorage>,
    cache: StoredValue<Cache, LocalStorage>,
    opened: RwSignal<Option<Opened>>,
    cursor_ns: RwSignal<u64>,
    /// The newest frame handed to the views.
    shown_ns: StoredValue<Option<u64>>,
    playing: RwSignal<bool>,
    speed: RwSignal<f64>,
    error: RwSignal<Option<String>>,
    busy: RwSignal<Option<String>>,
    whatif: RwSignal<Option<WhatIfRun>>,
}

impl Replay {
    fn new() -> Self {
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
        }
    }

    fn open(self, source: Source, name: String) {
        let started = perf::now_ms();
        self.playing.set(false);
        self.whatif.set(None);
        self.error.set(None);
        self.busy.set(Some(format!("opening {name}")));
        leptos::task::spawn_local(async move {
            match self.load(source, name).await {
                Ok(()) => {
                    perf::record("replay_open_ms", perf::now_ms() - started);
                    // performance.now() counts from the page's navigation.
                    perf::record("replay_first_frame_since_load_ms", perf::now_ms());
                }
                Err(e) => self.error.set(Some(e)),
            }
            self.busy.set(None);
        });
    }

    async fn load(self, source: Source, name: String) -> Result<(), String> {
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
        }));
        self.opened.set(Some(Opened {
            name,
            start_ns: recording.start_ns,
            end_ns: recording.end_ns,
            size: recording.size(),
            indexed: recording.indexed(),
            trial_starts: recording.index.trial_starts.clone(),
            decisions: recording.index.decisions.clone(),
            recorded_thresholds: config.thresholds,
        }));
        self.recording.set_value(Some(recording));
        self.cache.set_value(Cache::default());
        self.seek_now(self.opened.with_untracked(|o| o.as_ref().map_or(0, |o| o.start_ns))).await
    }

    fn recording(self) -> Option<Rc<Recording>> {
        self.recording.with_value(|r| r.clone())
    }

    fn window_of(self, ns: u64) -> u64 {
        let start = self.opened.with_untracked(|o| o.as_ref().map_or(0, |o| o.start_ns));
        ns.saturating_sub(start) / WINDOW_NS
    }

    /// Reads one window of frames, unless it is cached or on its way.
    async fn ensure_window(self, window: u64) -> Result<(), String> {
        let wanted = self.cache.with_value(|c| !c.loaded.contains(&window) && !c.loading.contains(&window));
        let Some(recording) = self.recording().filter(|_| wanted) else { return Ok(()) };
        self.cache.update_value(|c| {
            c.loading.insert(window);
        });
        let from = recording.start_ns + window * WINDOW_NS;
        let messages = recording.messages(&[topics::STATE], from, from + WINDOW_NS).await;
        self.cache.update_value(|c| {
            c.loading.remove(&window);
        });
        let frames: Vec<(u64, StateFrame)> = messages?
            .into_iter()
            .filter_map(|m| serde_json::from_slice(&m.data).ok().map(|f| (m.log_time, f)))
            .collect();
        self.cache.update_value(|c| {
            c.frames.extend(frames);
            c.loaded.insert(window);
        });
        Ok(())
    }

    /// Moves the cursor and shows the frame there as soon as its window is
    /// read; the 30 s of history behind it follow.
    fn seek(self, ns: u64) {
        leptos::task::spawn_local(async move {
            if let Err(e) = self.seek_now(ns).await {
                self.error.set(Some(e));
            }
        });
    }

    async fn seek_now(self, ns: u64) -> Result<(), String> {
        let started = perf::now_ms();
        let ns = self.clamp(ns);
        self.cursor_ns.set(ns);
        self.ensure_window(self.window_of(ns)).await?;
        self.show(ns, true);
        perf::record("replay_seek_ms", perf::now_ms() - started);
        perf::count("replay_seeks");
        let first = self.window_of(ns.saturating_sub(HISTORY_NS));
        for window in (first..self.window_of(ns)).rev() {
            if self.cursor_ns.get_untracked() != ns {
                return Ok(()); // a newer seek (or playback) has moved on
            }
            self.ensure_window(window).await?;
        }
        if self.cursor_ns.get_untracked() == ns {
            self.show(ns, true);
        }
        Ok(())
    }

    fn clamp(self, ns: u64) -> u64 {
        self.opened.with_untracked(|o| o.as_ref().map_or(ns, |o| ns.clamp(o.start_ns, o.end_ns)))
    }

    /// Hands the views the frame at `ns` (the last one at or before it):
    /// `fresh` rebuilds the history behind it, otherwise the frames since
    /// the last one shown are added.
    fn show(self, ns: u64, fresh: bool) {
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
        let session_s = ns as f64 / 1e9;
        let events = self.opened.with_untracked(|o| {
            o.as_ref().map_or_else(Vec::new, |o| {
                let upto = o.decisions.partition_point(|d| d.session_s <= session_s);
                o.decisions[upto.saturating_sub(200)..upto].iter().map(|d| d.event.clone()).collect()
            })
        });
        self.link.events.set(events);
        perf::record("replay_frames_cached", self.cache.with_value(|c| c.frames.len()) as f64);
        if let Some(r) = self.recording() {
            perf::record("replay_fetched_bytes", r.fetched.get() as f64);
        }
    }

    /// One playback tick: the cursor moves by the wall time times the speed.
    fn tick(self, wall: Duration) {
        if !self.playing.get_untracked() {
            return;
        }
        let end = self.opened.with_untracked(|o| o.as_ref().map_or(0, |o| o.end_ns));
        let advance = (wall.as_nanos() as f64 * self.speed.get_untracked()) as u64;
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
    fn step(self) {
        self.playing.set(false);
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

    /// Re-runs the trial under the cursor with the given thresholds (and
    /// flow and κ, when changed).
    fn what_if(self, draft: BTreeMap<String, f64>, flow: Option<Flow>, kappa: Option<f64>) {
        let Some(opened) = self.opened.get_untracked() else { return };
        let Some(recording) = self.recording() else { return };
        let thresholds = patch(&draft, &as_map(&opened.recorded_thresholds)).unwrap_or_default();
        let what_if = WhatIf { thresholds, flow, kappa };
        let cursor_s = self.cursor_ns.get_untracked() as f64 / 1e9;
        let trial = opened.trial_starts.iter().rposition(|&s| s <= cursor_s + 1e-6).unwrap_or(0);
        let Some(&trial_start_s) = opened.trial_starts.get(trial) else {
            self.error.set(Some("this session recorded no flow inputs: it cannot be re-run".into()));
            return;
        };
        let span_end_s = opened.trial_starts.get(trial + 1).copied().unwrap_or(opened.end_ns as f64 / 1e9);
        let span = ((trial_start_s * 1e9) as u64, (span_end_s * 1e9) as u64);
        self.busy.set(Some(format!("re-running trial {}", trial + 1)));
        leptos::task::spawn_local(async move {
            let started = perf::now_ms();
            // A millisecond either side: log times are rounded to the nanosecond.
            let messages =
                recording.messages(&[topics::FLOW_INPUTS], span.0.saturating_sub(1_000_000), span.1 + 1_000_000);
            let result = match messages.await {
                Ok(messages) => rerun_trial(&messages, trial, trial_start_s, what_if, &opened.decisions),
                Err(e) => Err(e),
            };
            match result {
                Ok((rerun, diffs)) => {
                    let decisions = rerun.decisions().to_vec();
                    let modes = rerun.modes().to_vec();
                    self.whatif.set(Some(WhatIfRun { trial, span, modes, decisions, differences: diffs }));
                    perf::record("whatif_ms", perf::now_ms() - started);
                }
                Err(e) => self.error.set(Some(e)),
            }
            self.busy.set(None);
        });
    }
}

/// One trial's recorded inputs through a new flow, and its differences
/// from the recorded decisions.
fn rerun_trial(
    messages: &[crate::recording::Message],
    trial: usize,
    trial_start_s: f64,
    what_if: WhatIf,
    recorded: &[Decision],
) -> Result<(Rerun, Vec<Difference>), String> {
    let mut rerun = Rerun::new(what_if);
    for message in messages {
        let batch: FlowInputs = serde_json::from_slice(&message.data).map_err(|e| format!("flow inputs: {e}"))?;
        if batch.trial_start_s == trial_start_s {
            rerun.feed_batch(&batch).map_err(|e| e.to_string())?;
        }
    }
    let rerun_decisions: Vec<Decision> = rerun.decisions().iter().cloned().map(|d| Decision { trial, ..d }).collect();
    let recorded: Vec<Decision> = recorded.iter().filter(|d| d.trial == trial).cloned().collect();
    let diffs = differences(&recorded, &rerun_decisions);
    Ok((rerun, diffs))
}

/// The mode from each recorded decision on (Fig. 5's transitions).
fn recorded_modes(opened: &Opened) -> Vec<(f64, Mode)> {
    let mut modes: Vec<(f64, Mode)> = opened.trial_starts.iter().map(|&s| (s, Mode::Coexistence)).collect();
    for d in &opened.decisions {
        let mode = match d.event.kind {
            EventKind::CooperationDetected => Mode::Approach,
            EventKind::Contact { .. } => Mode::Guidance,
            EventKind::AbnormalDetected | EventKind::Release { .. } => Mode::Coexistence,
            _ => continue,
        };
        modes.push((d.session_s, mode));
    }
    modes.sort_by(|a, b| a.0.total_cmp(&b.0));
    modes
}

fn mode_class(mode: Mode) -> &'static str {
    match mode {
        Mode::Coexistence => "lane-coexistence",
        Mode::Approach => "lane-approach",
        Mode::Guidance => "lane-guidance",
    }
}

/// The id in `#/replay/{id}`, if any.
fn id_from_hash() -> Option<String> {
    let hash = window().location().hash().unwrap_or_default();
    hash.strip_prefix("#/replay/").filter(|id| !id.is_empty()).map(str::to_owned)
}

#[derive(Clone, Deserialize, PartialEq)]
struct ListedSession {
    id: String,
    size_bytes: u64,
    duration_s: f64,
    complete: bool,
}

#[component]
pub fn ReplayPage() -> impl IntoView {
    let replay = Replay::new();
    if let Some(id) = id_from_hash() {
        replay.open(Source::Server { id: id.clone() }, id);
    }
    let handle = set_interval_with_handle(move || replay.tick(TICK), TICK).ok();
    on_cleanup(move || {
        if let Some(h) = handle {
            h.clear();
        }
    });
    let link = replay.link;
    view! {
        <div class="replay">
            <section class="panel replay-source">
                <h2>"Sessions"</h2>
                <SessionPicker replay=replay />
                {move || replay.busy.get().map(|b| view! { <p class="busy" data-testid="replay-busy">{b}"…"</p> })}
                {move || replay.error.get().map(|e| view! { <p class="error" data-testid="replay-error">{e}</p> })}
            </section>
            <Show when=move || replay.opened.with(Option::is_some)>
                <section class="panel replay-controls">
                    <Controls replay=replay />
                    <Timeline replay=replay />
                </section>
                <div class="live">
                    <section class="panel workcell-panel"><h2>"Workcell"</h2><WorkcellView link=link /></section>
                    <section class="panel intention-panel"><h2>"Intentions"</h2><IntentionPanel link=link /></section>
                    <section class="panel ribbons-panel"><h2>"Most likely intention, last 30 s"</h2><Ribbons link=link /></section>
                    <section class="panel force-panel"><h2>"Force at the tool (500 Hz)"</h2><ForcePlot link=link /></section>
                    <section class="panel events-panel"><h2>"Events so far"</h2><EventLog link=link /></section>
                    <section class="panel thresholds-panel"><h2>"What if"</h2><WhatIfPanel replay=replay /></section>
                </div>
                <section class="panel replay-events">
                    <h2>"Every decision"</h2>
                    <DecisionList replay=replay />
                </section>
            </Show>
        </div>
    }
}

#[component]
fn SessionPicker(replay: Replay) -> impl IntoView {
    let sessions = LocalResource::new(|| async {
        let text = fetch_text("/api/sessions").await?;
        serde_json::from_str::<Vec<ListedSession>>(&text).map_err(|e| e.to_string())
    });
    let on_file = move |ev: leptos::ev::Event| {
        let input: web_sys::HtmlInputElement = event_target(&ev);
        if let Some(file) = input.files().and_then(|f| f.get(0)) {
            let name = file.name();
            replay.open(Source::Local(file), name);
        }
    };
    let list = move || {
        sessions.get().map(|result| match result {
            Ok(list) if list.is_empty() => view! { <p>"No sessions recorded yet."</p> }.into_any(),
            Ok(list) => view! {
                <table class="sessions">
                    <tr><th>"session"</th><th>"length"</th><th>"size"</th><th></th></tr>
                    {list.into_iter().map(|s| {
                        let (id, label) = (s.id.clone(), s.id.clone());
                        let state = if s.complete { "" } else { " (recording or cut short)" };
                        view! {
                            <tr>
                                <td>{label}{state}</td>
                                <td>{format!("{:.0} s", s.duration_s)}</td>
                                <td>{format!("{:.1} MB", s.size_bytes as f64 / 1e6)}</td>
                                <td><button data-testid=format!("open-{id}")
                                    on:click=move |_| replay.open(Source::Server { id: id.clone() }, id.clone())>"open"</button></td>
                            </tr>
                        }
                    }).collect_view()}
                </table>
            }.into_any(),
            Err(e) => view! { <p class="error">"Cannot list the server's sessions: "{e}</p> }.into_any(),
        })
    };
    view! {
        {list}
        <label class="file">"or open a local .mcap file: "
            <input type="file" accept=".mcap" data-testid="open-file" on:change=on_file /></label>
    }
}

#[component]
fn Controls(replay: Replay) -> impl IntoView {
    let info = move || {
        replay.opened.with(|o| {
            o.as_ref().map(|o| {
                let index = if o.indexed { "" } else { ", no summary: read whole" };
                format!(
                    "{}: {:.1} s, {:.1} MB{index}, {} trial(s), {} decisions",
                    o.name,
                    (o.end_ns - o.start_ns) as f64 / 1e9,
                    o.size as f64 / 1e6,
                    o.trial_starts.len(),
                    o.decisions.len()
                )
            })
        })
    };
    let time = move || {
        let t = replay.link.frame.with(|f| f.as_ref().map(|f| f.t));
        format!("session {:.2} s · trial time {} s", replay.cursor_ns.get() as f64 / 1e9, fixed(t, 2))
    };
    let on_speed = move |ev: leptos::ev::Event| {
        if let Ok(speed) = event_target_value(&ev).parse::<f64>() {
            replay.speed.set(speed);
        }
    };
    view! {
        <p class="replay-info" data-testid="replay-info">{info}</p>
        <div class="replay-buttons">
            <button data-testid="play" on:click=move |_| replay.playing.update(|p| *p = !*p)>
                {move || if replay.playing.get() { "pause" } else { "play" }}</button>
            <button data-testid="step" on:click=move |_| replay.step()>"step one frame"</button>
            <label>"speed "
                <select data-testid="speed" on:change=on_speed>
                    {SPEEDS.iter().map(|&s| view! { <option value=s.to_string() selected=s == 1.0>{format!("{s}x")}</option> }).collect_view()}
                </select>
            </label>
            <span class="replay-time" data-testid="replay-time">{time}</span>
        </div>
    }
}

const TIMELINE_W: f64 = 1000.0;

#[component]
fn Timeline(replay: Replay) -> impl IntoView {
    let span =
        move || replay.opened.with(|o| o.as_ref().map_or((0, 1), |o| (o.start_ns, o.end_ns.max(o.start_ns + 1))));
    let x_of_s = move |s: f64| {
        let (a, b) = span();
        ((s * 1e9 - a as f64) / (b - a) as f64 * TIMELINE_W).clamp(0.0, TIMELINE_W)
    };
    // One path per mode, not one element per span: an hour has thousands.
    let lane = move |modes: Vec<(f64, Mode)>, end_s: f64, y: f64| {
        [Mode::Coexistence, Mode::Approach, Mode::Guidance]
            .into_iter()
            .map(|wanted| {
                let mut d = String::new();
                for (i, (from, mode)) in modes.iter().enumerate() {
                    if *mode == wanted {
                        let to = modes.get(i + 1).map_or(end_s, |m| m.0);
                        let (x0, x1) = (x_of_s(*from), x_of_s(to));
                        d.push_str(&format!("M{x0:.1},{y}h{:.1}v14h{:.1}z", (x1 - x0).max(0.5), -(x1 - x0).max(0.5)));
                    }
                }
                view! { <path d=d class=mode_class(wanted) /> }
            })
            .collect_view()
    };
    let recorded = move || {
        replay.opened.with(|o| {
            o.as_ref().map(|o| {
                let end_s = o.end_ns as f64 / 1e9;
                let ticks: String = o.decisions.iter().map(|d| format!("M{:.1},0v34", x_of_s(d.session_s))).collect();
                let ticks = view! { <path d=ticks class="event-tick" /> };
                view! { {lane(recorded_modes(o), end_s, 4.0)} {ticks} }
            })
        })
    };
    let rerun = move || {
        replay.whatif.with(|w| {
            w.as_ref().map(|w| {
                let modes: Vec<(f64, Mode)> = w.modes.iter().map(|m| (m.session_s, m.mode)).collect();
                let marks = w.differences.iter().map(|d| {
                    let x = x_of_s(d.session_s());
                    let title = d.summary.clone();
                    view! { <path d=format!("M{x:.1},58 l-5,-8 h10 z") class="difference-mark" data-testid="difference-mark"><title>{title}</title></path> }
                }).collect_view();
                view! { {lane(modes, w.span.1 as f64 / 1e9, 22.0)} {marks} }
            })
        })
    };
    let cursor = move || x_of_s(replay.cursor_ns.get() as f64 / 1e9);
    // The svg itself: a click may land on a bar inside it.
    let svg = NodeRef::<leptos::svg::Svg>::new();
    let seek_to = move |ev: &leptos::ev::MouseEvent| {
        let Some(svg) = svg.get_untracked() else { return };
        let rect = svg.get_bounding_client_rect();
        let fraction = ((ev.client_x() as f64 - rect.left()) / rect.width().max(1.0)).clamp(0.0, 1.0);
        let (a, b) = span();
        replay.seek(a + ((b - a) as f64 * fraction) as u64);
    };
    let on_click = move |ev: leptos::ev::MouseEvent| seek_to(&ev);
    // Scrubbing: dragging with the button down seeks as the pointer moves.
    let on_drag = move |ev: leptos::ev::MouseEvent| {
        if ev.buttons() & 1 == 1 {
            seek_to(&ev);
        }
    };
    view! {
        <svg node_ref=svg class="timeline" data-testid="timeline" viewBox=format!("0 0 {TIMELINE_W} 60") preserveAspectRatio="none" on:click=on_click on:mousemove=on_drag>
            <rect x="0" y="0" width=TIMELINE_W height="60" class="timeline-bg" />
            {recorded}
            {rerun}
            <line x1=cursor x2=cursor y1="0" y2="60" class="cursor" />
        </svg>
        <p class="legend">"top: recorded modes and decisions · below: the what-if re-run · ▼ a difference · click or drag to seek"</p>
    }
}

#[component]
fn DecisionList(replay: Replay) -> impl IntoView {
    let rows = move || {
        replay.opened.with(|o| {
            o.as_ref().map(|o| {
                o.decisions
                    .iter()
                    .map(|d| {
                        let ns = (d.session_s * 1e9) as u64;
                        let what = serde_json::to_value(&d.event.kind)
                            .ok()
                            .and_then(|v| v.get("event").and_then(|e| e.as_str()).map(str::to_owned))
                            .unwrap_or_default();
                        let region = d.event.kind.region().map(|r| format!(" {r}")).unwrap_or_default();
                        view! {
                            <li><button data-testid="event-jump" on:click=move |_| replay.seek(ns)>
                                {format!("{:.2} s  {what}{region}", d.session_s)}</button></li>
                        }
                    })
                    .collect_view()
            })
        })
    };
    view! { <ol class="decisions">{rows}</ol> }
}

#[component]
fn WhatIfPanel(replay: Replay) -> impl IntoView {
    let recorded = Memo::new(move |_| {
        replay.opened.with(|o| o.as_ref().map(|o| as_map(&o.recorded_thresholds))).unwrap_or_default()
    });
    let draft = RwSignal::new(BTreeMap::<String, f64>::new());
    Effect::new(move |_| draft.set(recorded.get()));
    // The trees: the recorded flow and κ unless changed here.
    let flow = RwSignal::new(None::<Flow>);
    let kappa = RwSignal::new(None::<f64>);
    let on_flow = move |ev: leptos::ev::Event| {
        flow.set(serde_json::from_value(serde_json::Value::String(event_target_value(&ev))).ok());
    };
    let on_kappa = move |ev: leptos::ev::Event| kappa.set(event_target_value(&ev).parse::<f64>().ok());
    let rows = ThresholdRange::all().into_iter().map(|r| {
        let field = r.field.clone();
        let value = { let f = field.clone(); move || draft.with(|d| d.get(&f).map(|v| v.to_string()).unwrap_or_default()) };
        let on_input = { let f = field.clone(); move |ev: leptos::ev::Event| {
            if let Ok(v) = event_target_value(&ev).parse::<f64>() {
                draft.update(|d| { d.insert(f.clone(), v); });
            }
        }};
        view! {
            <label class="threshold">
                <span class="name">{field.clone()}</span>
                <input type="number" step="any" data-testid=format!("whatif-{field}") prop:value=value on:change=on_input />
                <span class="range">{range_text(&r)}</span>
            </label>
        }
    }).collect_view();
    let summary = move || {
        replay.whatif.with(|w| w.as_ref().map(|w| {
            let items = w.differences.iter().map(|d| {
                let ns = (d.session_s() * 1e9) as u64;
                view! { <li data-testid="difference"><button on:click=move |_| replay.seek(ns)>{d.summary.clone()}</button></li> }
            }).collect_view();
            let headline = if w.differences.is_empty() {
                format!("Trial {}: the re-run makes the recorded decisions exactly ({} of them).", w.trial + 1, w.decisions.len())
            } else {
                format!("Trial {}: {} difference(s).", w.trial + 1, w.differences.len())
            };
            view! { <p data-testid="whatif-summary">{headline}</p><ul class="differences">{items}</ul> }
        }))
    };
    view! {
        <p class="legend">"Re-run the trial under the cursor with these thresholds (the recorded inputs, in this browser)."</p>
        {rows}
        <label class="threshold"><span class="name">"flow (trees)"</span>
            <select data-testid="whatif-flow" on:change=on_flow>
                <option value="" selected>"as recorded"</option>
                <option value="hit-itvt">"HIT-ITVT: IT and VT"</option>
                <option value="hit-it">"HIT-IT: IT only"</option>
                <option value="task-only">"task layer only"</option>
            </select><span class="range"></span></label>
        <label class="threshold"><span class="name">"κ (every group)"</span>
            <input type="number" step="any" placeholder="as recorded" data-testid="whatif-kappa" on:change=on_kappa />
            <span class="range">"[0, 1]"</span></label>
        <div class="buttons">
            <button data-testid="whatif-run"
                on:click=move |_| replay.what_if(draft.get_untracked(), flow.get_untracked(), kappa.get_untracked())>"re-run trial"</button>
            <button on:click=move |_| draft.set(recorded.get_untracked())>"recorded values"</button>
        </div>
        {summary}
    }
}
