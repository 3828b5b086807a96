//! One websocket session: `hello` first, then state frames, events and
//! threshold changes; commands in, one reply each.
//!
//! Each session has its own writer task. A client that reads slowly only
//! slows its own writer: it skips state frames (and is told how many in
//! `dropped`), while events and replies wait for it in order.

use std::fmt::Write;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use axum::extract::ws::{Message, WebSocket, WebSocketUpgrade};
use axum::extract::{ConnectInfo, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use futures_util::{SinkExt, StreamExt};
use tandem_shared::protocol::{
    ClientMessage, ErrorCode, EventMessage, Hello, MAX_CLIENT_MESSAGE_BYTES, PROTOCOL_VERSION, ProtocolError, Reply,
    Role, ServerMessage, SimAction, StateFrame, parse_client_message,
};
use tokio::sync::{broadcast, mpsc, watch};

use tandem_shared::protocol::tables::StudyTables;
use tandem_shared::protocol::trial::Mark;

use super::AppState;
use crate::live::{Applied, Command, Published};

/// A message over the protocol's 64 KiB closes the connection (websocket
/// close code 1009, "message too big"): nothing larger is ever buffered.
const READ_LIMIT_BYTES: usize = MAX_CLIENT_MESSAGE_BYTES;
/// Replies waiting for a slow client.
const REPLY_QUEUE: usize = 256;
/// The rate of state frames the control loop publishes (Hz).
const FULL_RATE_HZ: f64 = 30.0;

pub async fn upgrade(
    ws: WebSocketUpgrade,
    State(state): State<Arc<AppState>>,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    headers: HeaderMap,
) -> Response {
    if let Err(reason) = state.allowed.check_origin(&headers) {
        return (StatusCode::FORBIDDEN, reason).into_response();
    }
    ws.max_message_size(READ_LIMIT_BYTES)
        .max_frame_size(READ_LIMIT_BYTES)
        .on_upgrade(move |socket| session(socket, state, peer))
}

async fn session(socket: WebSocket, state: Arc<AppState>, peer: SocketAddr) {
    let (sink, mut stream) = socket.split();
    let (replies, reply_queue) = mpsc::channel(REPLY_QUEUE);
    let (rate, rate_watch) = watch::channel(FULL_RATE_HZ);
    let (role_now, role_watch) = watch::channel(Role::Observer);
    let hello = ServerMessage::Hello(Box::new(Hello {
        protocol: PROTOCOL_VERSION,
        role: Role::Observer,
        simulated: state.simulated(),
        workcell: state.layout.clone(),
        trees: state.trees.clone(),
        thresholds: state.live.thresholds(),
        threshold_ranges: state.threshold_ranges.clone(),
        state_rate_hz: FULL_RATE_HZ,
        study: state.study(),
        system: state.live.system(),
        study_progress: state.study_run.as_ref().map(|run| run.progress().for_role(Role::Observer)),
    }));
    let mut writer = tokio::spawn(write_loop(
        sink,
        hello,
        state.clone(),
        state.live.subscribe(),
        state.live.subscribe_frames(),
        reply_queue,
        Watched { rate: rate_watch, role: role_watch, tables: state.tables.subscribe() },
    ));
    let mut role = Role::Observer;
    // A client that sends nothing, not even the pongs to the writer's pings,
    // for `ws_idle_timeout` is gone (a dead link, a suspended laptop).
    let idle = state.ws_idle_timeout;
    loop {
        let next = tokio::select! {
            // The writer gave up on the client (it closed, or fell behind
            // the events): so does the session.
            _ = &mut writer => break,
            next = tokio::time::timeout(idle, stream.next()) => next,
        };
        let message = match next {
            Ok(Some(Ok(message))) => message,
            Ok(Some(Err(e))) => {
                tracing::info!(%peer, "closing a websocket: {e}");
                break;
            }
            Ok(None) => break,
            Err(_) => {
                tracing::info!(%peer, "closing a websocket silent for {idle:?}");
                break;
            }
        };
        let reply = match message {
            Message::Text(text) => {
                let reply = handle(text.as_str(), &mut role, &state, &rate, peer).await;
                role_now.send_if_modified(|r| std::mem::replace(r, role) != role);
                reply
            }
            Message::Binary(_) => {
                Reply::error(None, ProtocolError::new(ErrorCode::BadJson, "messages are JSON text frames, not binary"))
            }
            Message::Close(_) => break,
            Message::Ping(_) | Message::Pong(_) => continue,
        };
        if replies.send(reply).await.is_err() {
            break;
        }
    }
    writer.abort();
}

/// One client frame → one reply.
async fn handle(text: &str, role: &mut Role, state: &AppState, rate: &watch::Sender<f64>, peer: SocketAddr) -> Reply {
    if text.len() > MAX_CLIENT_MESSAGE_BYTES {
        let message = format!("a message of {} bytes is over the limit of {MAX_CLIENT_MESSAGE_BYTES}", text.len());
        return Reply::error(None, ProtocolError::new(ErrorCode::TooLarge, message));
    }
    let command = match parse_client_message(text) {
        Ok(command) => command,
        Err(e) => return Reply::error(None, e),
    };
    let id = command.id();
    if command.needs_operator() && *role != Role::Operator {
        return Reply::error(id, ProtocolError::forbidden(command.kind()));
    }
    // Who sent a command that needs the operator role, for what it records.
    let by = || format!("operator@{peer}");
    let live = match command {
        ClientMessage::Auth { token, .. } => {
            if state.token.matches(&token) {
                *role = Role::Operator;
                tracing::info!(%peer, "operator signed in (websocket)");
                return Reply::ok(id);
            }
            let wait = state.failed_sign_ins.failed(peer.ip(), std::time::Instant::now(), "websocket auth");
            tokio::time::sleep(wait).await;
            return Reply::error(id, ProtocolError::new(ErrorCode::BadToken, "wrong operator token"));
        }
        ClientMessage::Subscribe { state_rate_hz, .. } => {
            let _ = rate.send(state_rate_hz);
            return Reply::ok(id);
        }
        // Bookkeeping, beside the control loop: it never reaches the robot.
        ClientMessage::SetStudy { session, study, .. } => {
            return match state.set_study(session, study, by()).await {
                Ok(()) => Reply::ok(id),
                Err(e) => Reply::error(id, e.error),
            };
        }
        ClientMessage::StudyNext { .. } => {
            return match state.study_next(by(), *role, peer).await {
                Ok(()) => Reply::ok(id),
                Err(e) => Reply::error(id, e),
            };
        }
        ClientMessage::QuestionnaireLink { participant, questionnaire, system, .. } => {
            let wanted = super::questionnaire::LinkFor { participant, questionnaire, system };
            return match state.questionnaire_link(wanted, *role, peer).await {
                Ok(link) => Reply { link: Some(link), ..Reply::ok(id) },
                Err(e) => Reply::error(id, e.error),
            };
        }
        ClientMessage::Note { text, t, .. } => {
            return match state.add_note(&text, t, by()) {
                Ok(_) => Reply::ok(id),
                Err(e) => Reply::error(id, e),
            };
        }
        ClientMessage::SetThresholds { thresholds, .. } => Command::SetThresholds { patch: thresholds, by: by() },
        ClientMessage::SetSystem { system, .. } => Command::SetSystem(system),
        ClientMessage::TrialStart { .. } => {
            Command::TrialStart { by: by(), study: state.study().map(|m| m.study).filter(|s| !s.is_empty()) }
        }
        ClientMessage::TrialEnd { outcome, reason, .. } => match Mark::end(outcome, reason.as_deref()) {
            Ok(mark) => Command::TrialEnd { mark, by: by() },
            Err(e) => return Reply::error(id, e),
        },
        ClientMessage::MarkFailure { part, .. } => match state.task_part(part) {
            Ok(part) => Command::MarkFailure { part, by: by() },
            Err(e) => return Reply::error(id, e),
        },
        ClientMessage::Estop { .. } => Command::Estop,
        ClientMessage::Resume { .. } => Command::Resume,
        ClientMessage::ResetTrial { .. } => Command::ResetTrial,
        ClientMessage::SimControl { action, periods, factor, .. } => match action {
            SimAction::Pause => Command::Pause,
            SimAction::Play => Command::Play,
            SimAction::Step => Command::Step(periods.unwrap_or(1)),
            SimAction::Speed => Command::Speed(factor.unwrap_or(1.0)),
            SimAction::Finish => Command::Finish,
        },
    };
    let (action, detail) = (live.action(), live.detail());
    match state.live.command_async(live).await {
        Ok(applied) => {
            // Every e-stop reaches the control loop (none is ever refused),
            // but only one that changed something is announced: a flood of
            // them from observers must not become a flood of notices.
            if let (Applied::Done, Some(command)) = (applied, action) {
                state.note_action(command, detail, *role, peer);
            }
            Reply::ok(id)
        }
        Err(e) => Reply::error(id, e),
    }
}

/// The newest state frame serialised once, with placeholders where each
/// client's own `seq` and `dropped` go. With fifty clients this is one
/// serialisation per frame instead of fifty.
#[derive(Default)]
pub struct FrameText(arc_swap::ArcSwapOption<(u64, String)>);

impl FrameText {
    /// The JSON of `frame` (whose `seq` is the global one).
    fn get(&self, frame: &StateFrame) -> Arc<(u64, String)> {
        if let Some(cached) = self.0.load_full()
            && cached.0 == frame.seq
        {
            return cached;
        }
        let mut shared = frame.clone();
        shared.seq = 0;
        shared.dropped = 0;
        let text = serde_json::to_string(&ServerMessage::State(Box::new(shared))).expect("frames serialise");
        let made = Arc::new((frame.seq, text));
        self.0.store(Some(made.clone()));
        made
    }
}

/// `text` (a state frame with `seq` and `dropped` at 0) for one client:
/// the two counters lead the frame, so this is a new head on the shared
/// body, one allocation and one copy.
fn personalise(text: &str, seq: u64, dropped: u64) -> String {
    const HEAD: &str = r#"{"type":"state","seq":0,"dropped":0,"#;
    let body = text.strip_prefix(HEAD).expect("a state frame starts with its type, seq and dropped");
    let mut out = String::with_capacity(text.len() + 40);
    let _ = write!(out, r#"{{"type":"state","seq":{seq},"dropped":{dropped},"#);
    out.push_str(body);
    out
}

type Sink = futures_util::stream::SplitSink<WebSocket, Message>;

async fn send(sink: &mut Sink, message: &ServerMessage) -> bool {
    match serde_json::to_string(message) {
        Ok(text) => sink.send(Message::Text(text.into())).await.is_ok(),
        Err(_) => true,
    }
}

/// What a client's writer follows: the frame rate it asked for, its role
/// (what it may be told: `StudyProgress::for_role`, and the study's tables
/// to operators only), and the study's newest tables.
struct Watched {
    rate: watch::Receiver<f64>,
    role: watch::Receiver<Role>,
    tables: watch::Receiver<Option<Arc<StudyTables>>>,
}

/// The study's tables for a client of `role`: operators only.
fn tables_for(role: Role, tables: Option<Arc<StudyTables>>) -> Option<ServerMessage> {
    let tables = tables.filter(|_| role == Role::Operator)?;
    Some(ServerMessage::StudyTables(Box::new((*tables).clone())))
}

async fn write_loop(
    mut sink: Sink,
    hello: ServerMessage,
    state: Arc<AppState>,
    mut published: broadcast::Receiver<Published>,
    mut frames: broadcast::Receiver<u64>,
    mut replies: mpsc::Receiver<Reply>,
    Watched { mut rate, mut role, mut tables }: Watched,
) {
    if !send(&mut sink, &hello).await {
        return;
    }
    // Pings every third of the idle timeout: a live client's pongs keep it
    // well inside, and a dead link shows within the timeout.
    let mut ping = tokio::time::interval(state.ws_idle_timeout / 3);
    ping.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let (mut sent, mut dropped) = (0u64, 0u64);
    let mut last_sent = tokio::time::Instant::now() - Duration::from_secs(1);
    loop {
        tokio::select! {
            biased;
            Some(reply) = replies.recv() => {
                if !send(&mut sink, &ServerMessage::Reply(reply)).await { return; }
            }
            // Signed in: what the study's progress and tables hold for operators.
            Ok(()) = role.changed() => {
                let Some(run) = state.study_run.as_ref() else { continue };
                let now = *role.borrow_and_update();
                if !send(&mut sink, &ServerMessage::StudyProgress(run.progress().for_role(now))).await { return; }
                let newest = tables.borrow_and_update().clone();
                if let Some(message) = tables_for(now, newest)
                    && !send(&mut sink, &message).await { return; }
            }
            Ok(()) = tables.changed() => {
                let (now, newest) = (*role.borrow(), tables.borrow_and_update().clone());
                if let Some(message) = tables_for(now, newest)
                    && !send(&mut sink, &message).await { return; }
            }
            message = published.recv() => {
                let message = match message {
                    Ok(Published::Event(event)) => ServerMessage::Event(EventMessage { event }),
                    Ok(Published::Thresholds(t)) => ServerMessage::Thresholds(t),
                    Ok(Published::Notice(n)) => ServerMessage::Notice(n),
                    Ok(Published::Safety(e)) => ServerMessage::Safety(e),
                    Ok(Published::Study(s)) => ServerMessage::Study(s),
                    Ok(Published::Note(n)) => ServerMessage::Note(n),
                    Ok(Published::Trial(m)) => ServerMessage::Trial(m),
                    Ok(Published::StudyProgress(p)) => ServerMessage::StudyProgress(p.for_role(*role.borrow())),
                    // Events, notices and safety messages are never dropped
                    // for a slow client: it is closed instead, and on
                    // reconnecting gets the state afresh.
                    Err(broadcast::error::RecvError::Lagged(n)) => {
                        tracing::warn!(lost = n, "closing a client that fell behind the event stream");
                        return;
                    }
                    Err(broadcast::error::RecvError::Closed) => return,
                };
                if !send(&mut sink, &message).await { return; }
            }
            _ = ping.tick() => {
                if sink.send(Message::Ping(Default::default())).await.is_err() { return; }
            }
            tick = frames.recv() => {
                match tick {
                    Ok(_) => {}
                    // Frames published while this client was busy: skipped.
                    Err(broadcast::error::RecvError::Lagged(n)) => { dropped += n; continue; }
                    Err(broadcast::error::RecvError::Closed) => return,
                }
                // Thin the stream only for a client that asked for fewer
                // frames (with 10 % slack for jitter): at the full rate every
                // frame goes out, however early it arrives.
                let wanted_hz = *rate.borrow_and_update();
                if wanted_hz < FULL_RATE_HZ && last_sent.elapsed().as_secs_f64() < 0.9 / wanted_hz { continue; }
                let Some(frame) = state.live.latest() else { continue };
                let shared = state.frame_text.get(&frame);
                let text = personalise(&shared.1, sent, dropped);
                if sink.send(Message::Text(text.into())).await.is_err() { return; }
                sent += 1;
                last_sent = tokio::time::Instant::now();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_shared_frame_is_personalised_exactly() {
        let frame: StateFrame =
            match serde_json::from_str::<ServerMessage>(include_str!("../../../docs/protocol/state.json")) {
                Ok(ServerMessage::State(frame)) => *frame,
                other => panic!("{other:?}"),
            };
        let cache = FrameText::default();
        let shared = cache.get(&frame);
        let text = personalise(&shared.1, 7, 3);
        let mut expected = frame.clone();
        expected.seq = 7;
        expected.dropped = 3;
        assert_eq!(text, serde_json::to_string(&ServerMessage::State(Box::new(expected))).unwrap());
        assert!(Arc::ptr_eq(&shared, &cache.get(&frame)), "made once per frame");
    }
}
