//! What the control loop steps: the [`Plant`] trait, which the simulated
//! workcell (`sim_plant`) and the real one over ROS 2 (`crate::ros::plant`)
//! implement.

use std::sync::Arc;

use tandem_shared::Thresholds;
use tandem_shared::flow::calls::FlowInput;
use tandem_shared::flow::itvt::Event;
use tandem_shared::protocol::{ProtocolError, StateFrame};
use tandem_shared::robot::controller::System;
use tandem_shared::robot::streams::SafetyEvent;

/// What the control loop steps: the simulated workcell ([`SimPlant`](super::SimPlant)), or
/// a real one over ROS 2 (`ros::plant`). Every method runs on the control
/// thread, once per period at most, and must not block.
pub trait Plant: Send {
    /// True for the simulated workcell: time is simulated (pause, step and
    /// speed apply), and a trial ends when the simulated human is done.
    fn simulated(&self) -> bool;
    /// One control period; the flow's events of it.
    fn step(&mut self) -> Vec<Event>;
    /// The session time of the next step (s).
    fn t(&self) -> f64;
    /// True once the trial is over (the loop then starts the next).
    fn trial_over(&self) -> bool {
        false
    }
    /// Starts trial `index`, from the start (a reset, or the next trial).
    /// The hold (e-stop) stays as it was.
    fn start_trial(&mut self, index: u64) -> anyhow::Result<()>;
    /// The study's participant of the trials from the next start on, if
    /// one is set: the simulated cell's human becomes that person
    /// (`tandem_shared::sim::participant`); a real cell has its person.
    fn set_participant(&mut self, _participant: Option<&str>) {}
    /// Holds the robot, or releases it (which a plant may refuse).
    fn set_estop(&mut self, estopped: bool) -> Result<(), ProtocolError>;
    /// Whether the robot is held now (an e-stop, or any cause a real cell holds for).
    fn held(&self) -> bool;
    /// The system in force.
    fn system(&self) -> System;
    /// Switches the system, from a new start of the current trial (its flow
    /// and controller afresh; in simulation, the world). The loop allows it
    /// only while held.
    fn set_system(&mut self, system: System) -> Result<(), ProtocolError>;
    fn thresholds(&self) -> Thresholds;
    /// Replaces the thresholds from the next tracking step, in this trial
    /// and the next ones.
    fn set_thresholds(&mut self, thresholds: Thresholds) -> Result<(), ProtocolError>;
    /// The calls into the decision flow since the last take.
    fn take_flow_inputs(&mut self) -> Vec<FlowInput>;
    /// After a fault (a step panicked, so the plant's model may be broken):
    /// hold the robot without stepping anything. Called every period from
    /// then on.
    fn fail_safe(&mut self);
    /// Test builds: make the ROS 2 node's thread fail.
    #[cfg(feature = "fault-injection")]
    fn inject_node_failure(&mut self) -> Result<(), ProtocolError> {
        Err(ProtocolError::new(tandem_shared::protocol::ErrorCode::Unavailable, "this plant has no ROS 2 node"))
    }
    /// Changes in the inputs' freshness since the last take.
    fn take_safety_events(&mut self) -> Vec<SafetyEvent> {
        Vec::new()
    }
    /// The protocol's view now (`seq` and `created_us` are the loop's).
    fn frame(&mut self) -> StateFrame;
    /// Called with each published frame.
    fn published(&mut self, _frame: &Arc<StateFrame>) {}
}

/// A fault that holds the robot for good (a control step panicked, the ROS
/// 2 node failed): what went wrong, and when (µs since the Unix epoch, so
/// that `/api/health` can say since when, on the clock the logs use).
#[derive(Clone, Debug, PartialEq)]
pub struct Failure {
    pub reason: String,
    pub at_unix_us: u64,
}

impl Failure {
    /// A failure now.
    pub fn now(reason: String) -> Self {
        Failure { reason, at_unix_us: unix_now_us() }
    }
}

impl std::fmt::Display for Failure {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.reason)
    }
}

/// Microseconds since the Unix epoch: a frame's creation time, which
/// clients compare with their own clock.
pub fn unix_now_us() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64)
}
