//! What-if: the result of a re-run of the whole session, the list of its
//! differences from the recorded decisions, and the panel that sets the
//! thresholds, flow and κ to re-run with.

use std::collections::BTreeMap;

use leptos::prelude::*;
use tandem_shared::flow::itvt::Flow;
use tandem_shared::protocol::ThresholdRange;
use tandem_view::thresholds::{as_map, range_text};

use super::state::{Replay, ns_of};

#[component]
pub(super) fn DecisionList(replay: Replay) -> impl IntoView {
    let rows = move || {
        replay.opened.with(|o| {
            o.as_ref().map(|o| {
                o.decisions
                    .iter()
                    .map(|d| {
                        let ns = ns_of(d.session_s);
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
pub(super) fn WhatIfPanel(replay: Replay) -> impl IntoView {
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
                let ns = ns_of(d.session_s());
                view! { <li data-testid="difference"><button on:click=move |_| replay.seek(ns)>{d.summary.clone()}</button></li> }
            }).collect_view();
            let headline = if w.differences.is_empty() {
                format!("{} trial(s): the re-run makes the recorded decisions exactly ({} of them).", w.trials, w.decisions.len())
            } else {
                format!("{} trial(s): {} difference(s).", w.trials, w.differences.len())
            };
            view! { <p data-testid="whatif-summary">{headline}</p><ul class="differences">{items}</ul> }
        }))
    };
    view! {
        <p class="legend">"Re-run the whole session with these thresholds (the recorded inputs, in this browser)."</p>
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
                on:click=move |_| replay.what_if(draft.get_untracked(), flow.get_untracked(), kappa.get_untracked())>"re-run session"</button>
            <button on:click=move |_| draft.set(recorded.get_untracked())>"recorded values"</button>
        </div>
        {summary}
    }
}
