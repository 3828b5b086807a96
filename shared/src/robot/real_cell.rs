//! The real workcell: measured joints, wrench and camera points in, joint
//! commands out, through the same [`CellCore`] (fusion, ITVT flow,
//! controller, velocity limit) as the simulated [`World`], behind input
//! freshness, the robot's own state and holds. The server's ROS 2 bridge
//! feeds it; it stays pure (time is an input), so a recorded ROS session
//! replays and re-runs like a simulated one.
//!
//! Data flow of one [`RealCell::step`] (one 2 ms control period):
//!
//! ```text
//! inputs since the last step ─▶ freshness ─▶ (30 Hz) fusion ─▶ ITVT ─▶ controller ─▶ limit × speed scaling ─▶ command
//!                                   └─ stale: hold (zero command) and a SafetyEvent
//! ```
//!
//! Conventions:
//! - **Freshness.** A stream is stale when nothing arrived for its limit:
//!   joint states and wrench 100 ms, the fused wrist 300 ms (counted from
//!   the newest camera point). A stale stream holds the robot (zero
//!   command) and raises a [`SafetyEvent`]; its return raises another, but
//!   the hold stays until the operator resumes ([`RealCell::resume`]), which
//!   is refused while any stream is stale. The cell starts held, every
//!   stream stale: a robot moves only after data and an operator's resume.
//! - **Time.** Inputs carry their arrival time (for freshness). The flow
//!   sees them at the step that takes them: force samples and tracking
//!   steps at that step's time, so the flow's calls are in time order
//!   whatever the network did. Camera points keep their capture stamp for
//!   the fusion filter, which re-runs late ones in capture order.
//! - **Wrench frame.** A wrench in a base frame (`base_link`, `base`) is
//!   used as it is; any other frame is the tool flange's (the UR driver's
//!   `tool0`), rotated into the base frame by the measured pose.
//! - **Speed scaling** is the driver's, as a fraction (0-1): it scales the
//!   velocity limit, so it scales every command and the limit still holds.
//!   It is a required stream like the others (limit 500 ms; the driver's
//!   broadcaster publishes at 100 Hz): no resume before it has been heard.
//! - **The robot's own state.** The driver's `robot_program_running`,
//!   robot mode and safety mode hold the robot unless the External Control
//!   program runs, the robot mode is RUNNING and the safety mode is NORMAL
//!   or REDUCED. Never heard counts as not. When such a cause clears, the
//!   hold stays until an operator resumes (driver issue #1084: a robot must
//!   not rush back after a protective stop). So does a failed controller
//!   check and a fault of Tandem's own ([`RealCell::fault`]), which never
//!   clears.
//! - **Position streaming** ([`CommandInterface::Position`], the default).
//!   The control law is the paper's: joint velocities after the velocity
//!   limit. What goes to the arm is a joint position target, the commanded
//!   velocity integrated over each period, so that an arm whose commands
//!   stop holds its last target instead of moving on at its last velocity
//!   (ros2_controllers' ForwardCommandController has no timeout). Where a
//!   hold holds the arm, and why it keeps its anchor: [`crate::robot::hold`].
//!   A resume starts from the
//!   measured position (from where the arm is, never from where it was).
//!   The target never leads the measured position by more than the limit
//!   allows in two periods ([`TARGET_LEAD_PERIODS`]), and stays inside the
//!   joint limits.
//! - **Inputs are checked** ([`Input::check`]): non-finite values, joint
//!   positions outside the limits, joint speeds the arm cannot reach and
//!   forces beyond the sensor's range are dropped, so a stream with only
//!   bad data goes stale and holds the robot.
//!
//! [`World`]: crate::sim::world::World

use std::sync::Arc;

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::flow::calls::FlowInput;
use crate::flow::cell::Region;
use crate::flow::itvt::{ConfigError, Event, Itvt, ItvtConfig};
use crate::flow::thresholds::{FieldError, Thresholds};
use crate::robot::core::{CONTROL_PERIOD_S, CellCore, RobotState, WristGate};
use crate::robot::fusion::Detection;
use crate::robot::hold::{Rest, hold_anchor, hold_target};
use crate::robot::streams::{
    CONTROLLER_CHECK_STALE_S, HoldCause, HoldReason, Input, ROBOT_MODE_RUNNING, SAFETY_MODES_THAT_MOVE, SafetyEvent,
};
use crate::robot::ur5e::{JOINT_LIMITS_RAD, Joints};
use crate::robot::workcell::{Workcell, WorkcellError};

/// How far the position target may lead the measured position, in control
/// periods at the velocity limit in force.
pub const TARGET_LEAD_PERIODS: f64 = 2.0;

/// How Tandem's commands reach the arm (`[ros] command_interface`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, strum::IntoStaticStr, strum::VariantArray,
)]
#[serde(rename_all = "lowercase")]
#[strum(serialize_all = "lowercase")]
pub enum CommandInterface {
    /// Joint position targets (the driver's `forward_position_controller`):
    /// a lost command stream leaves the arm at its last target.
    #[default]
    Position,
    /// Joint velocities (`forward_velocity_controller`): a lost command
    /// stream leaves the arm moving at its last velocity. Only on request.
    Velocity,
}

impl CommandInterface {
    /// The serde tag.
    pub fn as_str(self) -> &'static str {
        self.into()
    }
}

/// One period's command to the arm, in Tandem's joint order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum JointCommand {
    /// A joint position target (rad).
    Position(Joints),
    /// Joint velocities (rad/s).
    Velocity(Joints),
}

/// Why a resume was refused: the first cause that holds the robot.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot resume: {reason}")]
pub struct ResumeError {
    pub stream: HoldCause,
    pub reason: String,
}

/// Whether the cell checks the command controller, and what the last
/// check found.
#[derive(Debug, Clone, PartialEq)]
enum ControllerCheck {
    /// Nothing is commanded, so nothing is checked.
    Off,
    /// Checked from now on; no answer yet.
    Awaited,
    /// The last answer: when it arrived, and what was wrong (`None`: the
    /// controller is active and hears Tandem).
    Answered { at: f64, problem: Option<Arc<str>> },
}

/// Why a real cell could not be built (or its flow restarted).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RealCellError {
    #[error("the workcell: {0}")]
    Workcell(#[from] WorkcellError),
    #[error("the flow: {0}")]
    Flow(#[from] ConfigError),
}

/// The real workcell's decision and control core.
#[derive(Debug, Clone)]
pub struct RealCell {
    core: CellCore,
    interface: CommandInterface,
    t: f64,
    q: Option<Joints>,
    qd: Joints,
    force: Vector3<f64>,
    speed_scaling: f64,
    /// The last arrival of each of the robot's own streams, by
    /// [`HoldCause::index`]; the wrist's is the core's
    /// [`CellCore::newest_detection`], one clock for its gate and its hold.
    last_arrival: [Option<f64>; HoldCause::COUNT],
    program_running: Option<bool>,
    robot_mode: Option<i8>,
    safety_mode: Option<u8>,
    controller_check: ControllerCheck,
    /// What holds the robot now, per cause ([`HoldCause::index`]).
    causes: [Option<HoldReason>; HoldCause::COUNT],
    /// The first step reports every cause that holds.
    started: bool,
    held: bool,
    detections: Vec<Detection>,
    /// The controller's output of the last step, zero while held (rad/s).
    velocity: Joints,
    /// The position target (rad), once the joints are known.
    target: Option<Joints>,
    /// Whether the measured arm is at rest (a hold re-anchors only then).
    rest: Rest,
    safety: Vec<SafetyEvent>,
}

impl RealCell {
    /// A cell at time 0, held, with no data yet, that commands through
    /// `interface`. Call [`RealCell::check_controller`] when it commands a
    /// controller.
    /// `config` is the flow's (`None` for the Cooperation baseline:
    /// [`System::flow_config`](crate::robot::controller::System::flow_config)).
    pub fn new(
        cell: &Workcell,
        config: Option<ItvtConfig>,
        interface: CommandInterface,
    ) -> Result<Self, RealCellError> {
        cell.validate()?;
        let cell = cell.in_base_frame();
        let mut core = CellCore::new(&cell, config, WristGate::NewestDetection)?;
        core.log_calls();
        let mut real = RealCell {
            core,
            interface,
            t: 0.0,
            q: None,
            qd: Joints::zeros(),
            force: Vector3::zeros(),
            speed_scaling: 1.0,
            last_arrival: [None; HoldCause::COUNT],
            program_running: None,
            robot_mode: None,
            safety_mode: None,
            controller_check: ControllerCheck::Off,
            causes: Default::default(),
            started: false,
            held: true,
            detections: Vec::new(),
            velocity: Joints::zeros(),
            target: None,
            rest: Rest::default(),
            safety: Vec::new(),
        };
        // Every cause starts as it is without data: the first step reports
        // those that still hold, and those that data cleared before it.
        for &cause in HoldCause::ALL {
            real.causes[cause.index()] = real.problem(cause);
        }
        Ok(real)
    }

    /// Takes one message. It counts from the next step. An input that
    /// fails [`Input::check`] is dropped (the cell trusts no caller).
    pub fn push(&mut self, input: Input) {
        if input.check().is_err() {
            return;
        }
        let arrival = input.arrival();
        let fresh = |cell: &mut Self, stream: HoldCause| cell.last_arrival[stream.index()] = Some(arrival);
        match input {
            Input::Joints { q, qd, .. } => {
                self.q = Some(q);
                self.qd = qd;
                self.rest.measured(arrival, &q);
                fresh(self, HoldCause::JointStates);
            }
            Input::Wrench { force, in_base_frame, .. } => {
                self.force = if in_base_frame { force } else { self.flange_to_base(force) };
                fresh(self, HoldCause::Wrench);
                self.observe_force();
            }
            Input::SpeedScaling { fraction, .. } => {
                self.speed_scaling = fraction.clamp(0.0, 1.0);
                fresh(self, HoldCause::SpeedScaling);
            }
            Input::Wrist { detection, .. } => {
                self.detections.push(detection);
                self.core.add_detection(detection, arrival);
            }
            Input::ProgramRunning { running, .. } => self.program_running = Some(running),
            Input::RobotMode { mode, .. } => self.robot_mode = Some(mode),
            Input::SafetyMode { mode, .. } => self.safety_mode = Some(mode),
            Input::Controller { problem, .. } => {
                if self.controller_check != ControllerCheck::Off {
                    self.controller_check = ControllerCheck::Answered { at: arrival, problem: problem.map(Arc::from) };
                }
            }
        }
    }

    /// From now on the robot moves only while a controller check younger
    /// than [`CONTROLLER_CHECK_STALE_S`] found nothing wrong.
    pub fn check_controller(&mut self) {
        if self.controller_check == ControllerCheck::Off {
            self.controller_check = ControllerCheck::Awaited;
        }
    }

    /// One control period at session time `t` (s, not earlier than the last
    /// step's): freshness, the 30 Hz tracking tick, the controller. Returns
    /// the flow's events of this period; the command is [`RealCell::command`].
    pub fn step(&mut self, t: f64) -> Vec<Event> {
        self.t = t.max(self.t);
        self.check_causes();
        if self.core.tick_due(self.t) {
            self.track();
        }
        self.dispatch_events();
        self.control();
        self.core.take_events()
    }

    /// The command of the last step, by the cell's interface: the position
    /// target (the measured position while held), or the joint velocities
    /// (zero while held). `None` for positions before the first joint
    /// state: nothing to hold to yet.
    pub fn command(&self) -> Option<JointCommand> {
        match self.interface {
            CommandInterface::Position => self.target.map(JointCommand::Position),
            CommandInterface::Velocity => Some(JointCommand::Velocity(self.velocity)),
        }
    }

    /// The controller's joint velocities of the last step after the limit
    /// (rad/s, Tandem's joint order): zero while held.
    pub fn velocity_command(&self) -> &Joints {
        &self.velocity
    }

    pub fn interface(&self) -> CommandInterface {
        self.interface
    }

    /// Holds the robot (the operator's e-stop, or a cause): zero velocity,
    /// and the position target by [`hold_anchor`] ([`crate::robot::hold`]).
    pub fn hold(&mut self) {
        if !self.held && self.joints_fresh() {
            self.target = self.q.map(|q| hold_anchor(self.target, &q));
        }
        self.held = true;
        self.velocity = Joints::zeros();
    }

    /// Whether the robot's own state stops the arm (its safety mode, its
    /// mode, its program).
    fn robot_stopped(&self) -> bool {
        HoldCause::ROBOT_STATE.iter().any(|cause| self.causes[cause.index()].is_some())
    }

    fn joints_fresh(&self) -> bool {
        self.causes[HoldCause::JointStates.index()].is_none()
    }

    /// Releases the hold, if nothing holds the robot; the refusal names the
    /// first cause.
    pub fn resume(&mut self) -> Result<(), ResumeError> {
        self.check_causes();
        if let Some((cause, reason)) = self.holding().next() {
            return Err(ResumeError { stream: cause, reason: reason.to_string() });
        }
        self.held = false;
        self.target = self.q;
        Ok(())
    }

    /// A fault of Tandem's own (the control loop, the ROS node): holds the
    /// robot for good; resume is refused from now on.
    pub fn fault(&mut self, stream: HoldCause, reason: String) {
        let i = stream.index();
        if self.causes[i].is_none() {
            self.safety.push(SafetyEvent {
                t: self.t,
                stream,
                fresh: false,
                silent_s: None,
                detail: Some(reason.clone()),
            });
        }
        self.causes[i] = Some(HoldReason::Fault(reason.into()));
        self.hold();
    }

    pub fn held(&self) -> bool {
        self.held
    }

    /// Freshness streams that are stale now.
    pub fn stale_streams(&self) -> impl Iterator<Item = HoldCause> + '_ {
        HoldCause::FRESHNESS.into_iter().filter(|s| self.causes[s.index()].is_some())
    }

    /// Every cause that holds the robot now, with its reason.
    pub fn holding(&self) -> impl Iterator<Item = (HoldCause, &HoldReason)> + '_ {
        HoldCause::ALL
            .iter()
            .copied()
            .zip(&self.causes)
            .filter_map(|(cause, reason)| reason.as_ref().map(|r| (cause, r)))
    }

    /// Replaces the flow's thresholds from the next tracking step.
    pub fn set_thresholds(&mut self, thresholds: Thresholds) -> Result<(), FieldError> {
        self.core.set_thresholds(self.t, thresholds)
    }

    /// A new trial: the flow and the controller start over (the hold and
    /// the sensors' state stay).
    pub fn restart_flow(&mut self) -> Result<(), RealCellError> {
        Ok(self.core.restart()?)
    }

    /// Another system's flow, from a new trial (the hold and the sensors'
    /// state stay): [`CellCore::switch_flow`].
    pub fn switch_flow(&mut self, config: Option<ItvtConfig>) -> Result<(), RealCellError> {
        Ok(self.core.switch_flow(config)?)
    }

    /// The decision flow (none for the Cooperation baseline).
    pub fn itvt(&self) -> Option<&Itvt> {
        self.core.flow()
    }

    pub fn regions(&self) -> &[Region] {
        self.core.regions()
    }

    /// The session time of the last step (s).
    pub fn t(&self) -> f64 {
        self.t
    }

    /// The measured joints (`None` before the first joint state).
    pub fn joints(&self) -> Option<&Joints> {
        self.q.as_ref()
    }

    pub fn measured_velocities(&self) -> &Joints {
        &self.qd
    }

    /// The measured force in the base frame (N).
    pub fn force(&self) -> &Vector3<f64> {
        &self.force
    }

    pub fn speed_scaling(&self) -> f64 {
        self.speed_scaling
    }

    /// The tool point (m, base frame), once the joints are known.
    pub fn tool(&self) -> Option<Point3<f64>> {
        let q = self.q.as_ref()?;
        Some(self.core.kinematics(q).tool_position())
    }

    /// The fused wrist, while it is fresh.
    pub fn fused_wrist(&self) -> Option<Point3<f64>> {
        self.core.fused_wrist(self.t)
    }

    /// The camera detections taken since the last take.
    pub fn take_detections(&mut self) -> Vec<Detection> {
        std::mem::take(&mut self.detections)
    }

    /// Freshness changes since the last take.
    pub fn take_safety_events(&mut self) -> Vec<SafetyEvent> {
        std::mem::take(&mut self.safety)
    }

    /// Every call into the flow since the last take (the first take starts
    /// with the flow's configuration), for recordings and what-if replay.
    pub fn take_flow_inputs(&mut self) -> Vec<FlowInput> {
        self.core.take_calls()
    }

    fn flange_to_base(&self, force: Vector3<f64>) -> Vector3<f64> {
        match &self.q {
            Some(q) => self.core.kinematics(q).tool().rotation * force,
            // No pose yet: the robot is held anyway, and only the magnitude
            // reaches the flow.
            None => force,
        }
    }

    fn observe_force(&mut self) {
        // At the last step's time: the flow's calls stay in time order. A
        // non-finite force is no force (the core drops it).
        self.core.observe_force(self.t, self.force.norm()).expect("a force at the last step's time");
    }

    /// Each cause's state now; a cause that starts to hold holds the robot
    /// and raises a [`SafetyEvent`], as does one that clears. Text is made
    /// only for a change that is reported.
    fn check_causes(&mut self) {
        for &cause in HoldCause::ALL {
            let problem = self.problem(cause);
            let i = cause.index();
            let was = self.causes[i].is_some();
            let now = problem.is_some();
            let report = now != was || (!self.started && now);
            if report {
                let silent_s = self.silent_s(cause);
                let detail = if cause.limit_s().is_some() { None } else { problem.as_ref().map(ToString::to_string) };
                self.safety.push(SafetyEvent { t: self.t, stream: cause, fresh: !now, silent_s, detail });
            }
            self.causes[i] = problem;
            if report && now {
                self.hold();
            }
        }
        self.started = true;
    }

    /// When a stream last arrived (`None` for a cause that is no stream).
    fn last_arrival(&self, stream: HoldCause) -> Option<f64> {
        match stream {
            HoldCause::Wrist => self.core.newest_detection(),
            _ => self.last_arrival[stream.index()],
        }
    }

    /// How long a freshness stream has been silent (s); `None` for one
    /// never heard, and for the other causes.
    fn silent_s(&self, cause: HoldCause) -> Option<f64> {
        cause.limit_s()?;
        self.last_arrival(cause).map(|at| self.t - at)
    }

    /// What holds the robot for one cause now, if anything.
    fn problem(&self, cause: HoldCause) -> Option<HoldReason> {
        match cause {
            HoldCause::RobotProgram => match self.program_running {
                None => Some(HoldReason::ProgramStateUnknown),
                Some(false) => Some(HoldReason::ProgramNotRunning),
                Some(true) => None,
            },
            HoldCause::RobotMode => match self.robot_mode {
                None => Some(HoldReason::RobotModeUnknown),
                Some(ROBOT_MODE_RUNNING) => None,
                Some(mode) => Some(HoldReason::RobotMode(mode)),
            },
            HoldCause::SafetyMode => match self.safety_mode {
                None => Some(HoldReason::SafetyModeUnknown),
                Some(mode) if SAFETY_MODES_THAT_MOVE.contains(&mode) => None,
                Some(mode) => Some(HoldReason::SafetyMode(mode)),
            },
            HoldCause::Controller => match &self.controller_check {
                ControllerCheck::Off => None,
                ControllerCheck::Awaited => Some(HoldReason::ControllerUnchecked),
                ControllerCheck::Answered { at, .. } if self.t - at > CONTROLLER_CHECK_STALE_S => {
                    Some(HoldReason::ControllerSilent { silent_s: self.t - at })
                }
                ControllerCheck::Answered { problem, .. } => problem.clone().map(HoldReason::Controller),
            },
            // Tandem's own faults stay as `fault` set them.
            HoldCause::ControlLoop | HoldCause::RosNode | HoldCause::Shutdown => self.causes[cause.index()].clone(),
            HoldCause::JointStates | HoldCause::Wrench | HoldCause::Wrist | HoldCause::SpeedScaling => {
                self.staleness(cause)
            }
        }
    }

    /// Whether a freshness stream holds the robot: never heard, or silent
    /// beyond its limit.
    fn staleness(&self, cause: HoldCause) -> Option<HoldReason> {
        let limit_s = cause.limit_s()?;
        match self.silent_s(cause) {
            None => Some(HoldReason::NeverHeard(cause)),
            Some(silent_s) if silent_s > limit_s => Some(HoldReason::Stale { cause, silent_s, limit_s }),
            Some(_) => None,
        }
    }

    /// The 30 Hz tick: the fused wrist → a tracking step. A step the flow
    /// refuses is not logged and changes nothing.
    fn track(&mut self) {
        let end_effector = self.tool();
        let _refused = self.core.track(self.t, end_effector);
    }

    fn dispatch_events(&mut self) {
        if let Some(tool) = self.tool() {
            self.core.dispatch_events(&tool);
        }
    }

    /// The controller takes the next queued push when it is free, then runs
    /// one period on the measured joints; the position target integrates
    /// its output.
    fn control(&mut self) {
        let Some(q) = self.q else {
            self.velocity = Joints::zeros();
            return;
        };
        // A real robot's pushes go where the part is: no simulated error.
        let mode = self.core.serve_queue(self.t, || [0.0; 2]);
        let kinematics = self.core.kinematics(&q);
        let robot = RobotState { q: &q, kinematics: &kinematics, force: self.force, speed_scaling: self.speed_scaling };
        // The controller runs while held, so that its smoothing does not
        // replay old commands on resume; only its output is withheld.
        let command = self.core.control(self.t, &robot, mode);
        if self.held {
            // The rule of `crate::robot::hold`: the anchor, the braked arm
            // while the robot stops it, and nothing new from stale joints.
            self.velocity = Joints::zeros();
            if self.joints_fresh() {
                self.target = Some(match self.target {
                    Some(anchor) if !self.robot_stopped() => hold_target(anchor, &q, &self.rest),
                    _ => q,
                });
            }
            return;
        }
        self.velocity = command;
        let lead = TARGET_LEAD_PERIODS
            * CONTROL_PERIOD_S
            * self.core.robot().limit.max_joint_speed_rad_s()
            * self.speed_scaling;
        let previous = self.target.unwrap_or(q);
        self.target = Some(Joints::from_fn(|i, _| {
            let (lo, hi) = JOINT_LIMITS_RAD[i];
            (previous[i] + command[i] * CONTROL_PERIOD_S).clamp(q[i] - lead, q[i] + lead).clamp(lo, hi)
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::itvt::{Flow, Mode, Tree};
    use crate::robot::camera::{CameraPoint, to_detection};
    use crate::robot::controller::System;
    use crate::robot::hold::REST_RAD;
    use crate::robot::streams::JOINT_STATES_STALE_S;

    /// The pose the simulator starts from: a reachable, non-singular one.
    const START_Q: [f64; 6] = [std::f64::consts::PI, -1.4, 1.6, -1.77, -1.57, 0.0];

    fn cell_with(interface: CommandInterface) -> RealCell {
        let workcell = Workcell::default();
        RealCell::new(&workcell, Some(ItvtConfig::new(workcell.in_base_frame().region)), interface).unwrap()
    }

    fn cell() -> RealCell {
        cell_with(CommandInterface::Velocity)
    }

    /// The driver's state that lets the robot move.
    fn robot_ready(cell: &mut RealCell, t: f64) {
        cell.push(Input::ProgramRunning { arrival: t, running: true });
        cell.push(Input::RobotMode { arrival: t, mode: ROBOT_MODE_RUNNING });
        cell.push(Input::SafetyMode { arrival: t, mode: 1 });
    }

    /// Every stream fresh at `t`: a joint state, a wrench, speed scaling and
    /// a wrist point (and, the first time, the driver's state).
    fn feed(cell: &mut RealCell, t: f64, force: Vector3<f64>) {
        if cell.robot_mode.is_none() {
            robot_ready(cell, t);
        }
        let q = cell.q.unwrap_or(Joints::from_row_slice(&START_Q));
        cell.push(Input::Joints { arrival: t, q, qd: Joints::zeros() });
        cell.push(Input::Wrench { arrival: t, force, in_base_frame: true });
        cell.push(Input::SpeedScaling { arrival: t, fraction: cell.speed_scaling });
        let camera = &Workcell::default().in_base_frame().camera[0];
        let seen = CameraPoint { camera: 0, stamp: t, arrival: t, p_camera: Point3::new(0.0, 0.0, 1.0) };
        let mut detection = to_detection(&camera.pose(), &camera.covariance_camera(), &seen);
        detection.position = Point3::new(0.45, -0.1, 0.09);
        cell.push(Input::Wrist { arrival: t, detection });
    }

    /// Steps every 2 ms from `from` to `to`, feeding fresh data throughout.
    fn run(cell: &mut RealCell, from: f64, to: f64) {
        let mut t = from;
        while t < to {
            feed(cell, t, Vector3::zeros());
            cell.step(t);
            t += CONTROL_PERIOD_S;
        }
    }

    /// A switch of system keeps the hold and the sensors, and the cell
    /// steps on without a flow (the Cooperation baseline) as with one.
    #[test]
    fn a_switch_of_system_keeps_the_hold_and_runs_without_a_flow() {
        let mut cell = cell_with(CommandInterface::Position);
        run(&mut cell, 0.0, 0.5);
        let regions = cell.regions().to_vec();
        cell.switch_flow(System::Cooperation.flow_config(regions.clone(), Thresholds::default())).unwrap();
        assert!(cell.itvt().is_none() && cell.held(), "no flow, and still held");
        run(&mut cell, 0.5, 1.0);
        assert!(cell.stale_streams().next().is_none(), "the sensors' freshness went on");
        let held_at = *cell.joints().unwrap();
        assert_eq!(cell.command(), Some(JointCommand::Position(held_at)), "held where it is");
        cell.resume().unwrap();
        run(&mut cell, 1.0, 1.5);
        assert_eq!(cell.core.mode(), Mode::Guidance, "the Cooperation baseline guides");
        cell.hold();
        cell.switch_flow(System::HitIt.flow_config(regions, Thresholds::default())).unwrap();
        assert_eq!(cell.itvt().map(|f| f.tree()), Some(Tree::It));
        let calls = cell.take_flow_inputs();
        assert!(
            matches!(calls.last(), Some(FlowInput::Start { config }) if config.flow == Flow::HitIt),
            "the log starts again"
        );
    }

    #[test]
    fn a_new_cell_is_held_and_says_which_streams_it_waits_for() {
        let mut cell = cell();
        cell.step(0.0);
        assert!(cell.held());
        assert_eq!(*cell.velocity_command(), Joints::zeros());
        assert_eq!(cell.command(), Some(JointCommand::Velocity(Joints::zeros())));
        let events = cell.take_safety_events();
        let waited_for = [
            HoldCause::JointStates,
            HoldCause::Wrench,
            HoldCause::Wrist,
            HoldCause::SpeedScaling,
            HoldCause::RobotProgram,
            HoldCause::RobotMode,
            HoldCause::SafetyMode,
        ];
        assert_eq!(events.iter().map(|e| e.stream).collect::<Vec<_>>(), waited_for);
        assert!(events.iter().all(|e| !e.fresh && e.silent_s.is_none()));
        assert!(events[4..].iter().all(|e| e.detail.is_some()), "the driver's state says what it waits for");
        assert_eq!(cell.resume().unwrap_err().stream, HoldCause::JointStates);
        assert_eq!(cell_with(CommandInterface::Position).command(), None, "no position to hold to yet");
    }

    #[test]
    fn fresh_data_and_a_resume_move_the_robot_and_stale_joints_hold_it() {
        let mut cell = cell();
        run(&mut cell, 0.0, 0.5);
        assert_eq!(cell.take_safety_events().iter().filter(|e| e.fresh).count(), 7, "each cause cleared");
        assert!(cell.held(), "fresh data alone does not release the hold");
        cell.resume().unwrap();
        run(&mut cell, 0.5, 1.0);
        assert!(cell.velocity_command().amax() > 1e-4, "the robot moves towards home");
        // Joint states stop; the wrench and wrist go on.
        let last_joints = 1.0 - CONTROL_PERIOD_S;
        let mut t = 1.0;
        let held_at = loop {
            cell.push(Input::Wrench { arrival: t, force: Vector3::zeros(), in_base_frame: true });
            cell.push(Input::SpeedScaling { arrival: t, fraction: 1.0 });
            cell.step(t);
            if cell.held() {
                break t;
            }
            assert!(*cell.velocity_command() != Joints::zeros(), "no zero command before the hold");
            t += CONTROL_PERIOD_S;
        };
        assert!(held_at - last_joints > JOINT_STATES_STALE_S && held_at - last_joints < JOINT_STATES_STALE_S + 0.005);
        assert_eq!(cell.stale_streams().collect::<Vec<_>>(), [HoldCause::JointStates]);
        assert_eq!(*cell.velocity_command(), Joints::zeros());
        let event = cell.take_safety_events().pop().unwrap();
        assert_eq!((event.stream, event.fresh), (HoldCause::JointStates, false));
        assert!(event.describe().contains("no joint_states for 10"), "{}", event.describe());
        assert!(cell.resume().unwrap_err().to_string().contains("joint_states is stale"));
    }

    #[test]
    fn speed_scaling_scales_the_command_within_the_limit() {
        let mut full = cell();
        let mut scaled = cell();
        scaled.speed_scaling = 0.25;
        for cell in [&mut full, &mut scaled] {
            run(cell, 0.0, 0.2);
            cell.resume().unwrap();
            run(cell, 0.2, 0.6);
        }
        let (a, b) = (full.velocity_command().amax(), scaled.velocity_command().amax());
        assert!(a > 1e-4 && b > 0.0, "{a} {b}");
        assert!(b <= 0.25 * 0.3 * std::f64::consts::PI + 1e-12, "the limit scales: {b}");
        assert!(b < a, "{b} < {a}");
        scaled.push(Input::SpeedScaling { arrival: 0.6, fraction: 7.0 });
        assert_eq!(scaled.speed_scaling(), 0.25, "not a fraction: dropped");
    }

    #[test]
    fn a_flange_frame_wrench_is_turned_into_the_base_frame() {
        let mut cell = cell();
        feed(&mut cell, 0.0, Vector3::zeros());
        let f = Vector3::new(0.0, 0.0, 10.0);
        cell.push(Input::Wrench { arrival: 0.0, force: f, in_base_frame: false });
        let q = Joints::from_row_slice(&START_Q);
        let expected = cell.core.kinematics(&q).tool().rotation * f;
        assert!((cell.force() - expected).norm() < 1e-12);
        assert!((cell.force().norm() - 10.0).abs() < 1e-9);
        assert!((cell.force() - f).norm() > 1.0, "the tool points down, not up");
    }

    #[test]
    fn the_flow_calls_are_logged_in_time_order_from_the_configuration_on() {
        let mut cell = cell();
        run(&mut cell, 0.0, 0.5);
        let inputs = cell.take_flow_inputs();
        assert!(matches!(inputs[0], FlowInput::Start { .. }));
        assert!(inputs.iter().any(|i| matches!(i, FlowInput::Track { .. })));
        let times: Vec<f64> = inputs[1..].iter().map(|i| i.t()).collect();
        assert!(times.windows(2).all(|w| w[0] <= w[1]), "in time order");
    }

    /// Steps every 2 ms from `from` to `to` with the driver's state as
    /// `change` leaves it, the streams fresh; whether the robot was ever
    /// released.
    fn run_held(cell: &mut RealCell, from: f64, to: f64) -> bool {
        let mut moved = false;
        let mut t = from;
        while t < to {
            feed(cell, t, Vector3::zeros());
            cell.step(t);
            moved |= !cell.held();
            t += CONTROL_PERIOD_S;
        }
        moved
    }

    #[test]
    fn a_protective_stop_holds_and_its_end_does_not_resume() {
        let mut cell = cell();
        run(&mut cell, 0.0, 0.3);
        cell.resume().unwrap();
        run(&mut cell, 0.3, 0.6);
        assert!(cell.velocity_command().amax() > 1e-4);
        cell.take_safety_events();
        cell.push(Input::SafetyMode { arrival: 0.6, mode: 3 });
        cell.step(0.6);
        assert!(cell.held(), "held in the period the protective stop arrived");
        assert_eq!(*cell.velocity_command(), Joints::zeros());
        let event = cell.take_safety_events().pop().unwrap();
        assert_eq!((event.stream, event.fresh), (HoldCause::SafetyMode, false));
        assert!(event.describe().contains("PROTECTIVE_STOP"), "{}", event.describe());
        let refused = cell.resume().unwrap_err();
        assert_eq!(refused.stream, HoldCause::SafetyMode);
        cell.push(Input::SafetyMode { arrival: 0.7, mode: 1 });
        assert!(!run_held(&mut cell, 0.7, 1.0), "cleared, but held until an operator resumes");
        assert!(cell.take_safety_events().iter().any(|e| e.stream == HoldCause::SafetyMode && e.fresh));
        cell.resume().unwrap();

        // The program stops, and starts again: likewise.
        cell.push(Input::ProgramRunning { arrival: 1.0, running: false });
        cell.step(1.0);
        assert!(cell.held());
        assert_eq!(cell.resume().unwrap_err().stream, HoldCause::RobotProgram);
        cell.push(Input::ProgramRunning { arrival: 1.1, running: true });
        assert!(!run_held(&mut cell, 1.1, 1.3));
        cell.push(Input::RobotMode { arrival: 1.3, mode: 3 });
        cell.step(1.3);
        assert!(cell.resume().unwrap_err().reason.contains("POWER_OFF"));
    }

    #[test]
    fn speed_scaling_is_required_before_a_resume() {
        let mut cell = cell();
        robot_ready(&mut cell, 0.0);
        let mut t = 0.0;
        while t < 0.3 {
            let q = Joints::from_row_slice(&START_Q);
            cell.push(Input::Joints { arrival: t, q, qd: Joints::zeros() });
            cell.push(Input::Wrench { arrival: t, force: Vector3::zeros(), in_base_frame: true });
            let camera = &Workcell::default().in_base_frame().camera[0];
            let seen = CameraPoint { camera: 0, stamp: t, arrival: t, p_camera: Point3::new(0.0, 0.0, 1.0) };
            cell.push(Input::Wrist {
                arrival: t,
                detection: to_detection(&camera.pose(), &camera.covariance_camera(), &seen),
            });
            cell.step(t);
            t += CONTROL_PERIOD_S;
        }
        let refused = cell.resume().unwrap_err();
        assert_eq!(refused.stream, HoldCause::SpeedScaling);
        assert!(refused.to_string().contains("no speed_scaling yet"), "{refused}");
    }

    #[test]
    fn bad_inputs_are_dropped_so_their_stream_goes_stale() {
        let q = Joints::from_row_slice(&START_Q);
        let nan = Joints::repeat(f64::NAN);
        let outside = Joints::from_row_slice(&[0.0, 0.0, 4.0, 0.0, 0.0, 0.0]);
        let too_fast = Joints::repeat(10.0);
        for bad in [
            Input::Joints { arrival: 0.0, q, qd: nan },
            Input::Joints { arrival: 0.0, q: outside, qd: Joints::zeros() },
            Input::Joints { arrival: 0.0, q, qd: too_fast },
            Input::Wrench { arrival: 0.0, force: Vector3::new(0.0, f64::INFINITY, 0.0), in_base_frame: true },
            Input::Wrench { arrival: 0.0, force: Vector3::new(0.0, 0.0, 80.0), in_base_frame: true },
            Input::SpeedScaling { arrival: 0.0, fraction: f64::NAN },
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
        assert!(Input::Joints { arrival: 0.0, q, qd: Joints::zeros() }.check().is_ok());

        let mut cell = cell();
        run(&mut cell, 0.0, 0.3);
        cell.resume().unwrap();
        // From now on the joint states carry NaN velocities.
        let mut t = 0.3;
        while !cell.held() {
            cell.push(Input::Joints { arrival: t, q, qd: nan });
            cell.push(Input::Wrench { arrival: t, force: Vector3::zeros(), in_base_frame: true });
            cell.push(Input::SpeedScaling { arrival: t, fraction: 1.0 });
            cell.step(t);
            t += CONTROL_PERIOD_S;
            assert!(t < 1.0, "never held");
        }
        assert!(t - 0.3 > JOINT_STATES_STALE_S);
        assert_eq!(cell.stale_streams().collect::<Vec<_>>(), [HoldCause::JointStates]);
        assert!(cell.measured_velocities().iter().all(|v| v.is_finite()), "the NaNs never reached the cell");
    }

    #[test]
    fn the_position_target_integrates_the_command_and_stays_near_the_arm() {
        let mut cell = cell_with(CommandInterface::Position);
        run(&mut cell, 0.0, 0.3);
        let q0 = Joints::from_row_slice(&START_Q);
        assert_eq!(cell.command(), Some(JointCommand::Position(q0)), "held: the measured position");
        cell.resume().unwrap();
        // The arm does not follow (its joint states stay at q0): the target
        // may lead by two periods at the limit, no more.
        run(&mut cell, 0.3, 0.8);
        let Some(JointCommand::Position(target)) = cell.command() else { panic!("a position command") };
        let lead = (target - q0).amax();
        let allowed = TARGET_LEAD_PERIODS * CONTROL_PERIOD_S * 0.3 * std::f64::consts::PI;
        assert!(lead > 1e-6, "the target moved: {lead}");
        assert!(lead <= allowed + 1e-12, "{lead} > {allowed}");
        // One period moves the target by the velocity command.
        let mut free = cell.clone();
        free.target = Some(q0);
        let t = 0.8;
        feed(&mut free, t, Vector3::zeros());
        free.step(t);
        let Some(JointCommand::Position(next)) = free.command() else { panic!() };
        let expected = q0 + free.velocity_command() * CONTROL_PERIOD_S;
        assert!((next - expected).amax() < 1e-12, "{next} vs {expected}");
        // A hold keeps the last target: the arm stops where it was already
        // going (two periods ahead at most), and never turns back to a
        // measurement that lags it.
        cell.hold();
        assert_eq!(cell.command(), Some(JointCommand::Position(target)));
        // A protective stop: the robot brakes the arm and ignores the
        // commands; the target follows the arm, so that nothing moves when
        // the stop ends.
        cell.push(Input::SafetyMode { arrival: 0.8, mode: 3 });
        run(&mut cell, 0.8, 0.804);
        assert_eq!(cell.command(), Some(JointCommand::Position(q0)));
    }

    #[test]
    fn a_hold_keeps_its_anchor_unless_the_arm_is_moved_away() {
        let mut cell = cell_with(CommandInterface::Position);
        run(&mut cell, 0.0, 0.3);
        let anchor = *cell.joints().unwrap();
        assert_eq!(cell.command(), Some(JointCommand::Position(anchor)));
        // The arm is somewhere else a while (a servo's lag, a recovery, a
        // push short of HOLD_DISPLACED_RAD): the hold stays put until the
        // arm has come to rest there, then holds it where it stands.
        let mut q = anchor;
        q[0] += 0.05;
        cell.q = Some(q);
        run(&mut cell, 0.3, 0.35);
        assert_eq!(cell.command(), Some(JointCommand::Position(anchor)), "no chase of the arm's own position");
        run(&mut cell, 0.35, 0.45);
        assert_eq!(cell.command(), Some(JointCommand::Position(q)), "nothing pulls the arm back");
        // A resume starts from where the arm is.
        cell.resume().unwrap();
        assert_eq!(cell.target, Some(q));
    }

    /// A position servo at the UR5e's 180°/s, with `latency_s` each way
    /// (commands to the arm, joint states back), held while it runs to a
    /// target 0.012 rad past the hold's anchor: the arm's path.
    fn hold_a_servo_with_latency(latency_s: f64) -> Vec<f64> {
        let mut cell = cell_with(CommandInterface::Position);
        run(&mut cell, 0.0, 0.3);
        let anchor = *cell.joints().unwrap();
        let mut arm = anchor;
        arm[0] += 0.012;
        let delay = (latency_s / CONTROL_PERIOD_S).round() as usize;
        let mut measured = std::collections::VecDeque::from(vec![anchor; delay]);
        let mut commanded = std::collections::VecDeque::from(vec![arm; delay]);
        let mut path = Vec::new();
        let mut t = 0.3;
        while t < 1.5 {
            measured.push_back(arm);
            cell.push(Input::Joints { arrival: t, q: measured.pop_front().unwrap(), qd: Joints::zeros() });
            feed(&mut cell, t, Vector3::zeros());
            cell.step(t);
            let Some(JointCommand::Position(target)) = cell.command() else { panic!("a position command") };
            commanded.push_back(target);
            let seen = commanded.pop_front().unwrap();
            let step = std::f64::consts::PI * CONTROL_PERIOD_S;
            arm = Joints::from_fn(|i, _| arm[i] + (seen[i] - arm[i]).clamp(-step, step));
            path.push(arm[0]);
            t += CONTROL_PERIOD_S;
        }
        path
    }

    #[test]
    fn a_hold_brings_a_servo_with_latency_to_rest_instead_of_chasing_it() {
        for latency_ms in [0.0, 2.0, 6.0, 20.0] {
            let path = hold_a_servo_with_latency(latency_ms * 1e-3);
            let turns = path.windows(3).filter(|w| (w[1] - w[0]) * (w[2] - w[1]) < 0.0).count();
            // It runs on to its target, turns back to the anchor, and stops.
            let last_move = path.windows(2).rposition(|w| w[1] != w[0]).map_or(0, |i| i + 1);
            assert!(turns <= 1, "{latency_ms} ms: the arm turned {turns} times");
            assert!(
                last_move as f64 * CONTROL_PERIOD_S < 0.1,
                "{latency_ms} ms: the arm still moved {:.3} s into the hold",
                last_move as f64 * CONTROL_PERIOD_S
            );
        }
    }

    #[test]
    fn a_held_arm_pushed_far_is_followed_at_once_not_pulled_back() {
        let mut cell = cell_with(CommandInterface::Position);
        run(&mut cell, 0.0, 0.3);
        let anchor = *cell.joints().unwrap();
        let mut pushed = anchor;
        pushed[0] += 0.3;
        cell.q = Some(pushed);
        run(&mut cell, 0.3, 0.304);
        assert_eq!(cell.command(), Some(JointCommand::Position(pushed)), "the hold follows the push at once");
    }

    #[test]
    fn rest_needs_still_measurements_not_missing_ones() {
        let mut rest = Rest::default();
        let q = Joints::from_row_slice(&START_Q);
        rest.measured(0.0, &q);
        assert!(!rest.at_rest());
        // No joint state for a while: not at rest (nothing says it is).
        rest.measured(0.05, &q);
        assert!(!rest.at_rest());
        rest.measured(0.1, &(q + Joints::repeat(0.5 * REST_RAD)));
        assert!(rest.at_rest(), "within REST_RAD for REST_S");
        let mut moved = q;
        moved[2] += 2.0 * REST_RAD;
        rest.measured(0.12, &moved);
        assert!(!rest.at_rest(), "a move starts the window again");
        rest.measured(0.22, &moved);
        assert!(rest.at_rest());
    }

    #[test]
    fn stale_joint_states_hold_the_target_where_it_was() {
        let mut cell = cell_with(CommandInterface::Position);
        run(&mut cell, 0.0, 0.3);
        cell.resume().unwrap();
        run(&mut cell, 0.3, 0.6);
        let Some(JointCommand::Position(before)) = cell.command() else { panic!() };
        let measured = *cell.joints().unwrap();
        assert!((before - measured).amax() > 1e-6, "the target leads the arm");
        // Joint states stop; the others go on until the hold.
        let mut t = 0.6;
        while !cell.held() {
            cell.push(Input::Wrench { arrival: t, force: Vector3::zeros(), in_base_frame: true });
            cell.push(Input::SpeedScaling { arrival: t, fraction: 1.0 });
            cell.step(t);
            t += CONTROL_PERIOD_S;
        }
        let Some(JointCommand::Position(held)) = cell.command() else { panic!() };
        assert!((held - measured).amax() > 1e-6, "not back to the stale measurement");
        let lead = TARGET_LEAD_PERIODS * CONTROL_PERIOD_S * 0.3 * std::f64::consts::PI;
        assert!((held - measured).amax() <= lead + 1e-12, "within the lead of the last measurement");
        cell.step(t);
        assert_eq!(cell.command(), Some(JointCommand::Position(held)), "and it stays there");
    }

    #[test]
    fn the_position_target_stays_inside_the_joint_limits() {
        let mut cell = cell_with(CommandInterface::Position);
        let mut at_limit = Joints::from_row_slice(&START_Q);
        at_limit[2] = std::f64::consts::PI;
        cell.q = Some(at_limit);
        run(&mut cell, 0.0, 0.2);
        cell.resume().unwrap();
        cell.target = Some(at_limit);
        cell.velocity = Joints::zeros();
        // Whatever the controller asks, the elbow stays within ±π.
        for _ in 0..50 {
            let t = cell.t + CONTROL_PERIOD_S;
            feed(&mut cell, t, Vector3::zeros());
            cell.step(t);
            let Some(JointCommand::Position(target)) = cell.command() else { panic!() };
            for (i, (lo, hi)) in JOINT_LIMITS_RAD.iter().enumerate() {
                assert!((*lo..=*hi).contains(&target[i]), "joint {i}: {}", target[i]);
            }
        }
    }

    #[test]
    fn a_fault_holds_for_good() {
        let mut cell = cell();
        run(&mut cell, 0.0, 0.3);
        cell.resume().unwrap();
        cell.fault(HoldCause::RosNode, "the ROS 2 node's thread stopped".into());
        assert!(cell.held());
        let event = cell.take_safety_events().pop().unwrap();
        assert_eq!((event.stream, event.fresh), (HoldCause::RosNode, false));
        run(&mut cell, 0.3, 0.6);
        let refused = cell.resume().unwrap_err();
        assert_eq!(refused.stream, HoldCause::RosNode);
        assert!(refused.reason.contains("thread stopped"));
    }

    #[test]
    fn every_hold_cause_is_an_index_and_each_fault_holds_for_good() {
        for (i, &cause) in HoldCause::ALL.iter().enumerate() {
            assert_eq!(cause.index(), i, "{cause:?}");
        }
        // Every one of Tandem's own causes, the stop signal included (its
        // index once panicked), holds and refuses a resume.
        for cause in [HoldCause::ControlLoop, HoldCause::RosNode, HoldCause::Shutdown] {
            let mut cell = cell();
            run(&mut cell, 0.0, 0.3);
            cell.resume().unwrap();
            cell.fault(cause, format!("{} failed", cause.as_str()));
            assert!(cell.held());
            run(&mut cell, 0.3, 0.4);
            let refused = cell.resume().unwrap_err();
            assert_eq!((refused.stream, refused.reason), (cause, format!("{} failed", cause.as_str())));
        }
    }

    #[test]
    fn the_controller_check_is_off_awaited_or_answered() {
        let mut cell = cell();
        run(&mut cell, 0.0, 0.3);
        assert!(cell.holding().next().is_none(), "off: nothing is commanded, nothing checked");
        cell.check_controller();
        run(&mut cell, 0.3, 0.32);
        let refused = cell.resume().unwrap_err();
        assert_eq!(refused.stream, HoldCause::Controller);
        assert_eq!(refused.reason, "the command controller has not been checked yet");
        let problem = "forward_position_controller is inactive";
        cell.push(Input::Controller { arrival: 0.32, problem: Some(problem.into()) });
        run(&mut cell, 0.32, 0.34);
        assert_eq!(cell.resume().unwrap_err().reason, problem, "the check's own words");
        cell.push(Input::Controller { arrival: 0.34, problem: None });
        run(&mut cell, 0.34, 0.36);
        cell.resume().unwrap();
        run(&mut cell, 0.36, 0.36 + CONTROLLER_CHECK_STALE_S + 0.1);
        assert!(cell.held(), "an answer older than the limit holds");
        let refused = cell.resume().unwrap_err();
        assert!(refused.reason.starts_with("the controller manager has not answered for 1.1 s"), "{}", refused.reason);
    }

    #[test]
    fn each_stream_name_is_its_serde_tag() {
        for &stream in HoldCause::ALL {
            assert_eq!(serde_json::to_value(stream).unwrap(), stream.as_str());
        }
        for interface in [CommandInterface::Position, CommandInterface::Velocity] {
            assert_eq!(serde_json::to_value(interface).unwrap(), interface.as_str());
        }
    }
}
