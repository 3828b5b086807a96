//! The channels of a session file and their JSON Schemas, which Foxglove
//! and the other MCAP readers show the messages by. The topic names are
//! [`tandem_shared::session::topics`]; the messages are the shared types
//! that the writer serialises, so each schema says what those carry.

use serde_json::{Value, json};
use tandem_shared::robot::streams::Stream;
use tandem_shared::session::topics;

/// One channel: topic, schema name, JSON Schema.
pub type Channel = (&'static str, &'static str, Value);

/// The channels of a session, in the order they are registered.
pub fn channels() -> Vec<Channel> {
    [config(), outputs(), inputs()].concat()
}

/// `{ "type": "object" }` with these properties, titled by its schema name.
fn channel(topic: &'static str, name: &'static str, properties: Value) -> Channel {
    let schema = json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": name,
        "type": "object",
        "properties": properties,
    });
    (topic, name, schema)
}

/// A sample time within the trial.
fn t() -> Value {
    json!({ "type": "number", "description": "sample time within the trial (s)" })
}

/// `n` numbers in an array (a point is 3, a joint vector 6).
fn numbers(n: usize) -> Value {
    json!({ "type": "array", "items": { "type": "number" }, "minItems": n, "maxItems": n })
}

fn config() -> Vec<Channel> {
    let object = json!({ "type": "object" });
    vec![channel(
        topics::CONFIG,
        "tandem.Config",
        json!({
            "workcell": object, "trees": object, "thresholds": object,
            "seed": { "type": "integer" }, "system": { "type": "string" }, "version": { "type": "string" },
        }),
    )]
}

/// What the flow made of the inputs: whole frames, intentions, events,
/// safety messages, the call log and threshold changes.
fn outputs() -> Vec<Channel> {
    let stream = json!({
        "type": "string",
        "enum": Stream::ALL.map(|s| s.as_str()),
        "description": "what holds the robot: an input stream, the robot's state, or Tandem's own",
    });
    let calls = json!({
        "type": "array",
        "description": "calls into the decision flow, in order: start, force, track, pop_task, thresholds",
        "items": { "type": "object", "properties": { "call": { "type": "string" } }, "required": ["call"] },
    });
    vec![
        channel(
            topics::STATE,
            "tandem.State",
            json!({
                "t": t(), "wrist": { "type": ["array", "null"] }, "tree": { "type": "string" },
                "mode": { "type": "string" }, "posteriors": { "type": "object" }, "timers": { "type": "object" },
                "queue": { "type": "array" }, "forces": { "type": "array" }, "estopped": { "type": "boolean" },
            }),
        ),
        channel(
            topics::INTENTIONS,
            "tandem.Intentions",
            json!({
                "t": t(), "tree": { "type": "string" }, "mode": { "type": "string" },
                "posteriors": { "type": "object" }, "timers": { "type": "object" }, "queue": { "type": "array" },
            }),
        ),
        channel(topics::EVENTS, "tandem.Event", json!({ "t": t(), "event": { "type": "string" } })),
        channel(
            topics::SAFETY,
            "tandem.Safety",
            json!({
                "t": t(),
                "stream": stream,
                "fresh": { "type": "boolean", "description": "false: this holds the robot now; true: it has cleared" },
                "silent_s": { "type": "number", "description": "time since the stream's last message (s)" },
                "detail": { "type": "string", "description": "what is wrong, for a cause that is not a silence" },
            }),
        ),
        channel(
            topics::FLOW_INPUTS,
            "tandem.FlowInputs",
            json!({
                "trial_start_s": { "type": "number", "description": "session time at the start of the trial (s)" },
                "inputs": calls,
            }),
        ),
        channel(
            topics::ACTIONS,
            "tandem.Action",
            json!({
                "t": t(), "command": { "type": "string", "description": "estop, resume, reset_trial, sim_control" },
                "by": { "type": "string", "description": "role@address of the client that sent it" },
            }),
        ),
        channel(
            topics::THRESHOLDS,
            "tandem.Thresholds",
            json!({ "thresholds": { "type": "object" }, "changed_by": { "type": "string" }, "t": t() }),
        ),
    ]
}

/// What the cell measured: detections, the fused wrist, joints, force, tool
/// and robot status.
fn inputs() -> Vec<Channel> {
    let force = json!({ "type": "number", "description": "force magnitude at the tool (N), 500 Hz" });
    vec![
        channel(
            topics::DETECTIONS,
            "tandem.Detection",
            json!({ "camera": { "type": "string" }, "stamp": t(), "position": numbers(3) }),
        ),
        channel(topics::WRIST, "tandem.Wrist", json!({ "t": t(), "position": numbers(3) })),
        channel(
            topics::JOINT_STATES,
            "tandem.JointStates",
            json!({ "t": t(), "position": numbers(6), "velocity": numbers(6) }),
        ),
        channel(topics::WRENCH, "tandem.Wrench", json!({ "t": t(), "force_n": force })),
        channel(topics::END_EFFECTOR, "tandem.EndEffector", json!({ "t": t(), "position": numbers(3) })),
        channel(topics::ROBOT_STATUS, "tandem.RobotStatus", json!({ "t": t(), "estopped": { "type": "boolean" } })),
    ]
}
