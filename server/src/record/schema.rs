//! The channels of a session file and their JSON Schemas, which Foxglove
//! and the other MCAP readers show the messages by.

use serde_json::{Value, json};
use tandem_shared::session::topics;

/// The channels of a session: topic → (schema name, JSON Schema).
pub fn channels() -> Vec<(&'static str, &'static str, Value)> {
    let xyz = json!({ "type": "array", "items": { "type": "number" }, "minItems": 3, "maxItems": 3 });
    let six = json!({ "type": "array", "items": { "type": "number" }, "minItems": 6, "maxItems": 6 });
    let t = json!({ "type": "number", "description": "sample time within the trial (s)" });
    let object = |title: &str, properties: Value| json!({ "$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object", "properties": properties });
    vec![
        (
            topics::CONFIG,
            "tandem.Config",
            object(
                "tandem.Config",
                json!({
            "workcell": { "type": "object" }, "trees": { "type": "object" }, "thresholds": { "type": "object" },
            "seed": { "type": "integer" }, "system": { "type": "string" }, "version": { "type": "string" } }),
            ),
        ),
        (
            topics::STATE,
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
        (topics::EVENTS, "tandem.Event", object("tandem.Event", json!({ "t": t, "event": { "type": "string" } }))),
        (
            topics::SAFETY,
            "tandem.Safety",
            object(
                "tandem.Safety",
                json!({
            "t": t,
            "stream": {
                "type": "string",
                "enum": tandem_shared::robot::streams::Stream::ALL.map(|s| s.as_str()),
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
            topics::THRESHOLDS,
            "tandem.Thresholds",
            object(
                "tandem.Thresholds",
                json!({
            "thresholds": { "type": "object" }, "changed_by": { "type": "string" }, "t": t }),
            ),
        ),
    ]
}
