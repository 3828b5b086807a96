//! Session recording: every input and output of the live loop into one MCAP
//! file per run, on its own thread behind a bounded queue.
//!
//! Data flow: the relay task (never the control thread) → `try_send` on a
//! bounded queue → the recorder thread → MCAP (chunked, indexed, JSON
//! messages with JSON Schemas, so the file opens in Foxglove).
//!
//! Rules:
//! - The recorder never slows the loops: a full queue loses the message
//!   (counted in `lost`), a failed disk stops the recording (logged, and the
//!   reason kept for `/api/health`), and the robot works on.
//! - A chunk is closed and flushed at least every second, so a process
//!   killed mid-run loses at most the last second: [`repair`] recovers the
//!   rest.
//! - Log times are the system's sample times in nanoseconds, on a session
//!   clock that keeps counting across simulated trials (a trial's own time
//!   restarts at 0; `t` inside each message is the trial's).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use serde::Serialize;
use serde_json::{Value, json};
use tandem_shared::flow::calls::{FlowInput, FlowInputs};
use tandem_shared::flow::itvt::{Event, Snapshot};
use tandem_shared::protocol::{StateFrame, ThresholdsMessage};
use tandem_shared::robot::real_cell::SafetyEvent;
use tandem_shared::session::replay::{INDEX_METADATA, RecordedFlow, SessionIndex};
use tandem_shared::session::topics;

/// Messages waiting for the disk: about ten seconds of a live session.
const QUEUE: usize = 8192;
/// A chunk is closed at least this often.
const FLUSH_EVERY: Duration = Duration::from_secs(1);

/// What the recorder is given.
#[derive(Debug, Clone)]
pub enum Record {
    Frame(Arc<StateFrame>),
    Event(Event),
    Thresholds(ThresholdsMessage),
    /// The calls into the decision flow, in order (see `tandem_shared::session::replay`).
    FlowInputs(Vec<FlowInput>),
    /// A real robot's input stream went stale or came back.
    Safety(SafetyEvent),
}

/// The recording's state, for `/api/health`.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RecorderStatus {
    pub file: Option<PathBuf>,
    /// Set when recording stopped early (a full disk, say).
    pub stopped: Option<String>,
    pub messages: u64,
    /// Messages not recorded: no room in the queue, or recording stopped.
    pub lost: u64,
}

/// The sending side, held by the relay task.
#[derive(Clone)]
pub struct RecorderHandle {
    queue: SyncSender<Record>,
    lost: Arc<AtomicU64>,
}

impl RecorderHandle {
    /// Never blocks: a full queue, or a recording that has stopped, loses
    /// the message (and counts it).
    pub fn record(&self, record: Record) {
        if self.queue.try_send(record).is_err() {
            self.lost.fetch_add(1, Ordering::Relaxed);
        }
    }
}

/// Called once, from the recorder's thread, with the reason recording stopped.
type OnStop = Box<dyn Fn(String) + Send>;

/// The running recorder.
pub struct Recorder {
    handle: RecorderHandle,
    status: Arc<Mutex<RecorderStatus>>,
    on_stop: Arc<Mutex<Option<OnStop>>>,
    closing: Arc<AtomicBool>,
    thread: Mutex<Option<std::thread::JoinHandle<()>>>,
}

impl Recorder {
    /// Starts recording into a new file in `dir`, beginning with `config`.
    pub fn start(dir: &Path, config: Value) -> Result<Recorder> {
        let started_ms = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH)?.as_millis();
        let path = dir.join(format!("session-{started_ms}.mcap"));
        if let Err(e) = std::fs::create_dir_all(dir) {
            return Ok(Recorder::stopped(&path, format!("cannot create the sessions folder {}: {e}", dir.display())));
        }
        Recorder::start_at(&path, started_ms as u64, config)
    }

    /// A recorder that records nothing, and says why (and logs it).
    fn stopped(path: &Path, why: String) -> Recorder {
        tracing::error!("{why}; the robot keeps working, unrecorded");
        let (queue, _) = std::sync::mpsc::sync_channel(1);
        let status = RecorderStatus { file: Some(path.to_owned()), stopped: Some(why), ..Default::default() };
        Recorder {
            handle: RecorderHandle { queue, lost: Arc::new(AtomicU64::new(0)) },
            status: Arc::new(Mutex::new(status)),
            on_stop: Arc::new(Mutex::new(None)),
            closing: Arc::new(AtomicBool::new(true)),
            thread: Mutex::new(None),
        }
    }

    /// A file that cannot even be started (a full disk) gives a recorder
    /// that is already stopped and says why: the server runs on without.
    fn start_at(path: &Path, started_ms: u64, config: Value) -> Result<Recorder> {
        let session = SessionWriter::create(path, started_ms).and_then(|mut s| s.write_config(&config).map(|()| s));
        let session = match session {
            Ok(session) => session,
            Err(e) => return Ok(Recorder::stopped(path, format!("cannot start recording {}: {e:#}", path.display()))),
        };
        let (queue, inbox) = std::sync::mpsc::sync_channel(QUEUE);
        let status = Arc::new(Mutex::new(RecorderStatus { file: Some(path.to_owned()), ..Default::default() }));
        let closing = Arc::new(AtomicBool::new(false));
        let handle = RecorderHandle { queue, lost: Arc::new(AtomicU64::new(0)) };
        let on_stop: Arc<Mutex<Option<OnStop>>> = Arc::new(Mutex::new(None));
        let (thread_status, thread_closing) = (status.clone(), closing.clone());
        let thread_on_stop = on_stop.clone();
        let thread = std::thread::Builder::new()
            .name("tandem-recorder".into())
            .spawn(move || run(session, inbox, thread_status, thread_closing, thread_on_stop))?;
        Ok(Recorder { handle, status, on_stop, closing, thread: Mutex::new(Some(thread)) })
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

fn run(
    mut session: SessionWriter,
    inbox: Receiver<Record>,
    status: Arc<Mutex<RecorderStatus>>,
    closing: Arc<AtomicBool>,
    on_stop: Arc<Mutex<Option<OnStop>>>,
) {
    let mut last_flush = Instant::now();
    let fail = |why: String| {
        let why = format!("recording stopped: {why}; the robot keeps working");
        tracing::error!("{why}");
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
                if let Err(e) = session.write(&record) {
                    fail(format!("cannot write {}: {e:#}", session.path.display()));
                    return; // senders only ever try_send: they never block on us
                }
                if let Ok(mut s) = status.lock() {
                    s.messages = session.messages;
                }
            }
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if last_flush.elapsed() >= FLUSH_EVERY {
            if let Err(e) = session.flush() {
                fail(format!("cannot flush {}: {e:#}", session.path.display()));
                return;
            }
            last_flush = Instant::now();
        }
    }
    if let Err(e) = session.finish() {
        fail(format!("cannot finish {}: {e:#}", session.path.display()));
    }
}

/// The channels of a session: topic → (schema name, JSON Schema).
pub fn channels() -> Vec<(&'static str, &'static str, Value)> {
    let xyz = json!({ "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3 });
    let six = json!({ "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6 });
    let t = json!({ "type": "number", "description": "sample time within the trial (s)" });
    let object = |title: &str, properties: Value| json!({ "$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object", "properties": properties });
    vec![
        (
            "/tandem/config",
            "tandem.Config",
            object(
                "tandem.Config",
                json!({
            "workcell": { "type": "object" }, "trees": { "type": "object" }, "thresholds": { "type": "object" },
            "seed": { "type": "integer" }, "system": { "type": "string" }, "version": { "type": "string" } }),
            ),
        ),
        (
            "/tandem/state",
            "tandem.State",
            object(
                "tandem.State",
                json!({
            "t": t, "wrist": { "type": ["array", "null"] }, "tree": { "type": "string" }, "mode": { "type": "string" },
            "posteriors": { "type": "object" }, "timers": { "type": "object" }, "queue": { "type": "array" },
            "forces": { "type": "array" }, "estopped": { "type": "boolean" } }),
            ),
        ),
        (
            "/tandem/camera/detections",
            "tandem.Detection",
            object(
                "tandem.Detection",
                json!({
            "camera": { "type": "string" }, "stamp": t, "position": xyz }),
            ),
        ),
        ("/tandem/wrist", "tandem.Wrist", object("tandem.Wrist", json!({ "t": t, "position": xyz }))),
        (
            "/tandem/joint_states",
            "tandem.JointStates",
            object(
                "tandem.JointStates",
                json!({
            "t": t, "position": six, "velocity": six }),
            ),
        ),
        (
            "/tandem/joint_velocity_command",
            "tandem.JointVelocityCommand",
            object("tandem.JointVelocityCommand", json!({ "t": t, "velocity": six })),
        ),
        (
            "/tandem/wrench",
            "tandem.Wrench",
            object(
                "tandem.Wrench",
                json!({
            "t": t, "force_n": { "type": "number", "description": "force magnitude at the tool (N), 500 Hz" } }),
            ),
        ),
        (
            "/tandem/end_effector",
            "tandem.EndEffector",
            object("tandem.EndEffector", json!({ "t": t, "position": xyz })),
        ),
        (
            "/tandem/robot_status",
            "tandem.RobotStatus",
            object(
                "tandem.RobotStatus",
                json!({
            "t": t, "estopped": { "type": "boolean" } }),
            ),
        ),
        (
            "/tandem/intentions",
            "tandem.Intentions",
            object(
                "tandem.Intentions",
                json!({
            "t": t, "tree": { "type": "string" }, "mode": { "type": "string" }, "posteriors": { "type": "object" },
            "timers": { "type": "object" }, "queue": { "type": "array" } }),
            ),
        ),
        ("/tandem/events", "tandem.Event", object("tandem.Event", json!({ "t": t, "event": { "type": "string" } }))),
        (
            "/tandem/safety",
            "tandem.Safety",
            object(
                "tandem.Safety",
                json!({
            "t": t,
            "stream": {
                "type": "string",
                "enum": tandem_shared::robot::real_cell::Stream::ALL.map(|s| s.name()),
                "description": "what holds the robot: an input stream, the robot's state, or Tandem's own",
            },
            "fresh": { "type": "boolean", "description": "false: this holds the robot now; true: it has cleared" },
            "silent_s": { "type": "number", "description": "time since the stream's last message (s)" },
            "detail": { "type": "string", "description": "what is wrong, for a cause that is not a silence" } }),
            ),
        ),
        (
            topics::FLOW_INPUTS,
            "tandem.FlowInputs",
            object(
                "tandem.FlowInputs",
                json!({
            "trial_start_s": { "type": "number", "description": "session time at the start of the trial (s)" },
            "inputs": { "type": "array", "description": "calls into the decision flow, in order: start, force, track, pop_task, thresholds",
                "items": { "type": "object", "properties": { "call": { "type": "string" } }, "required": ["call"] } } }),
            ),
        ),
        (
            "/tandem/thresholds",
            "tandem.Thresholds",
            object(
                "tandem.Thresholds",
                json!({
            "thresholds": { "type": "object" }, "changed_by": { "type": "string" }, "t": t }),
            ),
        ),
    ]
}

/// An open session file, with its channel ids and the session clock.
pub struct SessionWriter {
    path: PathBuf,
    /// `None` once a write failed: the mcap writer must then not be dropped
    /// (its `Drop` finishes the file and panics on the broken state), so it
    /// is forgotten, leaking its buffers once per failed session.
    writer: Option<mcap::Writer<BufWriter<File>>>,
    channel: BTreeMap<&'static str, u16>,
    sequence: u32,
    messages: u64,
    /// Session time at the start of the current trial (s), and the last
    /// trial time seen (a smaller one means a new trial).
    trial_offset_s: f64,
    last_trial_t: f64,
    started_ms: u64,
    /// Written as metadata when the file closes.
    index: SessionIndex,
}

impl SessionWriter {
    pub fn create(path: &Path, started_ms: u64) -> Result<SessionWriter> {
        let file = File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
        let writer = write_options().create(BufWriter::new(file))?;
        let mut session = SessionWriter {
            path: path.to_owned(),
            writer: Some(writer),
            channel: BTreeMap::new(),
            sequence: 0,
            messages: 0,
            trial_offset_s: 0.0,
            last_trial_t: 0.0,
            started_ms,
            index: SessionIndex::default(),
        };
        for (topic, schema, json_schema) in channels() {
            let schema_id = session.mcap(|w| w.add_schema(schema, "jsonschema", json_schema.to_string().as_bytes()))?;
            let channel_id = session.mcap(|w| w.add_channel(schema_id, topic, "json", &BTreeMap::new()))?;
            session.channel.insert(topic, channel_id);
        }
        Ok(session)
    }

    /// One operation on the mcap writer; a failure retires it for good.
    fn mcap<T>(
        &mut self,
        operation: impl FnOnce(&mut mcap::Writer<BufWriter<File>>) -> mcap::McapResult<T>,
    ) -> Result<T> {
        let writer = self.writer.as_mut().context("the recording has already stopped")?;
        match operation(writer) {
            Ok(value) => Ok(value),
            Err(e) => {
                std::mem::forget(self.writer.take());
                Err(e.into())
            }
        }
    }

    /// Closes the current chunk and flushes it to the disk.
    fn flush(&mut self) -> Result<()> {
        self.mcap(|w| w.flush())
    }

    /// The session index, the summary and the MCAP indexes: the file is complete.
    pub fn finish(&mut self) -> Result<()> {
        let index = index_metadata(&self.index)?;
        self.mcap(|w| w.write_metadata(&index))?;
        self.mcap(|w| w.finish().map(drop))
    }

    pub fn write_config(&mut self, config: &Value) -> Result<()> {
        let mut metadata = BTreeMap::new();
        metadata.insert("started_unix_ms".to_owned(), self.started_ms.to_string());
        self.mcap(|w| w.write_metadata(&mcap::records::Metadata { name: "session".into(), metadata }))?;
        self.put("/tandem/config", 0.0, config)
    }

    /// Session time (s) of a trial time `t`, noticing new trials.
    fn session_time(&mut self, t: f64) -> f64 {
        if t + 1e-9 < self.last_trial_t {
            self.trial_offset_s += self.last_trial_t;
        }
        self.last_trial_t = t;
        self.trial_offset_s + t
    }

    fn put(&mut self, topic: &'static str, session_s: f64, message: &impl Serialize) -> Result<()> {
        let data = serde_json::to_vec(message)?;
        let channel_id = self.channel[topic];
        let log_time = (session_s.max(0.0) * 1e9).round() as u64;
        self.sequence = self.sequence.wrapping_add(1);
        let header =
            mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time, publish_time: log_time };
        self.mcap(|w| w.write_to_known_channel(&header, &data))?;
        self.messages += 1;
        Ok(())
    }

    pub fn write(&mut self, record: &Record) -> Result<()> {
        match record {
            Record::Frame(frame) => self.write_frame(frame),
            Record::Event(event) => {
                let s = self.session_time(event.t);
                self.index.note_event(event);
                self.put("/tandem/events", s, event)
            }
            Record::Thresholds(change) => {
                let s = self.session_time(change.t.max(self.last_trial_t));
                self.put("/tandem/thresholds", s, change)
            }
            Record::FlowInputs(inputs) => self.write_flow_inputs(inputs),
            Record::Safety(event) => {
                let s = self.session_time(event.t);
                self.put("/tandem/safety", s, event)
            }
        }
    }

    /// A batch is logged at its first call's time; a trial's start is
    /// noticed here, before anything else of that trial arrives.
    fn write_flow_inputs(&mut self, inputs: &[FlowInput]) -> Result<()> {
        let Some(first) = inputs.first() else { return Ok(()) };
        let s = self.session_time(first.t());
        let trial_start_s = self.trial_offset_s;
        for input in &inputs[1..] {
            self.session_time(input.t());
        }
        let batch = FlowInputs { trial_start_s, inputs: inputs.to_vec() };
        self.index.note_batch(&batch);
        self.put(topics::FLOW_INPUTS, s, &batch)
    }

    /// A frame is both inputs and outputs: each goes to its own channel,
    /// and the whole frame to `/tandem/state` for replay.
    fn write_frame(&mut self, f: &StateFrame) -> Result<()> {
        let offset = self.session_time(f.t) - f.t;
        let s = f.t + offset;
        for d in &f.detections {
            self.put("/tandem/camera/detections", d.stamp + offset, d)?;
        }
        if let Some(w) = f.wrist {
            self.put("/tandem/wrist", s, &json!({ "t": f.t, "position": w }))?;
        }
        self.put(
            "/tandem/joint_states",
            s,
            &json!({ "t": f.t, "position": f.joints.position, "velocity": f.joints.velocity }),
        )?;
        self.put("/tandem/joint_velocity_command", s, &json!({ "t": f.t, "velocity": f.joints.velocity }))?;
        for force in &f.forces {
            self.put("/tandem/wrench", force.t + offset, force)?;
        }
        self.put("/tandem/end_effector", s, &json!({ "t": f.t, "position": f.end_effector }))?;
        self.put("/tandem/robot_status", s, &json!({ "t": f.t, "estopped": f.estopped }))?;
        let intentions = Snapshot {
            t: f.t,
            tree: f.tree,
            mode: f.mode,
            posteriors: f.posteriors.clone(),
            timers: f.timers.clone(),
            queue: f.queue.clone(),
        };
        self.put("/tandem/intentions", s, &intentions)?;
        let mut frame = f.clone();
        frame.dropped = 0;
        frame.seq = 0;
        self.put("/tandem/state", s, &frame)
    }
}

/// The session index as an MCAP metadata record (`tandem.index`, one JSON value).
fn index_metadata(index: &SessionIndex) -> Result<mcap::records::Metadata> {
    let mut metadata = BTreeMap::new();
    metadata.insert("index".to_owned(), serde_json::to_string(index)?);
    Ok(mcap::records::Metadata { name: INDEX_METADATA.into(), metadata })
}

/// How sessions are written: chunks uncompressed (the browser's MCAP reader
/// has no zstd or lz4; the server's has them only to import rosbag2 files),
/// at most mcap's default 768 KiB each, so that a seek reads under a megabyte.
fn write_options() -> mcap::WriteOptions {
    mcap::WriteOptions::new().profile("").library(concat!("tandem ", env!("CARGO_PKG_VERSION"))).compression(None)
}

/// The session files in `dir`, newest first.
pub fn session_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(Result::ok)
        .map(|entry| entry.path())
        .filter(|path| path.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    files.reverse();
    Ok(files)
}

/// What a session file holds.
#[derive(Debug, Clone, Serialize)]
pub struct SessionInfo {
    pub id: String,
    pub path: PathBuf,
    pub size_bytes: u64,
    /// Unix ms at the start, from the file's `session` metadata.
    pub started_unix_ms: Option<u64>,
    pub duration_s: f64,
    /// Messages per topic.
    pub counts: BTreeMap<String, u64>,
    /// False for a file still being written, or cut short (see `repair`).
    pub complete: bool,
    /// Decisions in the file's `tandem.index` (none in a file cut short).
    pub indexed_decisions: Option<usize>,
}

/// Reads a session's summary and metadata from the end of the file (an
/// hour-long session is not read whole); a file without a summary (still
/// recording, or killed) is scanned message by message up to where it ends.
pub fn inspect(path: &Path) -> Result<SessionInfo> {
    let mut file = File::open(path).with_context(|| format!("cannot read {}", path.display()))?;
    let size_bytes = file.metadata()?.len();
    let id = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let summary = read_summary(&mut file, size_bytes).ok().flatten();
    let mut counts = BTreeMap::new();
    let (mut first, mut last) = (u64::MAX, 0u64);
    let complete = summary.as_ref().is_some_and(|s| s.stats.is_some());
    let (mut started_unix_ms, mut indexed_decisions) = (None, None);
    match summary.as_ref().and_then(|s| s.stats.as_ref().map(|stats| (s, stats))) {
        Some((summary, stats)) => {
            for (id, count) in &stats.channel_message_counts {
                if let Some(channel) = summary.channels.get(id) {
                    counts.insert(channel.topic.clone(), *count);
                }
            }
            (first, last) = (stats.message_start_time, stats.message_end_time);
            started_unix_ms = read_metadata(&mut file, summary, "session")
                .and_then(|m| m.metadata.get("started_unix_ms")?.parse().ok());
            indexed_decisions = read_metadata(&mut file, summary, INDEX_METADATA)
                .and_then(|m| serde_json::from_str::<SessionIndex>(m.metadata.get("index")?).ok())
                .map(|index| index.decisions.len());
        }
        None => {
            let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
            for message in readable_messages(&bytes) {
                *counts.entry(message.channel.topic.clone()).or_insert(0) += 1;
                first = first.min(message.log_time);
                last = last.max(message.log_time);
            }
        }
    }
    Ok(SessionInfo {
        indexed_decisions,
        id,
        path: path.to_owned(),
        size_bytes,
        started_unix_ms,
        duration_s: if last >= first { (last - first) as f64 / 1e9 } else { 0.0 },
        counts,
        complete,
    })
}

/// The summary section, through mcap's sans-I/O reader: a seek to the
/// footer, a seek to the summary, and reads of just those bytes.
fn read_summary(file: &mut File, size: u64) -> Result<Option<mcap::Summary>> {
    use mcap::sans_io::summary_reader::{SummaryReadEvent, SummaryReader, SummaryReaderOptions};
    use std::io::{Read, Seek};
    let mut reader = SummaryReader::new_with_options(SummaryReaderOptions::default().with_file_size(size));
    while let Some(event) = reader.next_event() {
        match event? {
            SummaryReadEvent::ReadRequest(n) => {
                let read = file.read(reader.insert(n))?;
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => reader.notify_seeked(file.seek(to)?),
        }
    }
    Ok(reader.finish())
}

/// One metadata record, by name, read where the summary says it is.
fn read_metadata(file: &mut File, summary: &mcap::Summary, name: &str) -> Option<mcap::records::Metadata> {
    use std::io::{Read, Seek, SeekFrom};
    let index = summary.metadata_indexes.iter().find(|m| m.name == name)?;
    let mut record = vec![0u8; usize::try_from(index.length).ok()?];
    file.seek(SeekFrom::Start(index.offset)).ok()?;
    file.read_exact(&mut record).ok()?;
    let (&op, rest) = record.split_first()?;
    match mcap::parse_record(op, rest.get(8..)?).ok()? {
        mcap::records::Record::Metadata(metadata) => Some(metadata),
        _ => None,
    }
}

/// Every message of a file up to the first damaged record.
pub fn readable_messages(bytes: &[u8]) -> impl Iterator<Item = mcap::Message<'static>> + '_ {
    let stream =
        mcap::MessageStream::new_with_options(bytes, enumset::EnumSet::only(mcap::read::Options::IgnoreEndMagic));
    stream.into_iter().flatten().map_while(Result::ok)
}

/// Rewrites a session cut short (killed, power lost) as a complete file:
/// every message up to the damage, with a summary and indexes. Returns how
/// many messages it kept.
pub fn repair(damaged: &Path, out: &Path) -> Result<u64> {
    let bytes = std::fs::read(damaged).with_context(|| format!("cannot read {}", damaged.display()))?;
    let file = File::create(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut writer = write_options().create(BufWriter::new(file))?;
    let mut kept = 0;
    let mut flow = RecordedFlow::default();
    for message in readable_messages(&bytes) {
        // A message that does not parse is still kept; the index skips it.
        let _ = flow.add(&message.channel.topic, message.log_time, &message.data);
        writer.write(&message)?;
        kept += 1;
    }
    writer.write_metadata(&index_metadata(&flow.index())?)?;
    writer.finish()?;
    Ok(kept)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_disk_stops_the_recording_and_says_why_without_blocking_anyone() {
        // /dev/full accepts the file's creation and fails every write with
        // ENOSPC, as a full disk does.
        let recorder = Recorder::start_at(Path::new("/dev/full"), 0, json!({})).unwrap();
        let (told, heard) = std::sync::mpsc::channel();
        recorder.on_stop(move |why| told.send(why).unwrap());
        let handle = recorder.handle();
        let event = Event { t: 0.5, kind: tandem_shared::flow::itvt::EventKind::CooperationDetected };
        let started = Instant::now();
        while recorder.status().stopped.is_none() {
            // The sender never blocks, whatever the disk does.
            for _ in 0..100 {
                handle.record(Record::Event(event.clone()));
            }
            assert!(started.elapsed() < Duration::from_secs(10), "the failure was never noticed");
            std::thread::sleep(Duration::from_millis(10));
        }
        let why = recorder.status().stopped.unwrap();
        assert!(why.contains("No space left on device"), "{why}");
        let said = heard.recv_timeout(Duration::from_secs(5)).expect("the clients are told");
        assert_eq!(said, why);
        for _ in 0..2 * QUEUE {
            handle.record(Record::Event(event.clone()));
        }
        assert!(recorder.status().lost > 0, "a stopped recorder loses, it does not block");
        recorder.stop();
    }
}
