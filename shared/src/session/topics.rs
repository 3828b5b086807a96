//! The channels of a session file (MCAP): their topics, message types and
//! schemas ([`channels`]), one place for the recorder
//! (`server/src/record`) that writes them and the readers (replay, the
//! browser's player, `tandem sessions`) that read them.
//!
//! Log times are Unix epoch nanoseconds (older sessions counted from 0).
//! The session clock's zero is the log time of [`CONFIG`], the earliest in
//! the file: readers work in session time, [`session_ns`], which reads
//! both kinds the same.
//!
//! Replay reads [`CONFIG`], [`STATE`], [`EVENTS`], [`THRESHOLDS`],
//! [`FLOW_INPUTS`] and [`SAFETY`]; the others split a frame into its inputs
//! and outputs for other tools (Foxglove, the Python `mcap` reader).
//!
//! Beside these, the recorder writes Foxglove's own channels
//! (`/foxglove/scene`, `/foxglove/tf`, `/foxglove/log`: Foxglove's message
//! types in protobuf, `server/src/foxglove_view.rs`), which no Tandem
//! reader reads: they are derived from the channels here.

use nalgebra::Point3;
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::flow::calls::packed;
use crate::flow::itvt::{Event, Snapshot};
use crate::flow::thresholds::Thresholds;
use crate::protocol::study::{Note, StudyMessage};
use crate::protocol::trial::TrialMark;
use crate::protocol::{DetectionReport, ForceSample, StateFrame, ThresholdsMessage, Trees, WorkcellLayout};
use crate::robot::controller::System;
use crate::robot::streams::SafetyEvent;
use crate::robot::workcell::Workcell;
use crate::session::index::{Action, SessionPart};

/// The session's configuration: workcell, layout, trees, thresholds.
pub const CONFIG: &str = "/tandem/config";
/// Every state frame, as the websocket sends it.
pub const STATE: &str = "/tandem/state";
/// The flow's events.
pub const EVENTS: &str = "/tandem/events";
/// Every threshold change.
pub const THRESHOLDS: &str = "/tandem/thresholds";
/// The flow's call log, in protobuf ([`crate::flow::calls::PackedCalls`];
/// older sessions: JSON [`crate::flow::calls::FlowInputs`]).
pub const FLOW_INPUTS: &str = "/tandem/flow_inputs";
/// Every safety message (freshness, holds, faults).
pub const SAFETY: &str = "/tandem/safety";
/// Each camera's raw wrist detections, at their capture stamps.
pub const DETECTIONS: &str = "/tandem/camera/detections";
/// The fused wrist, when the track is fresh.
pub const WRIST: &str = "/tandem/wrist";
/// The arm's measured joint positions and velocities.
pub const JOINT_STATES: &str = "/tandem/joint_states";
/// The force at the tool, every 500 Hz sample: a frame's samples in one
/// message ([`Wrench`]; older sessions: a message per sample).
pub const WRENCH: &str = "/tandem/wrench";
/// The tool point.
pub const END_EFFECTOR: &str = "/tandem/end_effector";
/// Whether the arm is stopped (e-stop, hold or fault).
pub const ROBOT_STATUS: &str = "/tandem/robot_status";
/// The flow's state per frame: tree, mode, posteriors, timers and queue.
pub const INTENTIONS: &str = "/tandem/intentions";
/// Who did what: every e-stop, resume, reset and simulation control,
/// with the sender's role and address (threshold changes carry theirs in
/// [`THRESHOLDS`]).
pub const ACTIONS: &str = "/tandem/actions";
/// Which participant, condition and trial the session belongs to, each
/// time an operator sets it ([`crate::protocol::study::StudyMessage`]).
pub const STUDY: &str = "/tandem/study";
/// Each trial's start, end (with its outcome) and failure marks
/// ([`crate::protocol::trial::TrialMark`]).
pub const TRIALS: &str = "/tandem/trials";
/// The researchers' timestamped notes ([`crate::protocol::study::Note`]),
/// logged at the moment each is about.
pub const NOTES: &str = "/tandem/notes";

/// A log time as session time (ns): `log_time_ns` less the session's
/// `origin_ns`, its earliest log time (the [`CONFIG`] message's). A log
/// time before the origin is the origin.
pub fn session_ns(log_time_ns: u64, origin_ns: u64) -> u64 {
    log_time_ns.saturating_sub(origin_ns)
}

/// [`session_ns`] in seconds.
pub fn session_s(log_time_ns: u64, origin_ns: u64) -> f64 {
    session_ns(log_time_ns, origin_ns) as f64 / 1e9
}

/// `/tandem/config`: what the session ran with, its first message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SessionConfig {
    /// The Tandem version that recorded it.
    pub version: String,
    /// Recorded on the simulated workcell (else a real robot, or a bag).
    pub simulated: bool,
    /// A real robot's ROS 2 setup: distribution, topics, whether Tandem
    /// commanded the arm; `null` in simulation.
    #[serde(default)]
    pub ros: Option<serde_json::Value>,
    /// The system at the start of this file (state frames say when it
    /// changes: [`StateFrame::system`]).
    pub system: System,
    /// The simulated workcell's seed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// The rosbag2 file an imported session was made from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub imported_from: Option<String>,
    pub workcell: Workcell,
    pub layout: WorkcellLayout,
    pub trees: Trees,
    /// The thresholds at the start (changes: [`THRESHOLDS`]).
    pub thresholds: Thresholds,
    /// A later part of a session that rolled over: where it lies in the
    /// session. Here as well as in the part's index, so that a part cut
    /// short (no index) keeps its place, which a repair carries over.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub part: Option<SessionPart>,
}

/// `/tandem/wrist` and `/tandem/end_effector`: a point at a sample time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TimedPoint {
    /// Sample time within the trial (s).
    pub t: f64,
    /// In the workcell frame (m).
    #[serde(with = "crate::xyz::point")]
    #[schemars(with = "[f64; 3]")]
    pub position: Point3<f64>,
}

/// `/tandem/joint_states`: the measured joints.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct JointStates {
    /// Sample time within the trial (s).
    pub t: f64,
    /// Base to wrist 3 (rad).
    pub position: [f64; 6],
    /// (rad/s).
    pub velocity: [f64; 6],
}

/// `/tandem/wrench`: the force samples (500 Hz) a frame brought, in order,
/// logged at the first one's time. A message per frame rather than per
/// sample: an MCAP message costs 47 bytes beside its data (its record
/// header and its message index entry, which is never compressed), and at
/// 500 Hz those were a quarter of an hour's file. Foxglove plots them
/// against their own times with an XY plot of
/// `/tandem/wrench.samples[:].t` and `.samples[:].force_n`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Wrench {
    pub samples: Vec<ForceSample>,
}

impl Wrench {
    /// The samples of a `/tandem/wrench` message: a [`Wrench`], or a
    /// session's from before it, one [`ForceSample`] a message.
    pub fn samples_of(data: &[u8]) -> Result<Vec<ForceSample>, serde_json::Error> {
        // The batch first, straight: an untagged enum would buffer every
        // message whole before trying each form.
        match serde_json::from_slice::<Wrench>(data) {
            Ok(wrench) => Ok(wrench.samples),
            Err(batch) => serde_json::from_slice::<ForceSample>(data).map(|one| vec![one]).map_err(|_| batch),
        }
    }
}

/// `/tandem/robot_status`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RobotStatus {
    /// Sample time within the trial (s).
    pub t: f64,
    /// Held: an e-stop, a hold or a fault, until the operator resumes.
    pub estopped: bool,
}

/// One channel of a session file: its topic, its schema's name, encoding
/// and data, and its messages' encoding. Tandem's channels are JSON with a
/// JSON Schema derived from the Rust type the recorder writes (and its doc
/// comments), but for the flow's call log, protobuf with its descriptor
/// ([`crate::flow::calls::packed`]).
#[derive(Debug, Clone)]
pub struct Channel {
    pub topic: &'static str,
    pub schema_name: &'static str,
    /// `jsonschema` or `protobuf`.
    pub schema_encoding: &'static str,
    /// The schema record's data: a JSON Schema, or an encoded protobuf
    /// `FileDescriptorSet`.
    pub schema: Vec<u8>,
    /// `json` or `protobuf`.
    pub message_encoding: &'static str,
}

/// The JSON channel of `topic`, whose messages are `T`s.
fn channel<T: JsonSchema>(topic: &'static str, schema_name: &'static str) -> Channel {
    let mut schema = serde_json::to_value(schemars::schema_for!(T)).unwrap_or_default();
    if let Some(object) = schema.as_object_mut() {
        object.insert("title".into(), schema_name.into());
    }
    let schema = schema.to_string().into_bytes();
    Channel { topic, schema_name, schema_encoding: "jsonschema", schema, message_encoding: "json" }
}

/// Every channel of a session, in the order the recorder registers them:
/// the one table of what a session file holds.
pub fn channels() -> Vec<Channel> {
    vec![
        channel::<SessionConfig>(CONFIG, "tandem.Config"),
        channel::<StateFrame>(STATE, "tandem.State"),
        channel::<Snapshot>(INTENTIONS, "tandem.Intentions"),
        channel::<Event>(EVENTS, "tandem.Event"),
        channel::<SafetyEvent>(SAFETY, "tandem.Safety"),
        Channel {
            topic: FLOW_INPUTS,
            schema_name: packed::SCHEMA_NAME,
            schema_encoding: "protobuf",
            schema: packed::descriptor_set(),
            message_encoding: "protobuf",
        },
        channel::<Action>(ACTIONS, "tandem.Action"),
        channel::<StudyMessage>(STUDY, "tandem.Study"),
        channel::<Note>(NOTES, "tandem.Note"),
        channel::<TrialMark>(TRIALS, "tandem.Trial"),
        channel::<ThresholdsMessage>(THRESHOLDS, "tandem.Thresholds"),
        channel::<DetectionReport>(DETECTIONS, "tandem.Detection"),
        channel::<TimedPoint>(WRIST, "tandem.Wrist"),
        channel::<JointStates>(JOINT_STATES, "tandem.JointStates"),
        channel::<Wrench>(WRENCH, "tandem.Wrench"),
        channel::<TimedPoint>(END_EFFECTOR, "tandem.EndEffector"),
        channel::<RobotStatus>(ROBOT_STATUS, "tandem.RobotStatus"),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A JSON channel's schema, parsed.
    fn json_schema(c: &Channel) -> serde_json::Value {
        assert_eq!((c.schema_encoding, c.message_encoding), ("jsonschema", "json"), "{}", c.topic);
        serde_json::from_slice(&c.schema).unwrap()
    }

    #[test]
    fn every_topic_has_one_channel_with_an_object_schema_named_for_it() {
        let channels = channels();
        let mut topics: Vec<&str> = channels.iter().map(|c| c.topic).collect();
        topics.sort();
        topics.dedup();
        assert_eq!(topics.len(), channels.len(), "one channel per topic");
        assert_eq!(topics.len(), 17);
        for c in channels.iter().filter(|c| c.topic != FLOW_INPUTS) {
            let schema = json_schema(c);
            assert_eq!(schema["title"], c.schema_name, "{}", c.topic);
            assert_eq!(schema["type"], "object", "{}: {schema}", c.topic);
            assert!(schema["$schema"].as_str().is_some_and(|s| s.contains("2020-12")), "{}", c.topic);
        }
        let flow = channels.iter().find(|c| c.topic == FLOW_INPUTS).unwrap();
        assert_eq!(
            (flow.schema_name, flow.schema_encoding, flow.message_encoding),
            ("tandem.FlowInputs", "protobuf", "protobuf")
        );
    }

    #[test]
    fn a_wrench_message_reads_as_its_samples_in_either_form() {
        let samples = vec![ForceSample { t: 0.5, force_n: 3.25 }, ForceSample { t: 0.502, force_n: -0.0 }];
        let batch = serde_json::to_vec(&Wrench { samples: samples.clone() }).unwrap();
        let read = Wrench::samples_of(&batch).unwrap();
        assert_eq!(read, samples);
        assert!(read[1].force_n.is_sign_negative(), "the bits kept");
        assert_eq!(Wrench::samples_of(br#"{"t":0.5,"force_n":3.25}"#).unwrap(), samples[..1]);
        assert!(Wrench::samples_of(br#"{"samples":[{"t":0.5}]}"#).is_err());
        assert!(Wrench::samples_of(br#"{"t":"soon","force_n":1}"#).is_err());
    }

    #[test]
    fn schemas_carry_the_types_fields_and_their_docs() {
        let state = json_schema(&channels()[1]);
        let properties = &state["properties"];
        for field in ["t", "wrist", "joints", "tree", "mode", "posteriors", "forces", "estopped"] {
            assert!(properties.get(field).is_some(), "StateFrame.{field} in {state}");
        }
        let text = state.to_string();
        assert!(text.contains("Sample time (s, the system's clock)"), "doc comments become descriptions");
        // An event is tagged by its kind, each kind with its own fields.
        let event = json_schema(&channels().into_iter().find(|c| c.topic == EVENTS).unwrap()).to_string();
        for kind in ["alignment_started", "cooperation_detected", "contact", "release"] {
            assert!(event.contains(kind), "{kind} in {event}");
        }
    }
}
