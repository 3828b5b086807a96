//! The websocket link to `tandem serve`: connects, reconnects with backoff,
//! and turns server messages into signals the views read.
//!
//! Data flow: `/ws` → [`Link::on_message`] → signals (hello, newest frame,
//! 30 s history, events, threshold changes) → views. Commands go the other
//! way through [`Link::send`]; each carries an `id`, and its reply lands in
//! [`Link::last_reply`].
//!
//! The socket itself is not `Send`, so it lives in a thread-local (the
//! browser has one thread); every signal holds plain protocol data.

use std::cell::RefCell;
use std::time::Duration;

use leptos::prelude::*;
use tandem_shared::Thresholds;
use tandem_shared::flow::itvt::Event;
use tandem_shared::protocol::tables::StudyTables;
use tandem_shared::protocol::{
    ClientMessage, Hello, Notice, NoticeLevel, Reply, Role, ServerMessage, StateFrame, ThresholdsMessage,
};
use tandem_view::history::History;
use tandem_view::thresholds::as_map;
use wasm_bindgen::JsCast;
use wasm_bindgen::prelude::Closure;
use web_sys::{MessageEvent, WebSocket};

use crate::perf;

/// The first retry waits this long; each failure doubles it up to the cap.
const FIRST_RETRY: Duration = Duration::from_millis(250);
const MAX_RETRY: Duration = Duration::from_secs(8);
/// Events kept for the log.
const EVENT_LOG: usize = 200;
/// No frame for this long (s) greys the views and says so: the server's
/// frames come at 30 Hz, so this is six missed frames.
pub const SILENCE_S: f64 = 0.2;
/// How often the silence is checked.
const SILENCE_CHECK: Duration = Duration::from_millis(100);

#[derive(Debug, Clone, PartialEq)]
pub enum Status {
    Connecting,
    Open,
    /// The server went away; the next attempt comes after `retry_ms`.
    Lost {
        retry_ms: u64,
    },
}

/// Every piece of live state, as signals. `Copy`: pass it anywhere.
#[derive(Clone, Copy)]
pub struct Link {
    pub status: RwSignal<Status>,
    pub hello: RwSignal<Option<Hello>>,
    pub frame: RwSignal<Option<StateFrame>>,
    pub history: RwSignal<History>,
    pub events: RwSignal<Vec<Event>>,
    /// Who did what: (sample time, "estop by observer@…"), from the
    /// server's action notices; the event log shows them among the events.
    pub actions: RwSignal<Vec<(f64, String)>>,
    /// The researchers' notes: (the moment each is about, "note: … (by)").
    pub notes: RwSignal<Vec<(f64, String)>>,
    /// Every threshold change seen on this connection, newest last.
    pub threshold_changes: RwSignal<Vec<ThresholdChange>>,
    pub role: RwSignal<Role>,
    /// With `tandem serve --study`, once signed in: the study's tables.
    pub study_tables: RwSignal<Option<StudyTables>>,
    /// When the last trial end mark came (`performance.now()` ms): the
    /// Study page measures its update from it.
    pub trial_ended_ms: RwSignal<Option<f64>>,
    pub last_reply: RwSignal<Option<Reply>>,
    /// The server's latest notice (the recording stopped, say).
    pub notice: RwSignal<Option<Notice>>,
    /// State frames per second, over the last second.
    pub frame_rate: RwSignal<f64>,
    /// Creation in the server's loop to receipt here (ms, same machine only).
    pub latency_ms: RwSignal<Option<f64>>,
    /// How long no state frame has come (s), once that is over
    /// [`SILENCE_S`]; `None` while frames flow (and before the first).
    pub silent_s: RwSignal<Option<f64>>,
    next_id: StoredValue<u64>,
    /// The id of an `auth` awaiting its reply.
    pending_auth: StoredValue<Option<u64>>,
    /// Receipt times of recent frames (ms, `performance.now()`).
    arrivals: StoredValue<Vec<f64>>,
}

/// Who changed which thresholds, when.
#[derive(Debug, Clone, PartialEq)]
pub struct ThresholdChange {
    pub t: f64,
    pub by: String,
    /// (field, old value, new value) of each field that changed.
    pub fields: Vec<(String, f64, f64)>,
}

impl ThresholdChange {
    fn new(before: Option<&Thresholds>, message: &ThresholdsMessage) -> Self {
        let old = before.map(as_map).unwrap_or_default();
        let fields = as_map(&message.thresholds)
            .into_iter()
            .filter_map(|(k, new)| old.get(&k).filter(|&&o| o != new).map(|&o| (k, o, new)))
            .collect();
        ThresholdChange { t: message.t, by: message.changed_by.clone(), fields }
    }
}

/// Appends to a log, keeping its newest [`EVENT_LOG`].
fn push_capped<T: Send + Sync + 'static>(log: RwSignal<Vec<T>>, item: T) {
    log.update(|log| {
        log.push(item);
        let excess = log.len().saturating_sub(EVENT_LOG);
        log.drain(..excess);
    });
}

thread_local! {
    static SOCKET: RefCell<Option<WebSocket>> = const { RefCell::new(None) };
}

impl Link {
    /// Connects to this page's own server and keeps reconnecting.
    pub fn connect() -> Link {
        let link = Link::detached();
        link.open(FIRST_RETRY);
        set_interval(move || link.check_silence(), SILENCE_CHECK);
        link
    }

    /// Sets [`Link::silent_s`] from the last frame's receipt time.
    fn check_silence(self) {
        let last = self.arrivals.with_value(|a| a.last().copied());
        let silent = last.map(|at| (perf::now_ms() - at) / 1000.0).filter(|s| *s > SILENCE_S);
        if silent.map(|s| (s * 10.0).round()) != self.silent_s.get_untracked().map(|s| (s * 10.0).round()) {
            self.silent_s.set(silent);
        }
    }

    /// The signals without a socket: a replay drives them itself
    /// ([`Link::show_frames`]), so every live view works on recordings too.
    pub fn detached() -> Link {
        Link {
            status: RwSignal::new(Status::Connecting),
            hello: RwSignal::new(None),
            frame: RwSignal::new(None),
            history: RwSignal::new(History::default()),
            events: RwSignal::new(Vec::new()),
            actions: RwSignal::new(Vec::new()),
            notes: RwSignal::new(Vec::new()),
            threshold_changes: RwSignal::new(Vec::new()),
            role: RwSignal::new(Role::Observer),
            study_tables: RwSignal::new(None),
            trial_ended_ms: RwSignal::new(None),
            last_reply: RwSignal::new(None),
            notice: RwSignal::new(None),
            frame_rate: RwSignal::new(0.0),
            latency_ms: RwSignal::new(None),
            silent_s: RwSignal::new(None),
            next_id: StoredValue::new(1),
            pending_auth: StoredValue::new(None),
            arrivals: StoredValue::new(Vec::new()),
        }
    }

    /// Shows recorded frames, oldest first, as if they had just arrived (no
    /// latency, no rate): one history update and one frame for the views,
    /// however many frames. `fresh` starts the 30 s history over (a seek).
    pub fn show_frames(self, frames: Vec<StateFrame>, fresh: bool) {
        let tree = self.hello.with_untracked(|h| h.as_ref().map(|h| h.trees.clone()));
        self.history.update(|h| {
            if fresh {
                *h = History::default();
            }
            for frame in &frames {
                h.push(frame, tree.as_ref());
            }
        });
        if let Some(newest) = frames.into_iter().next_back() {
            self.frame.set(Some(newest));
        }
    }

    fn url() -> String {
        let location = window().location();
        let scheme = if location.protocol().ok().as_deref() == Some("https:") { "wss" } else { "ws" };
        format!("{scheme}://{}/ws", location.host().unwrap_or_default())
    }

    fn open(self, retry: Duration) {
        self.status.set(Status::Connecting);
        let Ok(socket) = WebSocket::new(&Self::url()) else {
            self.retry_later(retry);
            return;
        };
        let on_open = Closure::<dyn FnMut()>::new(move || self.status.set(Status::Open));
        let on_message = Closure::<dyn FnMut(MessageEvent)>::new(move |e: MessageEvent| {
            if let Some(text) = e.data().as_string() {
                self.on_message(&text);
            }
        });
        let on_close = Closure::<dyn FnMut()>::new(move || {
            SOCKET.with(|s| s.borrow_mut().take());
            // A new connection starts as an observer again.
            self.role.set(Role::Observer);
            self.retry_later(retry);
        });
        socket.set_onopen(Some(on_open.as_ref().unchecked_ref()));
        socket.set_onmessage(Some(on_message.as_ref().unchecked_ref()));
        socket.set_onclose(Some(on_close.as_ref().unchecked_ref()));
        // The socket owns its handlers for as long as it lives.
        on_open.forget();
        on_message.forget();
        on_close.forget();
        SOCKET.with(|s| *s.borrow_mut() = Some(socket));
    }

    fn retry_later(self, retry: Duration) {
        self.status.set(Status::Lost { retry_ms: retry.as_millis() as u64 });
        let next = (retry * 2).min(MAX_RETRY);
        set_timeout(move || self.open(next), retry);
    }

    fn on_message(self, text: &str) {
        let received_ms = perf::now_ms();
        let Ok(message) = serde_json::from_str::<ServerMessage>(text) else {
            leptos::logging::warn!("a server message this UI cannot read: {text:.200}");
            return;
        };
        match message {
            ServerMessage::Hello(hello) => {
                self.role.set(hello.role);
                self.study_tables.set(None);
                self.threshold_changes.set(Vec::new());
                self.hello.set(Some(*hello));
            }
            ServerMessage::State(frame) => self.on_frame(*frame, received_ms),
            ServerMessage::Event(e) => push_capped(self.events, e.event),
            ServerMessage::Thresholds(message) => {
                let before = self.hello.with_untracked(|h| h.as_ref().map(|h| h.thresholds));
                let change = ThresholdChange::new(before.as_ref(), &message);
                self.hello.update(|h| {
                    if let Some(h) = h {
                        h.thresholds = message.thresholds;
                    }
                });
                self.threshold_changes.update(|c| c.push(change));
            }
            ServerMessage::Notice(notice) => {
                if notice.code == Notice::ACTION {
                    let t = self.frame.with_untracked(|f| f.as_ref().map_or(0.0, |f| f.t));
                    push_capped(self.actions, (t, notice.message.clone()));
                }
                self.notice.set(Some(notice));
            }
            // A real robot's stale input holds it: the banner says which and why.
            ServerMessage::Safety(event) => self.notice.set(Some(Notice {
                level: if event.fresh { NoticeLevel::Info } else { NoticeLevel::Error },
                code: if event.fresh { "input_fresh" } else { "input_stale" }.into(),
                message: event.describe(),
            })),
            ServerMessage::Note(note) => push_capped(self.notes, (note.t, note.describe())),
            ServerMessage::Trial(mark) => {
                if matches!(mark.mark, tandem_shared::protocol::trial::Mark::End { .. }) {
                    self.trial_ended_ms.set(Some(received_ms));
                }
                push_capped(self.actions, (mark.t, mark.describe()));
            }
            ServerMessage::StudyTables(tables) => self.study_tables.set(Some(*tables)),
            ServerMessage::Study(message) => self.hello.update(|h| {
                if let Some(h) = h {
                    h.study = Some(message);
                }
            }),
            ServerMessage::StudyProgress(progress) => self.hello.update(|h| {
                if let Some(h) = h {
                    h.study_progress = Some(progress);
                }
            }),
            ServerMessage::Reply(reply) => {
                if reply.ok && reply.id.is_some() && reply.id == self.pending_auth.get_value() {
                    self.role.set(Role::Operator);
                }
                self.last_reply.set(Some(reply));
            }
        }
    }

    fn on_frame(self, frame: StateFrame, received_ms: f64) {
        let now_us = js_sys::Date::now() * 1000.0;
        self.latency_ms.set(Some((now_us - frame.created_us as f64).max(0.0) / 1000.0));
        self.arrivals.update_value(|a| {
            a.push(received_ms);
            a.retain(|&t| received_ms - t <= 1000.0);
        });
        if self.silent_s.get_untracked().is_some() {
            self.silent_s.set(None);
        }
        self.frame_rate.set(self.arrivals.with_value(Vec::len) as f64);
        let tree = self.hello.with_untracked(|h| h.as_ref().map(|h| h.trees.clone()));
        self.history.update(|h| h.push(&frame, tree.as_ref()));
        self.frame.set(Some(frame));
        perf::frame_handled(received_ms);
    }

    /// Sends a command with a fresh `id`; false when not connected.
    pub fn send(self, make: impl FnOnce(Option<u64>) -> ClientMessage) -> bool {
        let id = self.next_id.get_value();
        self.next_id.set_value(id + 1);
        let Ok(text) = serde_json::to_string(&make(Some(id))) else { return false };
        SOCKET.with(|s| s.borrow().as_ref().is_some_and(|socket| socket.send_with_str(&text).is_ok()))
    }

    /// The id the next command will carry (to match its reply).
    pub fn next_id(self) -> u64 {
        self.next_id.get_value()
    }

    /// Asks to become the operator; the reply decides.
    pub fn sign_in(self, token: String) {
        self.pending_auth.set_value(Some(self.next_id()));
        self.send(|id| ClientMessage::Auth { id, token });
    }
}
