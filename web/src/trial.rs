//! The system in force and the trials, on the live page: the system
//! (`set_system`, offered only while the robot is held and no trial is
//! open, as the server requires), a trial's start and end (`trial_start`,
//! `trial_end` completed or invalid with its reason) and failure marks
//! (`mark_failure`, the button or [`FAILURE_KEY`]); with `tandem serve
//! --study`, where the plan stands, its next step (`study_next`) and the
//! questionnaires due ([`crate::questionnaire`]). The server checks every
//! one and records it (`tandem_shared::protocol::trial`); this panel only
//! sends, and shows what the frames say.

use leptos::prelude::*;
use tandem_shared::protocol::trial::Outcome;
use tandem_shared::protocol::{ClientMessage, Role};
use tandem_shared::robot::controller::System;
use tandem_view::trial::TrialControls;

use crate::link::Link;
use crate::questionnaire::QuestionnairesDue;
use crate::study::in_text_field;

/// The key that marks a part left unassembled (`KeyboardEvent.key`).
pub const FAILURE_KEY: &str = "f";

#[component]
pub fn TrialPanel(link: Link) -> impl IntoView {
    let operator = move || link.role.get() == Role::Operator;
    // A memo: it changes when the system does, not with every frame, so
    // that the choice the operator is making is not reset 30 times a second.
    let system = Memo::new(move |_| {
        link.frame.with(|f| f.as_ref().map(|f| f.system)).or_else(|| link.hello.with(|h| h.as_ref().map(|h| h.system)))
    });
    // With `tandem serve --study`: where the plan stands, as the server says.
    let progress = Memo::new(move |_| link.hello.with(|h| h.as_ref().and_then(|h| h.study_progress.clone())));
    let controls = Memo::new(move |_| {
        let (held, open) = link.frame.with(|f| f.as_ref().map_or((false, false), |f| (f.estopped, f.trial_open)));
        let planned_left = progress.with(|p| p.as_ref().is_some_and(|p| p.next.is_some()));
        TrialControls::of(operator(), held, open, planned_left)
    });
    let due =
        Signal::derive(move || progress.with(|p| p.as_ref().map(|p| p.questionnaires_due.clone()).unwrap_or_default()));
    let choice = RwSignal::new(System::default());
    Effect::new(move |_| {
        if let Some(s) = system.get() {
            choice.set(s);
        }
    });
    let on_choice = move |e: leptos::ev::Event| {
        if let Ok(s) = event_target_value(&e).parse::<System>() {
            choice.set(s);
        }
    };
    let reason = RwSignal::new(String::new());
    let end = move |outcome: Outcome| {
        move |_| {
            let text = reason.get_untracked();
            let reason_sent = (!text.trim().is_empty()).then_some(text);
            if link.send(|id| ClientMessage::TrialEnd { id, outcome, reason: reason_sent }) {
                reason.set(String::new());
            }
        }
    };
    let mark_failure = move || {
        link.send(|id| ClientMessage::MarkFailure { id, part: None });
    };
    let key = window_event_listener(leptos::ev::keydown, move |e| {
        let plain = !(e.ctrl_key() || e.meta_key() || e.alt_key() || e.repeat());
        if plain && e.key().eq_ignore_ascii_case(FAILURE_KEY) && !in_text_field(&e) && controls.get_untracked().end {
            e.prevent_default();
            mark_failure();
        }
    });
    on_cleanup(move || key.remove());
    // A memo, so that what depends on it is drawn again when a trial opens
    // or ends, not with every frame (an element redrawn 30 times a second
    // is one a click can miss).
    let trial_open = Memo::new(move |_| link.frame.with(|f| f.as_ref().is_some_and(|f| f.trial_open)));
    let trial_state = move || if trial_open.get() { "trial open" } else { "no trial open" };
    view! {
        <div class="trial" data-testid="trial">
            <h3>"System and trial"</h3>
            <p class="in-force">
                "system: "<strong data-testid="system">{move || system.get().map_or("–", System::label)}</strong>
                " · "<span data-testid="trial-state">{trial_state}</span>
            </p>
            {move || progress.get().map(|p| {
                let open = trial_open.get();
                let step = match (&p.next, open) {
                    (Some(next), true) => format!("now: {}", next.label),
                    (Some(next), false) => format!("next: {}", next.label),
                    (None, _) => "every planned trial has ended".to_owned(),
                };
                let deviations = p.deviations.len();
                view! {
                    <div class="study-progress" data-testid="study-progress">
                        <p>"study "<strong>{p.study.clone()}</strong>" · "
                            <span data-testid="study-ended">{format!("{} of {} trials ended", p.ended, p.planned)}</span>
                            {(deviations > 0).then(|| format!(" · {deviations} deviations"))}</p>
                        <p data-testid="study-step">{step}</p>
                        <button data-testid="study-next" disabled=move || !controls.get().study_next
                            title="sets the plan's system (the robot held), the study fields, and starts the trial"
                            on:click=move |_| { link.send(|id| ClientMessage::StudyNext { id }); }>
                            "start the next planned trial"</button>
                    </div>
                }
            })}
            <QuestionnairesDue link=link due=due />
            <div class="system-row">
                <select data-testid="system-choice" aria-label="system" disabled=move || !controls.get().set_system
                    on:change=on_choice>
                    {System::ALL.iter().map(|s| {
                        let s = *s;
                        view! { <option value=s.as_str() selected=move || choice.get() == s>{s.label()}</option> }
                    }).collect_view()}
                </select>
                <button data-testid="set-system" disabled=move || !controls.get().set_system
                    title="only while the robot is held and no trial is open"
                    on:click=move |_| { let system = choice.get_untracked(); link.send(|id| ClientMessage::SetSystem { id, system }); }>
                    "set system"</button>
            </div>
            <div class="trial-row">
                <button data-testid="trial-start" disabled=move || !controls.get().start
                    on:click=move |_| { link.send(|id| ClientMessage::TrialStart { id }); }>"start trial"</button>
                <button data-testid="trial-completed" disabled=move || !controls.get().end on:click=end(Outcome::Completed)>"end: completed"</button>
                <input data-testid="trial-reason" aria-label="reason" placeholder="why it is invalid" disabled=move || !controls.get().end
                    prop:value=move || reason.get() on:input=move |e| reason.set(event_target_value(&e)) />
                <button data-testid="trial-invalid" disabled=move || !controls.get().end || reason.get().trim().is_empty()
                    on:click=end(Outcome::Invalid)>"end: invalid"</button>
                <button data-testid="mark-failure" aria-keyshortcuts="F" disabled=move || !controls.get().end
                    on:click=move |_| mark_failure()>"failure "<kbd>"F"</kbd></button>
            </div>
        </div>
    }
}
