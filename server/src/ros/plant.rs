//! The real workcell as the control loop's [`Plant`]: each 2 ms period
//! takes what the ROS 2 node decoded, steps the pure [`RealCell`] at the
//! real time since the start, and hands the node the command (and, at
//! 30 Hz, the frame) to publish. Nothing here waits: both directions are
//! lock-free queues ([`Bridge`]).
//!
//! The hold: the cell starts held and holds on every cause it knows (a
//! stale stream, the driver's state, the controller check, a failed node);
//! the operator's e-stop holds it too. `resume` releases it only while
//! nothing holds, and the refusal names the cause. While held, the command
//! published is the measured position (position interface) or zero
//! (velocity interface). A driver that stops hearing commands does *not*
//! stop the robot (ros2_controllers' forward controllers apply the last
//! command forever), which is why position streaming is the default and
//! why the node thread holds the arm itself when commands stop
//! ([`super::bridge::COMMAND_WATCHDOG`]).

use std::sync::Arc;
use std::time::Instant;

use tandem_shared::Thresholds;
use tandem_shared::flow::calls::FlowInput;
use tandem_shared::flow::itvt::Event;
use tandem_shared::protocol::{DetectionReport, ErrorCode, ForceSample, PlantFrame, ProtocolError, StateFrame};
use tandem_shared::robot::controller::System;
use tandem_shared::robot::real_cell::{CommandInterface, RealCell};
use tandem_shared::robot::streams::{HoldCause, Input, SafetyEvent};
use tandem_shared::robot::workcell::Workcell;

use super::bridge::{Bridge, Outgoing};
use crate::live::Plant;
use crate::rtlog::{self, Level};

/// A UR5e and its cameras over ROS 2.
pub struct RosPlant {
    cell: RealCell,
    system: System,
    /// The thresholds in force, kept here for a system without a flow.
    thresholds: Thresholds,
    bridge: Bridge,
    start: Instant,
    /// False with `--no-control`: nothing is published on the command topic.
    control: bool,
    camera_names: Vec<String>,
    /// Force samples since the last frame.
    forces: Vec<ForceSample>,
    /// The stamp of the newest wrench not yet reacted to.
    unanswered_wrench_ns: Option<i64>,
}

impl RosPlant {
    /// `start` must be the instant the bridge counts arrivals from.
    /// `control` is the command interface, `None` with `--no-control`.
    pub fn new(
        workcell: &Workcell,
        thresholds: Thresholds,
        system: System,
        bridge: Bridge,
        start: Instant,
        control: Option<CommandInterface>,
    ) -> anyhow::Result<Self> {
        let regions = workcell.in_base_frame().region;
        let interface = control.unwrap_or_default();
        let mut cell = RealCell::new(workcell, system.flow_config(regions.clone(), thresholds), interface)?;
        if control.is_some() {
            cell.check_controller();
        }
        Ok(RosPlant {
            cell,
            system,
            thresholds,
            bridge,
            start,
            control: control.is_some(),
            camera_names: workcell.camera.iter().map(|c| c.name.clone()).collect(),
            forces: Vec::new(),
            unanswered_wrench_ns: None,
        })
    }

    fn take_inputs(&mut self) {
        if let Some(failure) = self.bridge.failure()
            && !self.cell.holding().any(|(stream, _)| stream == HoldCause::RosNode)
        {
            self.cell.fault(HoldCause::RosNode, failure.reason.clone());
        }
        while let Some(received) = self.bridge.pop() {
            if let Input::Wrench { arrival, force, .. } = received.input {
                self.forces.push(ForceSample { t: arrival, force_n: force.norm() });
            }
            if received.wrench_stamp_ns.is_some() {
                self.unanswered_wrench_ns = received.wrench_stamp_ns;
            }
            self.cell.push(received.input);
        }
    }
}

impl Plant for RosPlant {
    fn simulated(&self) -> bool {
        false
    }

    fn step(&mut self) -> Vec<Event> {
        self.take_inputs();
        let events = self.cell.step(self.start.elapsed().as_secs_f64());
        if self.control
            && let Some(command) = self.cell.command()
        {
            self.bridge.send(Outgoing::Command { command, wrench_stamp_ns: self.unanswered_wrench_ns.take() });
        }
        events
    }

    fn t(&self) -> f64 {
        self.cell.t()
    }

    fn start_trial(&mut self, _index: u64) -> anyhow::Result<()> {
        Ok(self.cell.restart_flow()?)
    }

    fn set_estop(&mut self, estopped: bool) -> Result<(), ProtocolError> {
        if estopped {
            self.cell.hold();
            if self.control {
                // At once, not at the next period.
                self.bridge.send(Outgoing::Hold);
            }
            return Ok(());
        }
        self.cell.resume().map_err(|e| ProtocolError::new(ErrorCode::Unavailable, e.to_string()))
    }

    fn fail_safe(&mut self) {
        if self.control {
            self.bridge.send(Outgoing::Hold);
        }
    }

    #[cfg(feature = "fault-injection")]
    fn inject_node_failure(&mut self) -> Result<(), ProtocolError> {
        self.bridge.inject_failure();
        Ok(())
    }

    fn held(&self) -> bool {
        self.cell.held()
    }

    fn system(&self) -> System {
        self.system
    }

    fn set_system(&mut self, system: System) -> Result<(), ProtocolError> {
        let config = system.flow_config(self.cell.regions().to_vec(), self.thresholds);
        self.cell.switch_flow(config).map_err(|e| ProtocolError::new(ErrorCode::Internal, e.to_string()))?;
        self.system = system;
        Ok(())
    }

    fn thresholds(&self) -> Thresholds {
        self.thresholds
    }

    fn set_thresholds(&mut self, thresholds: Thresholds) -> Result<(), ProtocolError> {
        self.cell.set_thresholds(thresholds)?;
        self.thresholds = thresholds;
        Ok(())
    }

    fn take_flow_inputs(&mut self) -> Vec<FlowInput> {
        self.cell.take_flow_inputs()
    }

    fn take_safety_events(&mut self) -> Vec<SafetyEvent> {
        let events = self.cell.take_safety_events();
        for event in &events {
            // Through the lock-free log: this is the control thread.
            let level = if event.fresh { Level::Info } else { Level::Warn };
            rtlog::log(level, event.describe());
        }
        events
    }

    fn frame(&mut self) -> StateFrame {
        let cell = &mut self.cell;
        let detections =
            cell.take_detections().iter().map(|d| DetectionReport::new(&self.camera_names[d.camera], d)).collect();
        let plant = PlantFrame {
            t: cell.t(),
            wrist: cell.fused_wrist(),
            detections,
            end_effector: cell.tool(),
            joints: cell.joints().copied(),
            velocities: *cell.measured_velocities(),
            forces: std::mem::take(&mut self.forces),
            estopped: cell.held(),
            stale: cell.stale_streams().collect(),
            truth: None,
            system: self.system,
        };
        StateFrame::assemble(cell.itvt(), plant)
    }

    fn published(&mut self, frame: &Arc<StateFrame>) {
        self.bridge.send(Outgoing::Frame(frame.clone()));
    }
}
