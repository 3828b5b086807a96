//! Tandem's operator UI, a Leptos client-side app compiled to WebAssembly
//! and served by `tandem serve` from `static/`.
//!
//! Four pages: the live view (`#/`), the tree lab (`#/lab`) and the Study
//! page (`#/study`) on one websocket [`link::Link`], and the replay of
//! recorded sessions (`#/replay`), which drives the same views from a
//! file. The lab runs the shared tracker crate in the browser, so what it
//! computes is what the server computes.
//!
//! | module | what it is |
//! |---|---|
//! | [`link`] | the websocket: reconnection, signals, commands |
//! | [`live`] | the live page's views |
//! | [`thresholds`] | the threshold panel and operator sign-in |
//! | [`study`] | participant, condition and trial of the session; notes (key N) |
//! | [`trial`] | the system in force, trials' start and end, failure marks (key F) |
//! | [`questionnaire`] | the questionnaires due, and their one-time links |
//! | [`study_page`] | the Study page: the plan's progress, the report's tables and plots |
//! | [`lab`] | the tree lab's page (its computation: `tandem_shared::sim::lab`) |
//! | [`recording`] | a session's .mcap read by byte ranges (server or local file) |
//! | [`replay`] | the replay page: playback, seeking, what-if re-runs |
//! | [`palette`] | one colour per intention, colour-blind safe |
//! | [`perf`] | figures the browser tests read off `window.__tandem` |
//!
//! What the pages draw and send is computed in `tandem-view` (`web/view/`):
//! the frames' history, the projections, the timeline's geometry, threshold
//! patches, study fields and the trial controls, without Leptos, so that
//! their tests run natively.

pub mod lab;
pub mod link;
pub mod live;
pub mod palette;
pub mod perf;
pub mod questionnaire;
pub mod recording;
pub mod replay;
pub mod study;
pub mod study_page;
pub mod thresholds;
pub mod trial;

use leptos::prelude::*;
use tandem_shared::protocol::ClientMessage;

use crate::link::{Link, Status};

/// The key that stops the robot from any page (`KeyboardEvent.key`).
const ESTOP_KEY: &str = "Escape";

#[derive(Debug, Clone, Copy, PartialEq)]
enum Page {
    Live,
    Lab,
    Study,
    Replay,
}

fn page_from_hash() -> Page {
    let hash = window().location().hash().unwrap_or_default();
    if hash.starts_with("#/lab") {
        Page::Lab
    } else if hash.starts_with("#/study") {
        Page::Study
    } else if hash.starts_with("#/replay") {
        Page::Replay
    } else {
        Page::Live
    }
}

#[component]
fn App() -> impl IntoView {
    let link = Link::connect();
    let page = RwSignal::new(page_from_hash());
    let listener = window_event_listener(leptos::ev::hashchange, move |_| page.set(page_from_hash()));
    on_cleanup(move || listener.remove());
    let estop = move || {
        link.send(|id| ClientMessage::Estop { id });
    };
    // The e-stop key works from anywhere on every page, inside a text field
    // too: nothing else on the page uses it.
    let estop_key = window_event_listener(leptos::ev::keydown, move |e| {
        if e.key() == ESTOP_KEY && !e.repeat() {
            e.prevent_default();
            estop();
        }
    });
    on_cleanup(move || estop_key.remove());
    view! {
        <header>
            <h1>"Tandem"</h1>
            <nav>
                <a href="#/" class:current=move || page.get() == Page::Live>"live"</a>
                <a href="#/lab" class:current=move || page.get() == Page::Lab>"tree lab"</a>
                <a href="#/study" data-testid="nav-study" class:current=move || page.get() == Page::Study>"study"</a>
                <a href="#/replay" class:current=move || page.get() == Page::Replay>"replay"</a>
            </nav>
            <StatusBar link=link />
            <button class="estop" data-testid="estop" title="stop the robot now (any client may; key: Esc)"
                aria-keyshortcuts=ESTOP_KEY
                on:click=move |_| estop()>"E-STOP "<kbd>"Esc"</kbd></button>
        </header>
        <Banner link=link />
        <main class:stale=move || page.get() == Page::Live && link.silent_s.get().is_some()>
            {move || match page.get() {
                Page::Live => view! { <live::LivePage link=link /> }.into_any(),
                Page::Lab => view! { <lab::LabPage link=link /> }.into_any(),
                Page::Study => view! { <study_page::StudyPage link=link /> }.into_any(),
                Page::Replay => view! { <replay::ReplayPage link=link /> }.into_any(),
            }}
        </main>
    }
}

#[component]
fn StatusBar(link: Link) -> impl IntoView {
    let status = move || match link.status.get() {
        Status::Connecting => "connecting".to_owned(),
        Status::Open => "connected".to_owned(),
        Status::Lost { .. } => "disconnected".to_owned(),
    };
    let estopped = move || link.frame.with(|f| f.as_ref().is_some_and(|f| f.estopped));
    view! {
        <div class="status" data-testid="status">
            <span class="connection" data-testid="connection">{status}</span>
            <span>{move || format!("{:.0} frames/s", link.frame_rate.get())}</span>
            <span>{move || link.latency_ms.get().map(|l| format!("latency {l:.1} ms")).unwrap_or_default()}</span>
            <Show when=estopped><span class="estopped" data-testid="estopped">"E-STOPPED"</span>
                <button data-testid="resume" disabled=move || link.role.get() != tandem_shared::protocol::Role::Operator
                    on:click=move |_| { link.send(|id| ClientMessage::Resume { id }); }>"resume"</button></Show>
        </div>
    }
}

/// A clear banner while the server is away, and for the server's notices.
#[component]
fn Banner(link: Link) -> impl IntoView {
    let lost = move || match link.status.get() {
        Status::Lost { retry_ms } => Some(format!(
            "The server is unreachable. Retrying in {:.1} s; the views show the last state received.",
            retry_ms as f64 / 1000.0
        )),
        _ => None,
    };
    let notice = move || link.notice.get().map(|n| n.message);
    // Frames stopped with the socket still open: a stalled server, or a
    // paused simulation. The views keep the last state, greyed.
    let silent = move || {
        link.silent_s.get().filter(|_| link.status.get() == Status::Open).map(|s| {
            format!("No data for {s:.1} s: the views show the last state received (a paused simulation sends none).")
        })
    };
    view! {
        <Show when=move || lost().is_some()><div class="banner" data-testid="banner">{lost}</div></Show>
        <Show when=move || silent().is_some()><div class="banner stale" data-testid="stale">{silent}</div></Show>
        <Show when=move || notice().is_some()><div class="banner notice" data-testid="notice">{notice}</div></Show>
    }
}

/// The entry point wasm-bindgen calls when the module loads.
#[wasm_bindgen::prelude::wasm_bindgen(start)]
pub fn start() {
    console_error_panic_hook_lite();
    leptos::mount::mount_to_body(App);
}

/// Panics go to the browser console with their message.
fn console_error_panic_hook_lite() {
    std::panic::set_hook(Box::new(|info| leptos::logging::error!("tandem UI panicked: {info}")));
}
