//! The channels of a session file (MCAP), one place for the recorder
//! (`server/src/record`) that writes them and the readers (replay, the
//! browser's player, `tandem sessions`) that read them.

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
