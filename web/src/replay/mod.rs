//! The replay page (`#/replay`, or `#/replay/{id}` to open one session): a
//! recorded session drives every live view, and what-if re-runs a trial's
//! recorded inputs with other thresholds, in this browser.
//!
//! Data flow: [`Recording`](crate::recording::Recording) (ranged reads of the .mcap) → a cache of state
//! frames, two seconds of session time per window → a detached [`Link`](crate::link::Link) →
//! the live page's views. The cursor moves by playing (0.1x to 10x), by
//! stepping one frame, by clicking the timeline, or by jumping to an event
//! of the session's index. Nothing is computed on the server. The session
//! being recorded opens too (the server's live view of it): "follow live"
//! keeps the cursor at its end as it grows, and any seek goes back.
//!
//! What-if: the whole session's `/tandem/flow_inputs` (read once, from the
//! chunks that hold them, and packed: [`CallLog`](tandem_shared::flow::calls::CallLog)) → the shared
//! [`Rerun`](tandem_shared::session::replay::Rerun) → decisions and modes drawn under the recorded ones on the
//! timeline, every difference marked and listed (`replay::differences`).
//! The modes of both come from the shared crate (`recorded_modes`, the
//! flow's own `EventKind::mode_after`): the page derives none itself.
//!
//! | module | what it is |
//! |---|---|
//! | this one | the page, and the session picker |
//! | `player` | the open session, its frame cache, the cursor, playback, what-if runs |
//! | `timeline` | playback controls and the timeline of modes and decisions |
//! | `what_if` | a what-if run's result, its differences, the panel that starts one |

use leptos::prelude::*;
use serde::Deserialize;
use tandem_shared::protocol::study::Study;
use tandem_shared::protocol::{ClientMessage, Role};
use tandem_shared::session::index::SessionPart;

use crate::link::Link;
use crate::live::{EventLog, ForcePlot, IntentionPanel, Ribbons, WorkcellView};
use crate::recording::{Source, fetch_text};
use crate::study::{StudyDraft, StudyFields};

use state::{REFRESH, Replay, TICK};
use timeline::{Controls, Timeline};
use what_if::{DecisionList, WhatIfPanel};

mod calls;
mod player;
mod state;
mod timeline;
mod what_if;

/// The id and the moment in `#/replay/{id}[@{s}]`, if any (`tandem_view::route`).
fn id_from_hash() -> Option<(String, Option<f64>)> {
    tandem_view::route::parse_replay_hash(&window().location().hash().unwrap_or_default())
}

/// A session file as `/api/sessions` lists it.
#[derive(Clone, Deserialize, PartialEq)]
struct ListedSession {
    id: String,
    size_bytes: u64,
    duration_s: f64,
    complete: bool,
    /// Set when the session rolled over into several files.
    #[serde(default)]
    part: Option<SessionPart>,
    /// The study it belongs to (a correction's, else as recorded).
    #[serde(default)]
    study: Option<Study>,
}

/// The listed files by session, newest session first: a session's parts
/// together, in order (the server lists files newest first).
fn by_session(list: Vec<ListedSession>) -> Vec<(String, Vec<ListedSession>)> {
    let mut sessions: Vec<(String, Vec<ListedSession>)> = Vec::new();
    for file in list {
        let session = file.part.as_ref().map_or_else(|| file.id.clone(), |p| p.session.clone());
        match sessions.iter_mut().find(|(s, _)| *s == session) {
            Some((_, files)) => files.push(file),
            None => sessions.push((session, vec![file])),
        }
    }
    for (_, files) in &mut sessions {
        files.sort_by_key(|f| f.part.as_ref().map_or(0, |p| p.number));
    }
    sessions
}

/// `link`: the page's own connection to the server, through which an
/// operator corrects a session's study (the replay itself runs on a
/// detached link of its own).
#[component]
pub fn ReplayPage(link: Link) -> impl IntoView {
    let server = link;
    let replay = Replay::new();
    if let Some((id, at)) = id_from_hash() {
        let then = at.map_or(player::Then::Stay, |s| player::Then::Seek(state::ns_of(s)));
        replay.open_then(Source::Server { id: id.clone() }, id, then);
    }
    let handle = set_interval_with_handle(move || replay.tick(), TICK).ok();
    // A live session's newer view: about one chunk (a second) each time.
    let refresh = set_interval_with_handle(move || replay.refresh(), REFRESH).ok();
    on_cleanup(move || {
        for h in [handle, refresh].into_iter().flatten() {
            h.clear();
        }
    });
    let link = replay.link;
    view! {
        <div class="replay">
            <section class="panel replay-source">
                <h2>"Sessions"</h2>
                <SessionPicker replay=replay link=server />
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
fn SessionPicker(replay: Replay, link: Link) -> impl IntoView {
    let sessions = LocalResource::new(|| async {
        let text = fetch_text("/api/sessions").await?;
        serde_json::from_str::<Vec<ListedSession>>(&text).map_err(|e| e.to_string())
    });
    // The files whose study is being corrected (a session in parts: all of
    // them), and the study they start from.
    let editing = RwSignal::new(None::<(Vec<String>, Study)>);
    let saved = move || sessions.refetch();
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
                    <tr><th>"session"</th><th>"study"</th><th>"length"</th><th>"size"</th><th></th></tr>
                    {by_session(list).into_iter().map(|(session, files)| {
                        // A session in parts: a row for the whole, then one per part.
                        let head = (files.len() > 1 || files[0].part.is_some()).then(|| {
                            let length: f64 = files.iter().map(|f| f.duration_s).sum();
                            let size: u64 = files.iter().map(|f| f.size_bytes).sum();
                            // The newest part's study: a study set goes on into the parts after.
                            let study = files.last().and_then(|f| f.study.clone()).unwrap_or_default();
                            let edit = (files.iter().map(|f| f.id.clone()).collect::<Vec<_>>(), study.clone());
                            view! {
                                <tr class="session-group" data-testid=format!("session-{session}")>
                                    <td>{format!("{session}: {} parts", files.len())}</td>
                                    <td data-testid=format!("session-study-{session}")>{study.describe()}</td>
                                    <td>{format!("{length:.0} s")}</td>
                                    <td>{format!("{:.1} MB", size as f64 / 1e6)}</td>
                                    <td><button data-testid=format!("edit-session-study-{session}") title="correct every part"
                                        on:click=move |_| editing.set(Some(edit.clone()))>"edit study"</button></td>
                                </tr>
                            }
                        });
                        let rows = files.into_iter().map(|s| {
                            let id = s.id.clone();
                            let label = match &s.part {
                                Some(p) => format!("part {}, from {:.0} s", p.number, p.from_s),
                                None => s.id.clone(),
                            };
                            let state = if s.complete { "" } else { " (recording or cut short)" };
                            let class = if s.part.is_some() { "session-part" } else { "" };
                            let study = s.study.clone().unwrap_or_default();
                            let edit = (vec![id.clone()], study.clone());
                            let open = id.clone();
                            view! {
                                <tr class=class>
                                    <td>{label}{state}</td>
                                    <td data-testid=format!("study-{id}")>{study.describe()}</td>
                                    <td>{format!("{:.0} s", s.duration_s)}</td>
                                    <td>{format!("{:.1} MB", s.size_bytes as f64 / 1e6)}</td>
                                    <td><button data-testid=format!("open-{id}")
                                        on:click=move |_| replay.open(Source::Server { id: open.clone() }, open.clone())>"open"</button>
                                        " "<button data-testid=format!("edit-study-{id}")
                                        on:click=move |_| editing.set(Some(edit.clone()))>"edit study"</button></td>
                                </tr>
                            }
                        }).collect_view();
                        view! { {head}{rows} }
                    }).collect_view()}
                </table>
            }.into_any(),
            Err(e) => view! { <p class="error">"Cannot list the server's sessions: "{e}</p> }.into_any(),
        })
    };
    view! {
        {list}
        {move || editing.get().map(|(ids, study)| view! { <StudyEditor link=link ids=ids study=study editing=editing saved=saved /> })}
        <label class="file">"or open a local .mcap file: "
            <input type="file" accept=".mcap" data-testid="open-file" on:change=on_file /></label>
    }
}

/// Corrects recorded files' study after the fact (`set_study` naming each
/// file: a session in parts has every part corrected): the server keeps
/// every correction in each file's sidecar.
#[component]
fn StudyEditor(
    link: Link,
    ids: Vec<String>,
    study: Study,
    editing: RwSignal<Option<(Vec<String>, Study)>>,
    saved: impl Fn() + Copy + Send + Sync + 'static,
) -> impl IntoView {
    let operator = move || link.role.get() == Role::Operator;
    let draft = StudyDraft::new(&study);
    // The ids of the commands sent and not yet answered.
    let pending = StoredValue::new(Vec::<u64>::new());
    let error = RwSignal::new(None::<String>);
    Effect::new(move |_| {
        let Some(reply) = link.last_reply.get() else { return };
        let Some(id) = reply.id.filter(|id| pending.with_value(|p| p.contains(id))) else { return };
        pending.update_value(|p| p.retain(|&p| p != id));
        if let Some(e) = reply.error {
            error.set(Some(format!("{}: {}", e.field.as_deref().unwrap_or("error"), e.message)));
        } else if pending.with_value(Vec::is_empty) && error.get_untracked().is_none() {
            editing.set(None);
            saved();
        }
    });
    let title = match ids.as_slice() {
        [one] => format!("Study of {one}"),
        many => format!("Study of {} and its {} parts", many[0], many.len()),
    };
    let save = move |_| {
        let study = draft.study();
        error.set(None);
        for session in &ids {
            pending.update_value(|p| p.push(link.next_id()));
            let (session, study) = (Some(session.clone()), study.clone());
            link.send(|id| ClientMessage::SetStudy { id, session, study });
        }
    };
    view! {
        <div class="study-editor" data-testid="study-editor">
            <h3>{title}</h3>
            <StudyFields draft=draft prefix="edit" disabled=false />
            <button data-testid="save-study" disabled=move || !operator() on:click=save>"save"</button>
            " "<button on:click=move |_| editing.set(None)>"cancel"</button>
            <Show when=move || !operator()><span class="range">" sign in on the live page to correct a study"</span></Show>
            <p class="error" data-testid="study-error">{move || error.get()}</p>
        </div>
    }
}
