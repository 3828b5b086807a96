//! The threshold panel: every threshold with a slider, a number field and its
//! valid range; apply sends the changed ones as one `set_thresholds`, revert
//! returns to the values in force. Observers see it read-only and may sign
//! in with the operator token.

use std::collections::BTreeMap;

use leptos::prelude::*;
use tandem_shared::protocol::{ClientMessage, Role, ThresholdRange};
use tandem_view::thresholds::{as_map, patch, range_text};

use crate::link::Link;

#[component]
pub fn ThresholdPanel(link: Link) -> impl IntoView {
    let current =
        Memo::new(move |_| link.hello.with(|h| h.as_ref().map(|h| as_map(&h.thresholds))).unwrap_or_default());
    let draft = RwSignal::new(BTreeMap::<String, f64>::new());
    // A new value in force (ours or someone else's) resets the draft.
    Effect::new(move |_| draft.set(current.get()));
    let operator = move || link.role.get() == Role::Operator;
    let apply_id = StoredValue::new(None::<u64>);
    let apply = move |_| {
        if let Some(patch) = patch(&draft.get_untracked(), &current.get_untracked()) {
            apply_id.set_value(Some(link.next_id()));
            link.send(|id| ClientMessage::SetThresholds { id, thresholds: patch });
        }
    };
    let error = move || {
        link.last_reply.with(|r| {
            r.as_ref()
                .filter(|r| !r.ok)
                .and_then(|r| r.error.as_ref())
                .map(|e| format!("{}: {}", e.field.as_deref().unwrap_or("error"), e.message))
        })
    };
    let rows = move || {
        link.hello.with(|h| {
            h.as_ref().map(|h| {
                h.threshold_ranges.iter().cloned().map(|r| threshold_row(r, draft, current, operator)).collect_view()
            })
        })
    };
    view! {
        <div class="thresholds" data-testid="thresholds">
            <SignIn link=link />
            <div class="threshold-rows">{rows}</div>
            <div class="actions">
                <button data-testid="apply" disabled=move || !operator() || draft.get() == current.get() on:click=apply>"apply"</button>
                <button data-testid="revert" disabled=move || draft.get() == current.get() on:click=move |_| draft.set(current.get_untracked())>"revert"</button>
            </div>
            <p class="error" data-testid="threshold-error">{error}</p>
            <h3>"Changes"</h3>
            <ChangeLog link=link />
        </div>
    }
}

fn threshold_row(
    r: ThresholdRange,
    draft: RwSignal<BTreeMap<String, f64>>,
    current: Memo<BTreeMap<String, f64>>,
    operator: impl Fn() -> bool + Copy + Send + Sync + 'static,
) -> impl IntoView {
    let field = r.field.clone();
    let f2 = field.clone();
    let f3 = field.clone();
    let value = Memo::new(move |_| draft.with(|d| d.get(&field).copied().unwrap_or_default()));
    let set = move |text: String| {
        if let Ok(v) = text.parse::<f64>() {
            draft.update(|d| {
                d.insert(f2.clone(), v);
            });
        }
    };
    let set2 = set.clone();
    let changed = move || draft.with(|d| d.get(&f3).copied()) != current.with(|c| c.get(&f3).copied());
    let step = ((r.max - r.min) / 200.0).to_string();
    let id = format!("threshold-{}", r.field);
    // Two lines, to fit a side column: the name and the valid range, then
    // the slider and the number.
    view! {
        <div class="threshold-row" class:changed=changed data-field=r.field.clone()>
            <label class="name" for=id.clone()>{r.field.clone()}</label>
            <span class="range">{range_text(&r)}</span>
            <input type="range" min=r.min.to_string() max=r.max.to_string() step=step.clone()
                aria-label=format!("{} (slider)", r.field)
                prop:value=move || value.get().to_string() disabled=move || !operator()
                on:input=move |e| set(event_target_value(&e)) />
            <input type="number" class="number" id=id min=r.min.to_string() max=r.max.to_string() step=step
                prop:value=move || value.get().to_string() disabled=move || !operator()
                on:change=move |e| set2(event_target_value(&e)) />
        </div>
    }
}

#[component]
pub fn SignIn(link: Link) -> impl IntoView {
    let token = RwSignal::new(String::new());
    let operator = move || link.role.get() == Role::Operator;
    view! {
        <div class="sign-in">
            <Show when=operator fallback=move || view! {
                <span class="role" data-testid="role">"observer (read-only)"</span>
                <input type="password" placeholder="operator token" data-testid="token"
                    prop:value=move || token.get() on:input=move |e| token.set(event_target_value(&e)) />
                <button data-testid="sign-in" on:click=move |_| link.sign_in(token.get_untracked())>"sign in"</button>
            }>
                <span class="role operator" data-testid="role">"operator"</span>
            </Show>
        </div>
    }
}

#[component]
fn ChangeLog(link: Link) -> impl IntoView {
    let entries = move || {
        link.threshold_changes.with(|changes| {
            changes
                .iter()
                .rev()
                .map(|c| {
                    let what = c.fields.iter().map(|(k, old, new)| format!("{k} {old} → {new}")).collect::<Vec<_>>();
                    let line = format!("t = {:.2} s, {}: {}", c.t, c.by, what.join(", "));
                    view! { <li>{line}</li> }
                })
                .collect_view()
        })
    };
    view! { <ul class="changes" data-testid="threshold-changes">{entries}</ul> }
}
