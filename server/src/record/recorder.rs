//! The recorder thread: [`Recorder`] takes [`Record`]s on a bounded queue
//! (a full queue loses, counted), writes them through a [`SessionWriter`]
//! and closes a chunk at least every second.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Result;
use serde::Serialize;
use tandem_shared::protocol::trial::Mark;
use tandem_shared::session::index::SessionPart;
use tandem_shared::session::topics::SessionConfig;

use std::fs::File;

use super::live::Views;
use super::{OnCollision, Record, SessionInfo, SessionWriter, Written, create_new, session_id};

/// Messages waiting for the disk: about ten seconds of a live session.
pub(super) const QUEUE: usize = 8192;
/// A chunk is closed at least this often.
pub(super) const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// The recording's state, for `/api/health`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RecorderStatus {
    /// The file being written; over REST only its session id goes out.
    #[serde(skip_serializing)]
    pub file: Option<PathBuf>,
    /// The session's id (its file name without `.mcap`).
    pub session: Option<String>,
    /// Set when recording stopped early (a full disk, say).
    pub stopped: Option<String>,
    pub messages: u64,
    /// Messages not recorded: no room in the queue, or recording stopped.
    pub lost: u64,
    /// What closing a chunk and fsyncing it took on the recorder's thread
    /// (ms): the last time, and the longest. The control loop never waits
    /// for it (its lateness is in `/api/health`).
    pub flush_ms: Option<f64>,
    pub flush_ms_max: f64,
    /// Unix ms at the start.
    #[serde(skip_serializing)]
    pub started_ms: u64,
    /// What the file holds up to its last closed chunk.
    #[serde(skip_serializing)]
    pub durable: Written,
    /// The session as complete files, one per recent chunk close
    /// ([`super::live`]): what `/api/sessions/{id}/file` serves of it.
    #[serde(skip_serializing)]
    pub views: Views,
    /// The part of the session being written, once it has rolled over.
    #[serde(skip_serializing)]
    pub part: Option<SessionPart>,
}

impl RecorderStatus {
    fn of(path: &Path) -> Self {
        RecorderStatus { file: Some(path.to_owned()), session: Some(session_id(path)), ..Default::default() }
    }

    /// The summary of the session being recorded, from the recorder's own
    /// account (the file has no summary until it closes, and reading it
    /// would mean reading it whole); `None` once recording has stopped.
    pub fn session_info(&self) -> Option<SessionInfo> {
        if self.stopped.is_some() {
            return None;
        }
        let path = self.file.as_deref()?;
        let (first, last) = self.durable.span_ns.unwrap_or((0, 0));
        Some(SessionInfo {
            id: self.session.clone()?,
            size_bytes: match self.views.latest() {
                Some(view) => view.size(),
                None => std::fs::metadata(path).ok()?.len(),
            },
            started_unix_ms: Some(self.started_ms),
            duration_s: (last - first) as f64 / 1e9,
            counts: self.durable.counts.iter().map(|(topic, n)| (topic.to_string(), *n)).collect(),
            complete: false,
            indexed_decisions: None,
            part: self.part.clone(),
            study: None,
        })
    }
}

/// The sending side, held by the relay task.
#[derive(Clone)]
pub struct RecorderHandle {
    pub(super) queue: SyncSender<Record>,
    pub(super) lost: Arc<AtomicU64>,
    /// Records queued and not yet written (0 once the recorder has ended).
    pub(super) backlog: Arc<AtomicUsize>,
}

impl RecorderHandle {
    /// Never blocks: a full queue, or a recording that has stopped, loses
    /// the message (and counts it).
    pub fn record(&self, record: Record) {
        // Counted first: the recorder may take it before this returns.
        self.backlog.fetch_add(1, Ordering::Relaxed);
        if self.queue.try_send(record).is_err() {
            self.backlog.fetch_sub(1, Ordering::Relaxed);
            self.lost.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Whether the queue is over half full: a simulated cell, which keeps
    /// no real time, waits for it (`live::control_loop`).
    pub fn busy(&self) -> bool {
        self.backlog.load(Ordering::Relaxed) > QUEUE / 2
    }
}

/// The backlog, zeroed when the recorder's thread ends, however it ends.
struct Ended(Arc<AtomicUsize>);

impl Drop for Ended {
    fn drop(&mut self) {
        self.0.store(0, Ordering::Relaxed);
    }
}

/// Called once, from the recorder's thread, with the reason recording stopped.
pub(super) type OnStop = Box<dyn Fn(String) + Send>;

/// The running recorder.
pub struct Recorder {
    pub(super) handle: RecorderHandle,
    pub(super) status: Arc<Mutex<RecorderStatus>>,
    pub(super) on_stop: Arc<Mutex<Option<OnStop>>>,
    pub(super) closing: Arc<AtomicBool>,
    pub(super) thread: Mutex<Option<std::thread::JoinHandle<()>>>,
    /// How many of the session's parts are finished files.
    pub(super) finished: tokio::sync::watch::Receiver<u64>,
}

/// How long a session file runs by default before the session goes on in
/// the next (s): an hour, about 200 MB.
pub const PART_S: f64 = 3600.0;

/// When a session goes on in its next part, at the first frame after the
/// cause: every `every_s` of session time, and after each trial's end.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Parts {
    pub every_s: Option<f64>,
    /// `serve --study`: each ended trial is then in finished files, with
    /// their summaries, which the study's tables read while the session
    /// goes on (`crate::serve::study_tables`).
    pub after_trial: bool,
}

impl Recorder {
    /// Starts recording into a new file in `dir`, beginning with `config`;
    /// the session goes on in a new file, its next part, as `parts` says.
    pub fn start(dir: &Path, config: &SessionConfig, parts: Parts) -> Result<Recorder> {
        let started_ms = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH)?.as_millis();
        let path = dir.join(format!("session-{started_ms}.mcap"));
        if let Err(e) = std::fs::create_dir_all(dir) {
            let e = anyhow::Error::from(e).context("cannot create the sessions folder");
            return Ok(Recorder::stopped(&path, "cannot create the sessions folder for", &e));
        }
        match create_new(&path, OnCollision::Suffix) {
            Ok((file, path)) => Recorder::start_into(file, &path, started_ms as u64, config, parts),
            Err(e) => Ok(Recorder::stopped(&path, "cannot start recording", &e)),
        }
    }

    /// A recorder that records nothing, and says why: to clients by the
    /// session's id and the root cause, to the log with the path.
    pub(super) fn stopped(path: &Path, what: &str, e: &anyhow::Error) -> Recorder {
        tracing::error!("{what} {}: {e:#}; the robot keeps working, unrecorded", path.display());
        let why = format!("{what} session {}: {}", session_id(path), for_clients(e, path));
        let (queue, _) = std::sync::mpsc::sync_channel(1);
        let status = RecorderStatus { stopped: Some(why), ..RecorderStatus::of(path) };
        Recorder {
            handle: RecorderHandle { queue, lost: Arc::new(AtomicU64::new(0)), backlog: Default::default() },
            status: Arc::new(Mutex::new(status)),
            on_stop: Arc::new(Mutex::new(None)),
            closing: Arc::new(AtomicBool::new(true)),
            thread: Mutex::new(None),
            finished: tokio::sync::watch::channel(0).1,
        }
    }

    /// A file that cannot even be started (a full disk) gives a recorder
    /// that is already stopped and says why: the server runs on without.
    pub(super) fn start_into(
        file: File,
        path: &Path,
        started_ms: u64,
        config: &SessionConfig,
        parts: Parts,
    ) -> Result<Recorder> {
        let session =
            SessionWriter::new(file, path, started_ms * 1_000_000).and_then(|mut s| s.write_config(config).map(|()| s));
        let mut session = match session {
            Ok(session) => session,
            Err(e) => return Ok(Recorder::stopped(path, "cannot start recording", &e)),
        };
        let (queue, inbox) = std::sync::mpsc::sync_channel(QUEUE);
        let status = Arc::new(Mutex::new(RecorderStatus {
            started_ms,
            views: first_views(&mut session),
            durable: session.written.clone(),
            ..RecorderStatus::of(path)
        }));
        let closing = Arc::new(AtomicBool::new(false));
        let handle = RecorderHandle { queue, lost: Arc::new(AtomicU64::new(0)), backlog: Default::default() };
        let thread_backlog = handle.backlog.clone();
        let on_stop: Arc<Mutex<Option<OnStop>>> = Arc::new(Mutex::new(None));
        let (thread_status, thread_closing) = (status.clone(), closing.clone());
        let thread_on_stop = on_stop.clone();
        let (finished_tx, finished) = tokio::sync::watch::channel(0);
        let thread = std::thread::Builder::new().name("tandem-recorder".into()).spawn(move || {
            // However the thread ends (a panic too), nothing more is
            // written: nobody may wait for it.
            let backlog = Ended(thread_backlog);
            let thread = Thread {
                status: thread_status,
                closing: thread_closing,
                on_stop: thread_on_stop,
                finished: finished_tx,
            };
            run(session, parts, inbox, &thread, &backlog.0);
        })?;
        Ok(Recorder { handle, status, on_stop, closing, thread: Mutex::new(Some(thread)), finished })
    }

    /// What to do if recording stops early (tell the clients, say). A
    /// recorder that has already stopped calls it at once.
    pub fn on_stop(&self, callback: impl Fn(String) + Send + 'static) {
        let stopped = self.status.lock().ok().and_then(|s| s.stopped.clone());
        match stopped {
            Some(why) => callback(why),
            None => {
                if let Ok(mut slot) = self.on_stop.lock() {
                    *slot = Some(Box::new(callback));
                }
            }
        }
    }

    /// How many of the session's parts are finished files, changed as
    /// each one is (a finished part has its summary: readers may open it).
    pub fn parts_finished(&self) -> tokio::sync::watch::Receiver<u64> {
        self.finished.clone()
    }

    pub fn handle(&self) -> RecorderHandle {
        self.handle.clone()
    }

    pub fn status(&self) -> RecorderStatus {
        let mut status = self.status.lock().map(|s| s.clone()).unwrap_or_default();
        status.lost = self.handle.lost.load(Ordering::Relaxed);
        status
    }

    /// Writes what is queued and closes the file (summary and indexes).
    /// Later records are dropped. Safe to call more than once.
    pub fn stop(&self) {
        self.closing.store(true, Ordering::SeqCst);
        let thread = self.thread.lock().ok().and_then(|mut t| t.take());
        if let Some(thread) = thread {
            let _ = thread.join();
        }
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        self.stop();
    }
}

/// What the recorder's thread shares with its [`Recorder`].
pub(super) struct Thread {
    status: Arc<Mutex<RecorderStatus>>,
    closing: Arc<AtomicBool>,
    on_stop: Arc<Mutex<Option<OnStop>>>,
    finished: tokio::sync::watch::Sender<u64>,
}

pub(super) fn run(
    mut session: SessionWriter,
    parts: Parts,
    inbox: Receiver<Record>,
    thread: &Thread,
    backlog: &AtomicUsize,
) {
    let Thread { status, closing, on_stop, finished } = thread;
    let mut last_flush = Instant::now();
    // A trial ended since the part began (`Parts::after_trial`).
    let mut trial_ended = false;
    // Clients are told the session's id and the error without the host's
    // folders ([`for_clients`]); the log has the full paths.
    let fail = |what: &str, session: &SessionWriter, e: &anyhow::Error| {
        tracing::error!("recording stopped: {what} {}: {e:#}; the robot keeps working", session.path.display());
        let why = format!(
            "recording stopped: {what} session {}: {}; the robot keeps working",
            session_id(&session.path),
            for_clients(e, &session.path)
        );
        if let Ok(mut s) = status.lock() {
            s.stopped = Some(why.clone());
        }
        if let Some(callback) = on_stop.lock().ok().as_ref().and_then(|c| c.as_ref()) {
            callback(why);
        }
    };
    loop {
        if closing.load(Ordering::SeqCst) {
            // Everything sent before `stop` is written, then the file closes.
            while let Ok(record) = inbox.try_recv() {
                if session.write(&record).is_err() {
                    break;
                }
            }
            break;
        }
        match inbox.recv_timeout(FLUSH_EVERY / 4) {
            Ok(record) => {
                backlog.fetch_sub(1, Ordering::Relaxed);
                if let Err(e) = session.write(&record) {
                    fail("cannot write", &session, &e);
                    return; // senders only ever try_send: they never block on us
                }
                if let Ok(mut s) = status.lock() {
                    s.messages = session.messages;
                }
                trial_ended |=
                    parts.after_trial && matches!(&record, Record::Trial(t) if matches!(t.mark, Mark::End { .. }));
                if matches!(record, Record::Frame(_))
                    && (trial_ended || parts.every_s.is_some_and(|s| session.part_is_full(s)))
                {
                    // The status is held while the files change hands, so
                    // that a listing never sees the one half-finished or the
                    // other empty (a listing or `/api/health` waits that long,
                    // tens of milliseconds; the loops never take this lock).
                    let mut held = status.lock();
                    match next_part(&mut session) {
                        Ok(next) => {
                            session = next;
                            trial_ended = false;
                            finished.send_modify(|n| *n += 1);
                            let views = first_views(&mut session);
                            if let Ok(s) = held.as_deref_mut() {
                                *s = RecorderStatus {
                                    started_ms: session.log_time_of_start() / 1_000_000,
                                    views,
                                    durable: session.written.clone(),
                                    part: session.index.part.clone(),
                                    messages: s.messages,
                                    flush_ms: s.flush_ms,
                                    flush_ms_max: s.flush_ms_max,
                                    ..RecorderStatus::of(&session.path)
                                };
                            }
                        }
                        Err(e) => {
                            drop(held);
                            fail("cannot go on in the next part of", &session, &e);
                            return;
                        }
                    }
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if last_flush.elapsed() >= FLUSH_EVERY {
            let flushing = Instant::now();
            if let Err(e) = session.flush() {
                fail("cannot flush", &session, &e);
                return;
            }
            let flush_ms = flushing.elapsed().as_secs_f64() * 1e3;
            // A view that cannot be made costs the live view, never the recording.
            let view = session.live_view().map_err(|e| tracing::warn!("no live view of the session: {e:#}")).ok();
            if let Ok(mut s) = status.lock() {
                if let Some(view) = view {
                    s.views.push(Arc::new(view));
                }
                s.durable = session.written.clone();
                s.flush_ms = Some(flush_ms);
                s.flush_ms_max = s.flush_ms_max.max(flush_ms);
            }
            last_flush = Instant::now();
        }
    }
    if let Err(e) = session.finish() {
        fail("cannot finish", &session, &e);
    }
}

/// What clients (every notice, `/api/health`) are told of a recording's
/// error: the whole chain, with the host's folders taken out of it, so that
/// a file is named by its name alone and the full paths go to the log only.
fn for_clients(e: &anyhow::Error, session: &Path) -> String {
    let text = format!("{e:#}");
    match session.parent().map(|dir| dir.display().to_string()).filter(|dir| !dir.is_empty()) {
        Some(dir) => text.replace(&format!("{}/", dir.trim_end_matches('/')), ""),
        None => text,
    }
}

/// A file's first view, made as it starts (its config flushed): the file
/// being recorded always has a view, so that no reader is ever served its
/// raw, unflushed bytes (a page that follows a session into its next part
/// opens that part at once, within the second before its first flush).
fn first_views(session: &mut SessionWriter) -> Views {
    let mut views = Views::default();
    match session.flush().and_then(|()| session.live_view()) {
        Ok(view) => views.push(Arc::new(view)),
        Err(e) => tracing::warn!("no live view of {} yet: {e:#}", session.path.display()),
    }
    views
}

/// Ends `session`'s file and goes on in its next part, a new file beside
/// it (on the recorder's thread: finishing an hour's file writes its
/// summary, about a megabyte, and syncs it, while the queue holds ten
/// seconds of messages). A part that cannot be created stops the
/// recording, the finished file whole.
fn next_part(session: &mut SessionWriter) -> Result<SessionWriter> {
    let rolling = Instant::now();
    let (file, path) = match create_new(&session.next_part_path(), OnCollision::Suffix) {
        Ok(created) => created,
        Err(e) => {
            return Err(match session.finish() {
                Ok(()) => e,
                Err(finishing) => {
                    e.context(format!("and {} cannot be finished: {finishing:#}", session.path.display()))
                }
            });
        }
    };
    let next = session.next_part(file, &path)?;
    tracing::info!(
        "{} ends after {:.0} s; the session goes on in {} (rolled over in {:.0} ms)",
        session.path.display(),
        session.clock.part_span_s(),
        path.display(),
        rolling.elapsed().as_secs_f64() * 1e3
    );
    Ok(next)
}
