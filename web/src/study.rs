//! Study bookkeeping on the live page: which participant, condition and
//! trial the session being recorded belongs to (`set_study`), and notes
//! about moments of it (`note`). The server records both and tells every
//! client; this panel only sends and shows.
//!
//! The note key ([`NOTE_KEY`], outside a text field) takes the moment: the
//! sample time of the frame on screen when it is pressed, then puts the
//! cursor in the note field. Enter sends the note at that moment, however
//! long the typing took; Escape is the e-stop, as everywhere.

use leptos::prelude::*;
use tandem_shared::protocol::study::Study;
use tandem_shared::protocol::{ClientMessage, Role};
use tandem_view::study::StudyText;
use wasm_bindgen::JsCast;

use crate::link::Link;

/// The key that begins a note at the moment on screen (`KeyboardEvent.key`).
pub const NOTE_KEY: &str = "n";

/// Whether a key event comes from a place that takes text: the note key
/// must not fire while someone types a token or a threshold.
pub(crate) fn in_text_field(e: &web_sys::KeyboardEvent) -> bool {
    e.target().and_then(|t| t.dyn_into::<web_sys::Element>().ok()).is_some_and(|el| {
        matches!(el.tag_name().as_str(), "INPUT" | "TEXTAREA" | "SELECT")
            || el.closest("[contenteditable]").ok().flatten().is_some()
    })
}

/// A study being edited, a signal per field of its [`StudyText`].
#[derive(Clone, Copy)]
pub struct StudyDraft {
    participant: RwSignal<String>,
    condition: RwSignal<String>,
    trial: RwSignal<String>,
}

impl StudyDraft {
    pub fn new(study: &Study) -> Self {
        let draft = StudyDraft {
            participant: RwSignal::new(String::new()),
            condition: RwSignal::new(String::new()),
            trial: RwSignal::new(String::new()),
        };
        draft.fill(study);
        draft
    }

    pub fn fill(self, study: &Study) {
        let text = StudyText::of(study);
        self.participant.set(text.participant);
        self.condition.set(text.condition);
        self.trial.set(text.trial);
    }

    /// The study as typed ([`StudyText::study`]).
    pub fn study(self) -> Study {
        StudyText {
            participant: self.participant.get_untracked(),
            condition: self.condition.get_untracked(),
            trial: self.trial.get_untracked(),
        }
        .study()
    }
}

/// The participant, condition and trial fields of `draft`; their ids and
/// test ids are `{prefix}-participant` and so on.
#[component]
pub fn StudyFields(draft: StudyDraft, prefix: &'static str, #[prop(into)] disabled: Signal<bool>) -> impl IntoView {
    let field = move |name: &'static str, value: RwSignal<String>, placeholder: &'static str, number: bool| {
        let id = format!("{prefix}-{name}");
        view! {
            <label for=id.clone()>{name}</label>
            <input id=id.clone() data-testid=id type=if number { "number" } else { "text" } min="1" step="1"
                placeholder=placeholder disabled=move || disabled.get()
                prop:value=move || value.get() on:input=move |e| value.set(event_target_value(&e)) />
        }
    };
    view! {
        <div class="study-fields">
            {field("participant", draft.participant, "P07", false)}
            {field("condition", draft.condition, "hit_itvt", false)}
            {field("trial", draft.trial, "", true)}
        </div>
    }
}

#[component]
pub fn StudyPanel(link: Link) -> impl IntoView {
    let operator = move || link.role.get() == Role::Operator;
    let current = Memo::new(move |_| link.hello.with(|h| h.as_ref().and_then(|h| h.study.clone())));
    let draft = StudyDraft::new(&Study::default());
    // The study in force (ours or another operator's) fills the form.
    Effect::new(move |_| draft.fill(&current.get().map(|m| m.study).unwrap_or_default()));
    let set_study = move |_| {
        let study = draft.study();
        link.send(|id| ClientMessage::SetStudy { id, session: None, study });
    };
    let in_force = move || {
        current.get().map_or_else(
            || "not set".to_owned(),
            |m| format!("{} (set by {} at {:.1} s)", m.study.describe(), m.changed_by, m.t),
        )
    };

    let text = RwSignal::new(String::new());
    // The moment a note is about, taken when it was begun.
    let note_at = RwSignal::new(None::<f64>);
    let field = NodeRef::<leptos::html::Input>::new();
    let frame_t = move || link.frame.with_untracked(|f| f.as_ref().map(|f| f.t));
    let begin_note = move || {
        note_at.set(frame_t());
        if let Some(input) = field.get_untracked() {
            let _ = input.focus();
        }
    };
    let send_note = move || {
        let words = text.get_untracked();
        if words.trim().is_empty() {
            return;
        }
        let t = note_at.get_untracked().or_else(frame_t);
        if link.send(|id| ClientMessage::Note { id, text: words, t }) {
            text.set(String::new());
            note_at.set(None);
        }
    };
    let key = window_event_listener(leptos::ev::keydown, move |e| {
        let plain = !(e.ctrl_key() || e.meta_key() || e.alt_key() || e.repeat());
        if plain && e.key().eq_ignore_ascii_case(NOTE_KEY) && !in_text_field(&e) && operator() {
            e.prevent_default();
            begin_note();
        }
    });
    on_cleanup(move || key.remove());
    let on_note_key = move |e: leptos::ev::KeyboardEvent| {
        if e.key() == "Enter" {
            e.prevent_default();
            send_note();
        }
    };
    let moment = move || note_at.get().map(|t| format!("at {t:.2} s")).unwrap_or_else(|| "at the moment sent".into());

    view! {
        <div class="study" data-testid="study">
            <h3>"Study"</h3>
            <p class="in-force" data-testid="study-in-force">{in_force}</p>
            <StudyFields draft=draft prefix="study" disabled=Signal::derive(move || !operator()) />
            <button data-testid="set-study" disabled=move || !operator() on:click=set_study>"set study"</button>
            <div class="note-row">
                <label for="note-text">"note "<kbd>"N"</kbd>" "<span class="range" data-testid="note-moment">{moment}</span></label>
                <input id="note-text" node_ref=field data-testid="note-text" placeholder="participant paused" disabled=move || !operator()
                    aria-keyshortcuts="N" prop:value=move || text.get()
                    on:focus=move |_| if note_at.get_untracked().is_none() { note_at.set(frame_t()) }
                    on:input=move |e| text.set(event_target_value(&e)) on:keydown=on_note_key />
                <button data-testid="add-note" disabled=move || !operator() on:click=move |_| send_note()>"add note"</button>
            </div>
        </div>
    }
}
