//! The questionnaires due, on the live page (with `tandem serve --study`):
//! the server's list (`study_progress.questionnaires_due`), each with a
//! button that asks for its one-time link (`questionnaire_link`). The link
//! comes back in the reply, to this page only, and is shown for the
//! participant to open (a tablet, this screen); the server decides what is
//! due, makes the link and spends it (`server/src/serve/questionnaire.rs`).

use leptos::prelude::*;
use tandem_shared::protocol::study::{QuestionnaireDue, QuestionnaireLink};
use tandem_shared::protocol::{ClientMessage, Role};

use crate::link::Link;

#[component]
pub fn QuestionnairesDue(link: Link, #[prop(into)] due: Signal<Vec<QuestionnaireDue>>) -> impl IntoView {
    let operator = move || link.role.get() == Role::Operator;
    let asked = StoredValue::new(None::<u64>);
    let issued = RwSignal::new(None::<QuestionnaireLink>);
    let refused = RwSignal::new(None::<String>);
    Effect::new(move |_| {
        let Some(reply) = link.last_reply.get() else { return };
        if reply.id.is_none() || reply.id != asked.get_value() {
            return;
        }
        asked.set_value(None);
        refused.set(reply.error.map(|e| e.message));
        if reply.link.is_some() {
            issued.set(reply.link);
        }
    });
    let ask = move |d: QuestionnaireDue| {
        asked.set_value(Some(link.next_id()));
        link.send(|id| ClientMessage::QuestionnaireLink {
            id,
            participant: d.participant,
            questionnaire: d.questionnaire,
            system: d.system,
        });
    };
    let origin = || web_sys::window().and_then(|w| w.location().origin().ok()).unwrap_or_default();
    view! {
        <Show when=move || !due.with(Vec::is_empty) || issued.with(Option::is_some)>
            <div class="questionnaires" data-testid="questionnaires">
                <p>"questionnaires due:"</p>
                <ul>
                    {move || due.get().into_iter().map(|d| {
                        let label = d.label.clone();
                        view! {
                            <li data-testid="questionnaire-due">{label}" "
                                <button data-testid="questionnaire-link" disabled=move || !operator()
                                    title="a one-time link for the participant, valid for two hours"
                                    on:click=move |_| ask(d.clone())>"make link"</button>
                            </li>
                        }
                    }).collect_view()}
                </ul>
                {move || issued.get().map(|l| {
                    let url = format!("{}{}", origin(), l.path);
                    view! {
                        <p>"link for "{l.participant.clone()}": "
                            <a data-testid="questionnaire-url" href=url.clone() target="_blank" rel="noopener noreferrer">{url.clone()}</a>
                        </p>
                    }
                })}
                {move || refused.get().map(|m| view! { <p class="error" data-testid="questionnaire-refused">{m}</p> })}
            </div>
        </Show>
    }
}
