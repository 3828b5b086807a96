//! The call log of the decision flow: every call a cell makes into its
//! [`Itvt`](crate::flow::itvt::Itvt), in order, with its time. A recording keeps it
//! (`/tandem/flow_inputs`), and what-if replay ([`crate::session::replay`])
//! feeds the same calls to a new flow.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::flow::itvt::ItvtConfig;
use crate::flow::thresholds::Thresholds;

/// One call of the live loop into the ITVT flow.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "call", rename_all = "snake_case")]
pub enum FlowInput {
    /// A trial starts: a new flow with this configuration.
    Start { config: ItvtConfig },
    /// [`Itvt::observe_force`](crate::flow::itvt::Itvt::observe_force).
    Force { t: f64, force_n: f64 },
    /// [`Itvt::track`](crate::flow::itvt::Itvt::track).
    Track {
        t: f64,
        #[serde(with = "crate::xyz::point")]
        #[schemars(with = "[f64; 3]")]
        wrist: Point3<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none", with = "crate::xyz::option_point")]
        #[schemars(with = "Option<[f64; 3]>")]
        end_effector: Option<Point3<f64>>,
    },
    /// [`Itvt::pop_task`](crate::flow::itvt::Itvt::pop_task): the controller took the next queued push.
    PopTask { t: f64 },
    /// [`Itvt::set_thresholds`](crate::flow::itvt::Itvt::set_thresholds).
    Thresholds { t: f64, thresholds: Thresholds },
}

impl FlowInput {
    /// The sample time of the call (0 for a trial's start).
    pub fn t(&self) -> f64 {
        match self {
            FlowInput::Start { .. } => 0.0,
            FlowInput::Force { t, .. }
            | FlowInput::Track { t, .. }
            | FlowInput::PopTask { t }
            | FlowInput::Thresholds { t, .. } => *t,
        }
    }
}

/// One recorded batch of calls: the `/tandem/flow_inputs` message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FlowInputs {
    /// Session time at the start of the batch's trial (s): a call's session
    /// time is this plus its `t`.
    pub trial_start_s: f64,
    pub inputs: Vec<FlowInput>,
}
