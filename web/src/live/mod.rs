//! The live page: the workcell drawn to scale, the intention panel, the
//! ribbons, the force plot, the event log and the threshold panel, all
//! driven by the [`Link`]'s signals.
//!
//! Structure is built once per `hello` (the trees and regions do not change
//! within a connection); per-frame updates touch only attributes and text.
//!
//! One file per part of the page: [`workcell`] (the two projections),
//! [`intentions`] (tree, mode machine, timers, queue), [`plots`] (ribbons
//! and force); the event log and the simulation's controls are here.

mod intentions;
mod plots;
mod workcell;

use leptos::prelude::*;
use tandem_shared::protocol::{ClientMessage, Role, SimAction, StateFrame};

pub use intentions::{IntentionPanel, tree_node};
pub use plots::{ForcePlot, Ribbons};
pub use workcell::WorkcellView;

use crate::link::Link;
use crate::study::StudyPanel;
use crate::thresholds::ThresholdPanel;
use crate::trial::TrialPanel;

#[component]
pub fn LivePage(link: Link) -> impl IntoView {
    view! {
        <div class="live">
            <section class="panel workcell-panel">
                <h2>"Workcell"</h2>
                <WorkcellView link=link />
            </section>
            <section class="panel intention-panel">
                <h2>"Intentions"</h2>
                <IntentionPanel link=link />
            </section>
            <section class="panel ribbons-panel">
                <h2>"Most likely intention, last 30 s"</h2>
                <Ribbons link=link />
            </section>
            <section class="panel force-panel">
                <h2>"Force at the tool (500 Hz)"</h2>
                <ForcePlot link=link />
            </section>
            <section class="panel events-panel">
                <h2>"Events"</h2>
                <EventLog link=link />
            </section>
            <section class="panel thresholds-panel">
                <h2>"Thresholds"</h2>
                <ThresholdPanel link=link />
                <SimControls link=link />
                <StudyPanel link=link />
                <TrialPanel link=link />
            </section>
        </div>
    }
}

/// A number for display: `digits` decimals, or a dash.
pub fn fixed(value: Option<f64>, digits: usize) -> String {
    value.map_or_else(|| "–".to_owned(), |v| format!("{v:.digits$}"))
}

fn posterior(frame: &StateFrame, name: &str) -> Option<f64> {
    frame.posteriors.iter().find(|(n, _)| n == name).map(|(_, p)| *p)
}

// ------------------------------------------------------------------- events

/// The flow's events, who did what (e-stops, resumes, resets, simulation
/// controls) and the researchers' notes, newest first.
#[component]
pub fn EventLog(link: Link) -> impl IntoView {
    let lines = move || {
        let mut lines: Vec<(f64, &'static str, String)> = link.events.with(|events| {
            events
                .iter()
                .rev()
                .take(60)
                .map(|e| {
                    let detail = e.kind.region().map(|r| format!(" {r}")).unwrap_or_default();
                    (e.t, "kind", format!("{}{detail}", e.kind.as_str()))
                })
                .collect()
        });
        link.actions
            .with(|actions| lines.extend(actions.iter().rev().take(60).map(|(t, a)| (*t, "action", a.clone()))));
        link.notes.with(|notes| lines.extend(notes.iter().rev().take(60).map(|(t, n)| (*t, "note", n.clone()))));
        // Newest first; at the same time: action, then kind, then note.
        lines.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(b.1)));
        lines.truncate(60);
        lines
    };
    view! {
        <ol class="event-log" data-testid="event-log" reversed>
            {move || lines().into_iter().map(|(t, class, text)| {
                view! { <li><span class="t">{format!("{t:.2} s")}</span>" "<span class=class>{text}</span></li> }
            }).collect_view()}
        </ol>
    }
}

// -------------------------------------------------------------- simulation

#[component]
fn SimControls(link: Link) -> impl IntoView {
    let operator = move || link.role.get() == Role::Operator;
    let simulated = move || link.hello.with(|h| h.as_ref().is_some_and(|h| h.simulated));
    let sim = move |action: SimAction, periods: Option<u32>, factor: Option<f64>| {
        move |_| {
            link.send(|id| ClientMessage::SimControl { id, action, periods, factor });
        }
    };
    view! {
        <Show when=simulated>
            <div class="sim-controls">
                <h3>"Simulation"</h3>
                <button disabled=move || !operator() on:click=sim(SimAction::Pause, None, None)>"pause"</button>
                <button disabled=move || !operator() on:click=sim(SimAction::Play, None, None)>"play"</button>
                <button disabled=move || !operator() on:click=sim(SimAction::Step, Some(17), None)>"step 1/30 s"</button>
                <button disabled=move || !operator() on:click=sim(SimAction::Speed, None, Some(1.0))>"1×"</button>
                <button disabled=move || !operator() on:click=sim(SimAction::Speed, None, Some(4.0))>"4×"</button>
                <button disabled=move || !operator() on:click=move |_| { link.send(|id| ClientMessage::ResetTrial { id }); }>"reset trial"</button>
            </div>
        </Show>
    }
}
