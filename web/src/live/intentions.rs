//! The intention panel: the active tree with its posteriors, the mode
//! machine of Fig. 5 with the thresholds on its edges, the dwell timers and
//! the task queue.

use leptos::prelude::*;
use tandem_shared::flow::itvt::{Mode, Tree};
use tandem_shared::hit::tree::NodeSpec;
use tandem_shared::protocol::StateFrame;

use super::{fixed, posterior};
use crate::link::Link;
use crate::palette::colour;

#[component]
pub fn IntentionPanel(link: Link) -> impl IntoView {
    let active = Memo::new(move |_| link.frame.with(|f| f.as_ref().map(|f| f.tree)));
    let tree_view = move || {
        let tree = active.get()?;
        link.hello.with(|h| {
            let h = h.as_ref()?;
            let spec = if tree == Tree::It { h.trees.it.clone() } else { h.trees.vt.clone() };
            Some(view! { <ul class="tree">{node_view(link, spec, true)}</ul> })
        })
    };
    let number = move |read: fn(&StateFrame) -> String| move || link.frame.with(|f| f.as_ref().map(read));
    view! {
        <div class="intentions">
            <div class="tree-box">
                <h3>{move || match active.get() { Some(Tree::It) => "IT tree", Some(Tree::Vt) => "VT tree", None => "tree" }}</h3>
                <div data-testid="tree">{tree_view}</div>
            </div>
            <div class="flow-box">
                <h3>"Mode (Fig. 5)"</h3>
                <ModeMachine link=link />
                <h3>"Dwell timers"</h3>
                <Timers link=link />
                <h3>"Task queue"</h3>
                <p class="queue" data-testid="queue">
                    {move || link.frame.with(|f| f.as_ref().map(|f| if f.queue.is_empty() { "empty".to_owned() } else { f.queue.join(" → ") }))}
                </p>
                <p class="clock">"t = " <span data-testid="sim-time">{number(|f| format!("{:.2}", f.t))}</span> " s"</p>
            </div>
        </div>
    }
}

/// One node and its subtree; the root itself is not drawn (its posterior is 1).
fn node_view(link: Link, spec: NodeSpec, root: bool) -> AnyView {
    let children = spec.children.into_iter().map(|c| node_view(link, c, false)).collect_view();
    if root {
        return children.into_any();
    }
    let name = spec.name.clone();
    let value = Memo::new(move |_| link.frame.with(|f| f.as_ref().and_then(|f| posterior(f, &name))));
    tree_node(spec.name, value, children)
}

/// One node of a drawn tree: its name, a bar for its posterior, the number,
/// and its children below.
pub fn tree_node(name: String, value: Memo<Option<f64>>, children: impl IntoView + 'static) -> AnyView {
    let label = name.clone();
    view! {
        <li>
            <div class="node" data-node=name>
                <span class="name">{label}</span>
                <span class="bar"><span class="fill" style:background=colour(&name)
                    style:width=move || format!("{:.1}%", 100.0 * value.get().unwrap_or(0.0))></span></span>
                <span class="value">{move || fixed(value.get(), 3)}</span>
            </div>
            <ul>{children}</ul>
        </li>
    }
    .into_any()
}

#[component]
fn ModeMachine(link: Link) -> impl IntoView {
    let mode = Memo::new(move |_| link.frame.with(|f| f.as_ref().map(|f| f.mode)));
    let t = move || link.hello.with(|h| h.as_ref().map(|h| h.thresholds)).unwrap_or_default();
    let state = move |m: Mode, x: f64| {
        let class = move || if mode.get() == Some(m) { "state lit" } else { "state" };
        view! {
            <g class=class data-mode=m.as_str()>
                <rect x=format!("{x}") y="40" width="150" height="40" rx="8" />
                <text x=format!("{}", x + 75.0) y="65" text-anchor="middle">{m.as_str()}</text>
            </g>
        }
    };
    view! {
        <svg viewBox="0 0 620 180" class="mode-machine" data-testid="mode-machine">
            {state(Mode::Coexistence, 10.0)}
            {state(Mode::Approach, 235.0)}
            {state(Mode::Guidance, 460.0)}
            <path class="arrow" d="M160,60 H235" />
            <text class="edge" x="197" y="25" text-anchor="middle">{move || format!("P(coop) > {} for {} s", t().coop_enter, t().coop_dwell_s)}</text>
            <path class="arrow" d="M385,60 H460" />
            <text class="edge" x="422" y="25" text-anchor="middle">{move || format!("force > {} N", t().contact_force_n)}</text>
            <path class="arrow" d="M310,80 V110 H85 V80" />
            <text class="edge" x="197" y="128" text-anchor="middle">{move || format!("P(abnormal) > {} for {} s", t().abnormal_enter, t().abnormal_dwell_s)}</text>
            <path class="arrow" d="M535,80 V150 H60 V80" />
            <text class="edge" x="300" y="170" text-anchor="middle">{move || format!("release: force < {} N for {} s", t().release_force_n, t().release_dwell_s)}</text>
        </svg>
    }
}

/// The span of a dwell timer's bar (s), unless its threshold is longer.
const TIMER_SCALE_S: f64 = 5.0;

/// Where `s` lies on the bar of a timer whose threshold is `limit_s`: a
/// fixed time scale, so that a changed threshold moves its mark.
fn on_timer_scale(s: f64, limit_s: f64) -> String {
    let scale = TIMER_SCALE_S.max(1.25 * limit_s);
    format!("{:.1}%", (100.0 * s / scale).min(100.0))
}

#[component]
fn Timers(link: Link) -> impl IntoView {
    let t = move || link.hello.with(|h| h.as_ref().map(|h| h.thresholds)).unwrap_or_default();
    let timer = move |label: &'static str, value: fn(&StateFrame) -> f64, limit: Box<dyn Fn() -> f64 + Send + Sync>| {
        let limit = std::sync::Arc::new(limit);
        let l2 = limit.clone();
        let l3 = limit.clone();
        let now = move || link.frame.with(|f| f.as_ref().map_or(0.0, value));
        view! {
            <div class="timer" data-timer=label>
                <span class="name">{label}</span>
                <span class="bar">
                    <span class="fill" style:width=move || on_timer_scale(now(), limit())></span>
                    <span class="mark" title="threshold" style:left=move || on_timer_scale(l3(), l3())></span>
                </span>
                <span class="value">{move || format!("{:.2} / {} s", now(), l2())}</span>
            </div>
        }
    };
    view! {
        <div class="timers" data-testid="timers">
            <p class="aligning">{move || link.frame.with(|f| f.as_ref().map(|f| {
                let running = f.timers.alignment_region.as_deref().map_or("no region above the threshold".to_owned(), |r| format!("region {r} above the threshold"));
                match &f.timers.aligning { Some(a) => format!("{running}; aligning with {a}"), None => running }
            }))}</p>
            {timer("alignment", |f| f.timers.alignment_s, Box::new(move || t().align_dwell_s))}
            {timer("cooperation", |f| f.timers.cooperation_s, Box::new(move || t().coop_dwell_s))}
            {timer("abnormal", |f| f.timers.abnormal_s, Box::new(move || t().abnormal_dwell_s))}
            {timer("release", |f| f.timers.release_s, Box::new(move || t().release_dwell_s))}
        </div>
    }
}
