//! The channels of a session file (MCAP), one place for the recorder
//! (`server/src/record`) that writes them and the readers (replay, the
//! browser's player, `tandem sessions`) that read them.
//!
//! Replay reads [`CONFIG`], [`STATE`], [`EVENTS`], [`THRESHOLDS`],
//! [`FLOW_INPUTS`] and [`SAFETY`]; the others split a frame into its inputs
//! and outputs for other tools (Foxglove, the Python `mcap` reader).

/// The session's configuration: workcell, layout, trees, thresholds.
pub const CONFIG: &str = "/tandem/config";
/// Every state frame, as the websocket sends it.
pub const STATE: &str = "/tandem/state";
/// The flow's events.
pub const EVENTS: &str = "/tandem/events";
/// Every threshold change.
pub const THRESHOLDS: &str = "/tandem/thresholds";
/// The flow's call log ([`crate::flow::calls::FlowInputs`]).
pub const FLOW_INPUTS: &str = "/tandem/flow_inputs";
/// Every safety message (freshness, holds, faults).
pub const SAFETY: &str = "/tandem/safety";
/// Each camera's raw wrist detections, at their capture stamps.
pub const DETECTIONS: &str = "/tandem/camera/detections";
/// The fused wrist, when the track is fresh.
pub const WRIST: &str = "/tandem/wrist";
/// The arm's measured joint positions and velocities.
pub const JOINT_STATES: &str = "/tandem/joint_states";
/// The force at the tool, every 500 Hz sample.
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
