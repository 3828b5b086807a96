//! The playback controls and the timeline: the recorded modes and
//! decisions, the re-run's under them, the differences marked, the cursor.
//! The geometry is [`tandem_view::timeline`].

use leptos::prelude::*;
use tandem_shared::flow::itvt::Mode;
use tandem_shared::protocol::trial::{Outcome, marked_trials};
use tandem_shared::session::replay::recorded_modes;
use tandem_view::timeline::{Scale, TIMELINE_W};

use super::state::{Replay, SPEEDS, ns_of};
use crate::live::fixed;

/// A mode's lane style (`lane-coexistence` and so on in the page's CSS).
pub(super) fn mode_class(mode: Mode) -> String {
    format!("lane-{}", mode.as_str())
}

#[component]
pub(super) fn Controls(replay: Replay) -> impl IntoView {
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
            {move || replay.live.get().then(|| view! {
                <label class="follow" title="the session is being recorded: keep the cursor at its end">
                    <input type="checkbox" data-testid="follow-live" prop:checked=move || replay.following.get()
                        on:change=move |ev| replay.follow(event_target_checked(&ev)) />
                    "follow live"
                </label>
            })}
            <span class="replay-time" data-testid="replay-time">{time}</span>
        </div>
    }
}

#[component]
pub(super) fn Timeline(replay: Replay) -> impl IntoView {
    let scale =
        move || replay.opened.with(|o| o.as_ref().map_or(Scale::new(0, 1), |o| Scale::new(o.start_ns, o.end_ns)));
    let x_of_s = move |s: f64| scale().x_of_s(s);
    // One path per mode, not one element per span: an hour has thousands.
    let lane = move |modes: Vec<(f64, Mode)>, end_s: f64, y: f64| {
        let scale = scale();
        [Mode::Coexistence, Mode::Approach, Mode::Guidance]
            .into_iter()
            .map(|wanted| view! { <path d=scale.lane(&modes, end_s, y, wanted) class=mode_class(wanted) /> })
            .collect_view()
    };
    let recorded = move || {
        replay.opened.with(|o| {
            o.as_ref().map(|o| {
                let end_s = o.end_ns as f64 / 1e9;
                let ticks: String = o.decisions.iter().map(|d| format!("M{:.1},0v34", x_of_s(d.session_s))).collect();
                let ticks = view! { <path d=ticks class="event-tick" /> };
                view! { {lane(recorded_modes(&o.trial_starts, &o.decisions), end_s, 4.0)} {ticks} }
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
                view! { {lane(modes, w.end_ns as f64 / 1e9, 22.0)} {marks} }
            })
        })
    };
    // The researchers' notes: a flag each at the top, and a list below;
    // either jumps to the note's moment.
    let notes = move || replay.opened.with(|o| o.as_ref().map(|o| o.notes.clone()).unwrap_or_default());
    let note_marks = move || {
        notes()
            .into_iter()
            .map(|n| {
                let x = x_of_s(n.session_s);
                let ns = ns_of(n.session_s);
                let jump = move |ev: leptos::ev::MouseEvent| {
                    ev.stop_propagation();
                    replay.seek(ns);
                };
                view! {
                    <path d=format!("M{x:.1},0 v24 M{x:.1},1 h14 l-4,5 l4,5 h-14 z") class="note-mark" data-testid="note-mark"
                        on:click=jump><title>{format!("{:.2} s: {}", n.session_s, n.note.text)}</title></path>
                }
            })
            .collect_view()
    };
    let note_list = move || {
        notes()
            .into_iter()
            .map(|n| {
                let ns = ns_of(n.session_s);
                view! {
                    <li><button data-testid="note-jump" on:click=move |_| replay.seek(ns)>
                        {format!("{:.2} s  {}", n.session_s, n.note.describe())}</button></li>
                }
            })
            .collect_view()
    };
    // The trials: a bar each along the bottom from its start to its end (to
    // the recording's end while open), invalid ones dashed, and a cross at
    // each failure; a click opens the trial at its start.
    let trial_marks = move || {
        let (trials, end_s) = replay
            .opened
            .with(|o| o.as_ref().map_or((Vec::new(), 0.0), |o| (marked_trials(&o.trials), o.end_ns as f64 / 1e9)));
        trials
            .into_iter()
            .map(|trial| {
                let (x0, x1) = (x_of_s(trial.start_s), x_of_s(trial.end_s.unwrap_or(end_s)));
                let class = match trial.outcome {
                    Some(Outcome::Invalid) => "trial-bar trial-invalid",
                    Some(Outcome::Completed) => "trial-bar",
                    None => "trial-bar trial-open",
                };
                let ns = ns_of(trial.start_s);
                let title = match (&trial.outcome, &trial.reason) {
                    (Some(o), Some(r)) => format!("trial at {:.2} s: {} ({r})", trial.start_s, o.as_str()),
                    (Some(o), None) => format!("trial at {:.2} s: {}", trial.start_s, o.as_str()),
                    (None, _) => format!("trial at {:.2} s: open", trial.start_s),
                };
                let crosses: String =
                    trial.failures.iter().map(|(s, _)| format!("M{0:.1},52 l6,6 m0,-6 l-6,6", x_of_s(*s) - 3.0)).collect();
                let jump = move |ev: leptos::ev::MouseEvent| {
                    ev.stop_propagation();
                    replay.seek(ns);
                };
                view! {
                    <rect x=x0 y="54" width=(x1 - x0).max(1.0) height="5" class=class data-testid="trial-bar" on:click=jump>
                        <title>{title}</title></rect>
                    <path d=crosses class="failure-mark" data-testid="failure-mark" />
                }
            })
            .collect_view()
    };
    let cursor = move || x_of_s(replay.cursor_ns.get() as f64 / 1e9);
    // The svg itself: a click may land on a bar inside it.
    let svg = NodeRef::<leptos::svg::Svg>::new();
    let seek_to = move |ev: &leptos::ev::MouseEvent| {
        let Some(svg) = svg.get_untracked() else { return };
        let rect = svg.get_bounding_client_rect();
        let fraction = (ev.client_x() as f64 - rect.left()) / rect.width().max(1.0);
        replay.seek(scale().ns_at(fraction));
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
            {note_marks}
            {trial_marks}
            <line x1=cursor x2=cursor y1="0" y2="60" class="cursor" />
        </svg>
        <p class="legend">"top: recorded modes and decisions · below: the what-if re-run · ▼ a difference · ⚑ a note · bottom: trials (dashed: invalid) and ✕ failures · click or drag to seek"</p>
        <ul class="notes" data-testid="notes">{note_list}</ul>
    }
}
