//! [`SessionWriter`]: an open session file (MCAP: chunked, indexed; JSON
//! messages but for the flow's call log and Foxglove's channels, which are
//! protobuf), its channel ids and the session clock across trials.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};
use prost::Message as _;
use serde::Serialize;
use tandem_shared::Thresholds;
use tandem_shared::flow::calls::{FlowInput, PackedCalls};
use tandem_shared::protocol::study::Study;
use tandem_shared::protocol::trial::Mark;
use tandem_shared::protocol::{StateFrame, Trees, WorkcellLayout};
use tandem_shared::robot::controller::System;
use tandem_shared::robot::workcell::Workcell;
use tandem_shared::session::index::{INDEX_METADATA, SessionIndex, SessionPart};
use tandem_shared::session::topics::{self, JointStates, RobotStatus, SessionConfig, TimedPoint, Wrench};

use super::Record;
use super::clock::SessionClock;
use super::live::{Account, Ledger, LiveView, SchemaRecord};
use crate::foxglove_view::{self, Scene};
use mcap::records::SchemaHeader;

/// An open session file, with its channel ids and the session clock.
pub struct SessionWriter {
    pub(super) path: PathBuf,
    /// `None` once a write failed: the mcap writer must then not be dropped
    /// (its `Drop` finishes the file and panics on the broken state), so it
    /// is forgotten, leaking its buffers once per failed session.
    pub(super) writer: Option<mcap::Writer<BufWriter<File>>>,
    /// The same open file, to fsync what the writer flushed: a chunk on the
    /// disk survives a power loss, not only a killed process.
    pub(super) sync: File,
    pub(super) channel: BTreeMap<&'static str, u16>,
    pub(super) sequence: u32,
    pub(super) messages: u64,
    /// Where each message goes on the session's one clock.
    pub(super) clock: SessionClock,
    /// Written as metadata when the file closes.
    pub(super) index: SessionIndex,
    /// What has been written so far (the recorder publishes it at each
    /// chunk close, so that listing the live session reads nothing).
    pub(super) written: Written,
    /// The schemas and channels as registered, and where the closed chunks
    /// lie: what the live view's summary is made of ([`super::live`]).
    pub(super) schemas: Vec<SchemaRecord>,
    pub(super) channels: Vec<mcap::records::Channel>,
    pub(super) ledger: Ledger,
    /// The workcell's part of Foxglove's scene (from the config).
    pub(super) scene: Scene,
    /// The flow inputs logged since the last chunk close, written as a
    /// chunk of their own right after it ([`SessionWriter::close_chunk`]).
    pub(super) flow_pending: Vec<(mcap::records::MessageHeader, Vec<u8>)>,
    /// The config as it stands (the thresholds change): what the next part
    /// of the session begins with.
    pub(super) config: Option<SessionConfig>,
}

/// What a session holds so far: messages per topic and their log times.
#[derive(Debug, Clone, Default)]
pub struct Written {
    pub counts: BTreeMap<&'static str, u64>,
    /// The earliest and latest log times (ns); `None` before any message.
    pub span_ns: Option<(u64, u64)>,
}

impl Written {
    fn note(&mut self, topic: &'static str, log_time: u64) {
        *self.counts.entry(topic).or_insert(0) += 1;
        let (first, last) = self.span_ns.unwrap_or((log_time, log_time));
        self.span_ns = Some((first.min(log_time), last.max(log_time)));
    }
}

impl SessionWriter {
    /// A session written into `file` (made by [`super::create_new`]), which
    /// is at `path`, whose session clock starts at `started_unix_ns`.
    pub fn new(file: File, path: &Path, started_unix_ns: u64) -> Result<SessionWriter> {
        SessionWriter::with_clock(file, path, SessionClock::new(started_unix_ns))
    }

    fn with_clock(file: File, path: &Path, clock: SessionClock) -> Result<SessionWriter> {
        let sync = file.try_clone().with_context(|| format!("cannot sync {}", path.display()))?;
        let writer = write_options().create(BufWriter::new(file))?;
        let mut session = SessionWriter {
            path: path.to_owned(),
            sync,
            writer: Some(writer),
            channel: BTreeMap::new(),
            sequence: 0,
            messages: 0,
            clock,
            index: SessionIndex::default(),
            written: Written::default(),
            schemas: Vec::new(),
            channels: Vec::new(),
            ledger: Ledger::default(),
            scene: Scene::default(),
            flow_pending: Vec::new(),
            config: None,
        };
        for c in topics::channels() {
            session.register(c.topic, c.schema_name, c.schema_encoding, c.schema, c.message_encoding)?;
        }
        for channel in foxglove_view::channels() {
            let schema = channel.schema;
            session.register(
                channel.topic,
                &schema.name,
                &schema.encoding,
                schema.data.into_owned(),
                &channel.message_encoding,
            )?;
        }
        Ok(session)
    }

    /// Adds a schema and its channel, and keeps both for the live view.
    fn register(
        &mut self,
        topic: &'static str,
        name: &str,
        encoding: &str,
        schema: Vec<u8>,
        message_encoding: &str,
    ) -> Result<()> {
        let schema_id = self.mcap(|w| w.add_schema(name, encoding, &schema))?;
        let channel_id = self.mcap(|w| w.add_channel(schema_id, topic, message_encoding, &BTreeMap::new()))?;
        self.channel.insert(topic, channel_id);
        let header = SchemaHeader { id: schema_id, name: name.into(), encoding: encoding.into() };
        self.schemas.push(SchemaRecord { header, data: schema });
        self.channels.push(mcap::records::Channel {
            id: channel_id,
            schema_id,
            topic: topic.into(),
            message_encoding: message_encoding.into(),
            metadata: BTreeMap::new(),
        });
        Ok(())
    }

    /// The session as a complete file up to its last closed chunk (call
    /// after [`SessionWriter::flush`]): the chunks written since the last
    /// call are indexed, and the tail made from what has been written.
    pub(super) fn live_view(&mut self) -> Result<LiveView> {
        let len = self.sync.metadata().with_context(|| format!("cannot stat {}", self.path.display()))?.len();
        self.ledger.scan(&self.sync, len)?;
        let counts = self.written.counts.iter().map(|(topic, n)| (self.channel[topic], *n)).collect();
        let account = Account {
            schemas: &self.schemas,
            channels: &self.channels,
            counts,
            span_ns: self.written.span_ns,
            index: index_metadata(&self.index)?,
        };
        self.ledger.view(&account)
    }

    /// One operation on the mcap writer; a failure retires it for good.
    pub(super) fn mcap<T>(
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

    /// Closes the current chunk and writes it to the disk (fsync: the data,
    /// not the metadata, which is all a reader of the chunks needs).
    pub(super) fn flush(&mut self) -> Result<()> {
        self.close_chunk()?;
        self.sync.sync_data().with_context(|| format!("cannot sync {}", self.path.display()))
    }

    /// Closes the current chunk, then writes the flow inputs logged during
    /// it as a chunk of their own (both to the file, not synced).
    ///
    /// The flow inputs are most of a session's JSON and only what-if reads
    /// them; in chunks of their own, a what-if over the whole session reads
    /// them without unpacking the scene, and a seek reads the scene without
    /// unpacking them (each chunk's message indexes name its channels:
    /// [`tandem_shared::session::file::chunks_of_topics`]).
    fn close_chunk(&mut self) -> Result<()> {
        self.mcap(|w| w.flush())?;
        if !self.flow_pending.is_empty() {
            let pending = std::mem::take(&mut self.flow_pending);
            for (header, data) in &pending {
                self.mcap(|w| w.write_to_known_channel(header, data))?;
            }
            self.mcap(|w| w.flush())?;
        }
        self.clock.chunk_closed();
        Ok(())
    }

    /// The session index, the summary and the MCAP indexes: the file is complete.
    pub fn finish(&mut self) -> Result<()> {
        self.close_chunk()?;
        let index = index_metadata(&self.index)?;
        self.mcap(|w| w.write_metadata(&index))?;
        if let Some(study) = self.index.study.as_ref().map(study_metadata) {
            self.mcap(|w| w.write_metadata(&study))?;
        }
        self.mcap(|w| w.finish().map(drop))?;
        self.sync.sync_all().with_context(|| format!("cannot sync {}", self.path.display()))
    }

    /// The file's first message: the config, at the file's start (the
    /// session clock's zero, or a later part's start).
    pub fn write_config(&mut self, config: &SessionConfig) -> Result<()> {
        let mut metadata = BTreeMap::new();
        metadata.insert("started_unix_ms".to_owned(), (self.log_time_of_start() / 1_000_000).to_string());
        self.mcap(|w| w.write_metadata(&mcap::records::Metadata { name: "session".into(), metadata }))?;
        self.scene = Scene::new(&config.workcell);
        self.config = Some(config.clone());
        self.put(topics::CONFIG, self.clock.start_s(), config)
    }

    /// The log time of the file's start (Unix epoch ns).
    pub fn log_time_of_start(&self) -> u64 {
        self.clock.log_time(self.clock.start_s())
    }

    /// Whether this file holds `part_s` of session time or more: the
    /// recorder then ends it after the frame just written, and goes on in
    /// the next part ([`SessionWriter::next_part`]).
    pub fn part_is_full(&self, part_s: f64) -> bool {
        self.clock.part_span_s() >= part_s
    }

    /// Where the next part of this session goes: beside this file, named
    /// for the session (its first part) and the part's number,
    /// `session-1797598037676-part2.mcap`.
    pub fn next_part_path(&self) -> PathBuf {
        let part = self.part();
        self.path.with_file_name(format!("{}-part{}.mcap", part.session, part.number + 1))
    }

    /// This file's place in its session, as it would be if the session
    /// rolled over now: a first part, unless it is a later one already.
    fn part(&self) -> SessionPart {
        self.index.part.clone().unwrap_or_else(|| SessionPart {
            session: session_id(&self.path),
            number: 1,
            previous: None,
            origin_unix_ns: self.clock.origin_ns(),
            from_s: 0.0,
            trial_starts: Vec::new(),
        })
    }

    /// Ends this file after its last frame ([`SessionWriter::finish`], its
    /// index naming its part) and begins the session's next part in `file`
    /// (at `path`): the same session clock and trial, the trial starts so
    /// far, the config with the thresholds of now, and the calls into the
    /// flow going on where they were (`tandem_shared::session::index::SessionPart`).
    pub fn next_part(&mut self, file: File, path: &Path) -> Result<SessionWriter> {
        let config = self.config.clone().context("the session has no config to begin its next part with")?;
        let this = self.part();
        self.index.part = Some(this.clone());
        self.finish()?;
        let mut next = SessionWriter::with_clock(file, path, self.clock.next_part())?;
        let from_s = next.clock.start_s();
        next.index.trial_starts = self.index.trial_starts.clone();
        // A study set before the part began holds for the parts after.
        next.index.study = self.index.study.clone();
        next.index.part = Some(SessionPart {
            number: this.number + 1,
            previous: Some(session_id(&self.path)),
            from_s,
            trial_starts: self.index.trial_starts.clone(),
            ..this
        });
        next.write_config(&SessionConfig { part: next.index.part.clone(), ..config })?;
        Ok(next)
    }

    pub(super) fn put(&mut self, topic: &'static str, session_s: f64, message: &impl Serialize) -> Result<()> {
        let data = serde_json::to_vec(message)?;
        self.put_bytes(topic, session_s, &data)
    }

    /// A Foxglove message, made by `message` from its log time.
    fn put_foxglove<M: foxglove::Encode>(
        &mut self,
        topic: &'static str,
        session_s: f64,
        message: impl FnOnce(u64) -> M,
    ) -> Result<()> {
        let data = foxglove_view::encode(&message(self.clock.log_time(session_s)));
        self.put_bytes(topic, session_s, &data)
    }

    fn put_bytes(&mut self, topic: &'static str, session_s: f64, data: &[u8]) -> Result<()> {
        let session_s = self.clock.in_part(session_s);
        let channel_id = self.channel[topic];
        let log_time = self.clock.log_time(session_s);
        self.sequence = self.sequence.wrapping_add(1);
        let header =
            mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time, publish_time: log_time };
        if self.clock.chunk_due(session_s) {
            self.close_chunk()?;
        }
        if topic == topics::FLOW_INPUTS {
            self.flow_pending.push((header, data.to_vec()));
        } else {
            self.mcap(|w| w.write_to_known_channel(&header, data))?;
        }
        self.messages += 1;
        self.written.note(topic, log_time);
        self.clock.logged(session_s);
        Ok(())
    }

    pub fn write(&mut self, record: &Record) -> Result<()> {
        match record {
            Record::Frame(frame) => self.write_frame(frame),
            Record::Event(event) => {
                let s = self.clock.trial(event.t);
                self.index.note_event(event);
                self.put(topics::EVENTS, s, event)?;
                self.put_foxglove(foxglove_view::LOG, s, |ns| foxglove_view::event_log(event, ns))
            }
            Record::Thresholds(change) => {
                if let Some(config) = &mut self.config {
                    config.thresholds = change.thresholds;
                }
                let s = self.clock.change(change.t);
                self.put(topics::THRESHOLDS, s, change)
            }
            Record::FlowInputs(inputs) => self.write_flow_inputs(inputs),
            Record::Safety(event) => {
                let s = self.clock.trial(event.t);
                self.put(topics::SAFETY, s, event)?;
                self.put_foxglove(foxglove_view::LOG, s, |ns| foxglove_view::safety_log(event, ns))
            }
            Record::Action(action) => {
                let s = self.clock.change(action.t);
                self.index.note_action(s, action);
                self.put(topics::ACTIONS, s, action)
            }
            Record::Study(set) => {
                let s = self.clock.change(set.t);
                self.index.study = Some(set.study.clone()).filter(|s| !s.is_empty());
                self.put(topics::STUDY, s, set)
            }
            Record::Trial(mark) => {
                // A start is the trial's (in simulation its clock starts again).
                let s = match mark.mark {
                    Mark::Start { .. } => self.clock.trial(mark.t),
                    _ => self.clock.change(mark.t),
                };
                self.index.add_mark(s, mark);
                self.put(topics::TRIALS, s, mark)?;
                self.put_foxglove(foxglove_view::LOG, s, |ns| foxglove_view::trial_log(mark, ns))
            }
            Record::Note(note) => {
                // At the moment it is about, which may be a little before
                // the newest message (never in an earlier trial).
                let s = self.clock.note(note.t);
                self.index.add_note(s, note);
                self.put(topics::NOTES, s, note)?;
                self.put_foxglove(foxglove_view::LOG, s, |ns| foxglove_view::note_log(note, ns))
            }
        }
    }

    /// A batch is logged at its first call's time; a trial's start is
    /// noticed here, before anything else of that trial arrives.
    pub(super) fn write_flow_inputs(&mut self, inputs: &[FlowInput]) -> Result<()> {
        let Some(first) = inputs.first() else { return Ok(()) };
        let s = self.clock.trial(first.t());
        let trial_start_s = self.clock.trial_start_s();
        for input in &inputs[1..] {
            self.clock.trial(input.t());
        }
        let batch = PackedCalls::pack(trial_start_s, inputs);
        self.index.note_batch(&batch);
        self.put_bytes(topics::FLOW_INPUTS, s, &batch.encode_to_vec())
    }

    /// A frame is both inputs and outputs: each goes to its own channel,
    /// and the whole frame to `/tandem/state` for replay.
    pub(super) fn write_frame(&mut self, f: &StateFrame) -> Result<()> {
        if let Some(config) = &mut self.config {
            // A later part's configuration starts with the system in force.
            config.system = f.system;
        }
        let offset = self.clock.trial(f.t) - f.t;
        let s = f.t + offset;
        for d in &f.detections {
            self.put(topics::DETECTIONS, d.stamp + offset, d)?;
        }
        if let Some(position) = f.wrist {
            self.put(topics::WRIST, s, &TimedPoint { t: f.t, position })?;
        }
        let joints = JointStates { t: f.t, position: f.joints.position, velocity: f.joints.velocity };
        self.put(topics::JOINT_STATES, s, &joints)?;
        if let Some(first) = f.forces.first() {
            self.put(topics::WRENCH, first.t + offset, &Wrench { samples: f.forces.clone() })?;
        }
        self.put(topics::END_EFFECTOR, s, &TimedPoint { t: f.t, position: f.end_effector })?;
        self.put(topics::ROBOT_STATUS, s, &RobotStatus { t: f.t, estopped: f.estopped })?;
        self.put(topics::INTENTIONS, s, &f.snapshot())?;
        let mut scene = std::mem::take(&mut self.scene);
        let regions = scene.regions(f, self.clock.log_time(s));
        self.put_foxglove(foxglove_view::SCENE, s, |ns| scene.update(f, ns))?;
        if let Some(regions) = regions {
            self.put_foxglove(foxglove_view::REGIONS, s, |_| regions)?;
        }
        self.put_foxglove(foxglove_view::TRANSFORMS, s, |ns| scene.transforms(f, ns))?;
        self.scene = scene;
        let mut frame = f.clone();
        frame.dropped = 0;
        frame.seq = 0;
        self.clock.frame(s);
        self.put(topics::STATE, s, &frame)
    }
}

/// What a session records first about `cell`: this Tandem's version, the
/// decision flow, the workcell and what clients draw of it (its layout and
/// trees, in the robot base frame), and the thresholds at the start. Where it
/// ran is the caller's to say; by default: not simulated, no ROS 2, no
/// seed, not imported.
pub fn session_config(cell: &Workcell, thresholds: Thresholds) -> Result<SessionConfig> {
    let base = cell.in_base_frame();
    let (layout, trees) = (WorkcellLayout::of(&base), Trees::of(&base.region)?);
    Ok(SessionConfig {
        part: None,
        version: env!("CARGO_PKG_VERSION").into(),
        simulated: false,
        ros: None,
        system: System::default(),
        seed: None,
        imported_from: None,
        workcell: cell.clone(),
        layout,
        trees,
        thresholds,
    })
}

/// A session file's id: its name without `.mcap`.
pub fn session_id(path: &Path) -> String {
    path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default()
}

/// The name of the MCAP metadata record of the study a session belongs
/// to: plain strings, for tools that show a file's metadata (Foxglove's
/// panel, `mcap info`); Tandem itself reads the index's.
pub const STUDY_METADATA: &str = "study";

/// The study as an MCAP metadata record ([`STUDY_METADATA`]).
fn study_metadata(study: &Study) -> mcap::records::Metadata {
    let mut metadata = BTreeMap::new();
    metadata.insert("participant".to_owned(), study.participant.clone());
    metadata.insert("condition".to_owned(), study.condition.clone());
    metadata.insert("trial".to_owned(), study.trial.map(|t| t.to_string()).unwrap_or_default());
    mcap::records::Metadata { name: STUDY_METADATA.into(), metadata }
}

/// The session index as an MCAP metadata record (`tandem.index`, one JSON value).
pub(super) fn index_metadata(index: &SessionIndex) -> Result<mcap::records::Metadata> {
    let mut metadata = BTreeMap::new();
    metadata.insert("index".to_owned(), serde_json::to_string(index)?);
    Ok(mcap::records::Metadata { name: INDEX_METADATA.into(), metadata })
}

/// How sessions are written: chunks of at most mcap's default 768 KiB of
/// records and a second of session ([`CHUNK_S`](super::clock::CHUNK_S), about 180 KiB), so that a
/// seek unpacks well under a megabyte, compressed with zstd at
/// [`ZSTD_LEVEL`] on the recorder's own thread: no compression workers,
/// which would compete with the control thread for this machine's cores.
/// Every reader, the browser's too, unpacks them with
/// [`tandem_shared::session::file::decompress`]. The message indexes stay:
/// Foxglove's reader finds a chunk's messages through them.
pub(super) fn write_options() -> mcap::WriteOptions {
    mcap::WriteOptions::new()
        .profile("")
        .library(concat!("tandem ", env!("CARGO_PKG_VERSION")))
        .compression(Some(mcap::Compression::Zstd))
        .compression_level(ZSTD_LEVEL)
        .compression_threads(0)
}

/// Measured on a live session's one-second chunks (Python's zstandard,
/// the same library): level 3, zstd's default, packs them 5.0 times at
/// 1.2 ms of CPU per second of session; level 6, 5.6 times at 3.1 ms
/// (0.3 % of a core); level 15, 6.3 times at 24 ms. The message indexes
/// (16 bytes a message, about 800 messages a second) stay uncompressed,
/// so the whole file is 3.8 (level 3) and 4.1 (level 6) times smaller
/// than with uncompressed chunks.
pub const ZSTD_LEVEL: u32 = 6;

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;

    use tandem_shared::flow::calls::packed;
    use tandem_shared::flow::itvt::ItvtConfig;
    use tandem_shared::protocol::ThresholdsMessage;
    use tandem_shared::session::file::{FOOTER_TAIL, chunk_messages, chunks_of_topics, summary_from, summary_start};

    use super::*;

    use super::super::example_frame as frame;

    #[test]
    fn a_threshold_change_before_its_moments_flow_calls_starts_no_trial() {
        let dir = tempfile::tempdir().unwrap();
        let (file, path) =
            super::super::create_new(&dir.path().join("s.mcap"), super::super::OnCollision::Refuse).unwrap();
        let mut session = SessionWriter::new(file, &path, 1_800_000_000_000_000_000).unwrap();
        session.write_config(&session_config(&Workcell::default(), Thresholds::default()).unwrap()).unwrap();
        session.write(&Record::Frame(frame(8.032))).unwrap();
        // The change is stamped with the control thread's time; the force
        // samples before it reach the recorder after it, then the frame.
        let change = ThresholdsMessage { thresholds: Thresholds::default(), changed_by: "operator".into(), t: 8.05 };
        session.write(&Record::Thresholds(change)).unwrap();
        session.write(&Record::FlowInputs(vec![FlowInput::Force { t: 8.04, force_n: 0.5 }])).unwrap();
        session.write(&Record::Frame(frame(8.066))).unwrap();
        assert_eq!(
            (session.clock.trial_start_s(), session.clock.part_span_s()),
            (0.0, 8.066),
            "one trial, on its own clock"
        );
        // A trial's time that goes back is a new trial.
        session.write(&Record::FlowInputs(vec![FlowInput::Force { t: 0.002, force_n: 0.5 }])).unwrap();
        assert_eq!(session.clock.trial_start_s(), 8.066);
        session.finish().unwrap();
    }

    #[test]
    fn the_flow_inputs_go_into_chunks_of_their_own_which_a_reader_picks_by_topic() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("session.mcap");
        let (file, path) = super::super::create_new(&path, super::super::OnCollision::Refuse).unwrap();
        let mut session = SessionWriter::new(file, &path, 1_800_000_000_000_000_000).unwrap();
        session.write_config(&session_config(&Workcell::default(), Thresholds::default()).unwrap()).unwrap();
        let mut written = vec![FlowInput::Start { config: ItvtConfig::new(Vec::new()) }];
        session.write(&Record::FlowInputs(written.clone())).unwrap();
        // Five seconds at 30 Hz, a batch of force samples before each frame.
        for k in 1..150 {
            let t = f64::from(k) / 30.0;
            let batch: Vec<FlowInput> =
                (0..16).map(|j| FlowInput::Force { t: t - f64::from(j) * 0.002, force_n: 0.5 }).collect();
            session.write(&Record::FlowInputs(batch.clone())).unwrap();
            written.extend(batch);
            session.write(&Record::Frame(frame(t))).unwrap();
        }
        session.finish().unwrap();

        let bytes = std::fs::read(&path).unwrap();
        let size = bytes.len() as u64;
        let start = summary_start(&bytes[bytes.len() - FOOTER_TAIL as usize..], size).unwrap().unwrap();
        let summary = summary_from(&bytes[start as usize..], start, size).unwrap().unwrap();
        let id = |topic: &str| summary.channels.values().find(|c| c.topic == topic).unwrap().id;
        let flow = id(topics::FLOW_INPUTS);
        let holds = |c: &mcap::records::ChunkIndex| c.message_index_offsets.keys().copied().collect::<BTreeSet<u16>>();
        let flow_chunks: Vec<_> = summary.chunk_indexes.iter().filter(|c| holds(c).contains(&flow)).collect();
        assert!(flow_chunks.len() >= 5, "a chunk of flow inputs a second: {}", flow_chunks.len());
        assert!(flow_chunks.iter().all(|c| holds(c) == [flow].into()), "flow inputs alone in their chunks");

        // By topic: the state's chunks hold no flow inputs, and the flow
        // inputs' chunks give back every call, in order.
        let state = chunks_of_topics(&summary, &[topics::STATE], 0, u64::MAX);
        assert!(!state.is_empty() && state.iter().all(|c| !holds(c).contains(&flow)));
        // (The chunk of the schemas and channels, closed by the first
        // metadata record, holds no message and so has no message index:
        // it may hold anything, and is read too.)
        let chunks = chunks_of_topics(&summary, &[topics::FLOW_INPUTS], 0, u64::MAX);
        let indexed: Vec<_> = chunks.iter().copied().filter(|c| !c.message_index_offsets.is_empty()).collect();
        assert_eq!(indexed, flow_chunks);
        let mut read = Vec::new();
        for chunk in chunks {
            let at = chunk.chunk_start_offset as usize;
            let record = &bytes[at..at + chunk.chunk_length as usize];
            for m in chunk_messages(&summary, chunk, record).unwrap() {
                assert_eq!(m.channel.message_encoding, "protobuf");
                read.extend(packed::decode("protobuf", &m.data).unwrap().unpack().unwrap().inputs);
            }
        }
        assert_eq!(read, written);
    }
}
