//! The real workcell's core: measured joints, wrench and camera points in,
//! joint velocity commands out, through the same fusion, ITVT flow,
//! controller and velocity limit as the simulated [`World`]. The server's
//! ROS 2 bridge feeds it; it stays pure (time is an input), so a recorded
//! ROS session replays and re-runs like a simulated one.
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
//!
//! [`World`]: crate::sim::world::World

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::cell::Region;
use crate::itvt::{Event, Itvt, ItvtConfig, Mode};
use crate::replay::FlowInput;
use crate::sim::controller::{ControlInput, Controller};
use crate::sim::fusion::{Detection, WristFusion};
use crate::sim::trial::{CONTROL_PERIOD_S, TRACKING_PERIOD_S};
use crate::sim::ur5e::Joints;
use crate::sim::workcell::{RobotConfig, Workcell};
use crate::thresholds::{ThresholdError, Thresholds};
use crate::tracker::Observation;

/// Joint states older than this hold the robot (s).
pub const JOINT_STATES_STALE_S: f64 = 0.1;
/// A wrench older than this holds the robot (s).
pub const WRENCH_STALE_S: f64 = 0.1;
/// A wrist track older than this holds the robot (s).
pub const WRIST_STALE_S: f64 = 0.3;

/// The input streams whose freshness the robot's motion depends on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Stream {
    JointStates,
    Wrench,
    Wrist,
}

impl Stream {
    pub const ALL: [Stream; 3] = [Stream::JointStates, Stream::Wrench, Stream::Wrist];

    /// How long the stream may stay silent (s).
    pub fn limit_s(self) -> f64 {
        match self {
            Stream::JointStates => JOINT_STATES_STALE_S,
            Stream::Wrench => WRENCH_STALE_S,
            Stream::Wrist => WRIST_STALE_S,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Stream::JointStates => "joint_states",
            Stream::Wrench => "wrench",
            Stream::Wrist => "wrist",
        }
    }
}

/// A change in an input stream's freshness.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SafetyEvent {
    /// Session time (s).
    pub t: f64,
    pub stream: Stream,
    /// `false`: the stream went stale and the robot is held.
    pub fresh: bool,
    /// Time since the stream's last message, when it went stale (s); `None`
    /// if it never sent one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub silent_s: Option<f64>,
}

impl SafetyEvent {
    /// One sentence for people.
    pub fn describe(&self) -> String {
        let name = self.stream.name();
        match (self.fresh, self.silent_s) {
            (true, _) => format!("{name} is back; the robot stays held until the operator resumes"),
            (false, Some(s)) => format!(
                "no {name} for {:.0} ms (limit {:.0} ms): the robot is held",
                s * 1e3,
                self.stream.limit_s() * 1e3
            ),
            (false, None) => format!("no {name} yet: the robot is held"),
        }
    }
}

/// One message from the robot or the cameras, with its arrival time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Input {
    /// Joint positions and velocities in Tandem's joint order (rad, rad/s).
    Joints { arrival: f64, q: Joints, qd: Joints },
    /// The force at the tool (N), in the base frame or the flange's.
    Wrench { arrival: f64, force: Vector3<f64>, in_base_frame: bool },
    /// The driver's speed scaling, a fraction.
    SpeedScaling { arrival: f64, fraction: f64 },
    /// A camera's wrist detection, in the base frame.
    Wrist { arrival: f64, detection: Detection },
}

impl Input {
    fn arrival(&self) -> f64 {
        match *self {
            Input::Joints { arrival, .. }
            | Input::Wrench { arrival, .. }
            | Input::SpeedScaling { arrival, .. }
            | Input::Wrist { arrival, .. } => arrival,
        }
    }
}

/// Why a resume was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("cannot resume: {} is stale (limit {:.0} ms)", stream.name(), stream.limit_s() * 1e3)]
pub struct StaleError {
    pub stream: Stream,
}

/// Why a cell could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct CellError(pub String);

/// The real workcell's decision and control core.
#[derive(Debug, Clone)]
pub struct RealCell {
    regions: Vec<Region>,
    config: ItvtConfig,
    robot: RobotConfig,
    itvt: Itvt,
    controller: Controller,
    fusion: WristFusion,
    tcp_offset_m: f64,
    part_top_z: f64,
    t: f64,
    q: Option<Joints>,
    qd: Joints,
    force: Vector3<f64>,
    speed_scaling: f64,
    /// The last arrival of each stream (`Stream::ALL` order).
    last_arrival: [Option<f64>; 3],
    stale: [bool; 3],
    /// The first step reports every stream that never sent.
    started: bool,
    held: bool,
    fused_wrist: Option<(f64, Point3<f64>)>,
    next_track_t: f64,
    detections: Vec<Detection>,
    command: Joints,
    events: Vec<Event>,
    safety: Vec<SafetyEvent>,
    flow_log: Vec<FlowInput>,
}

impl RealCell {
    /// A cell at time 0, held, with no data yet.
    pub fn new(cell: &Workcell, config: ItvtConfig) -> Result<Self, CellError> {
        cell.validate().map_err(|e| CellError(e.0))?;
        let cell = cell.in_base_frame();
        let itvt = Itvt::new(config.clone()).map_err(|e| CellError(e.to_string()))?;
        let controller = new_controller(&cell.robot, &cell.region);
        let part_top_z = cell.region.iter().find(|r| r.is_task()).map_or(0.0, |r| r.center.z);
        Ok(RealCell {
            regions: cell.region.clone(),
            flow_log: vec![FlowInput::Start { config: config.clone() }],
            robot: cell.robot,
            config,
            itvt,
            controller,
            fusion: WristFusion::new(cell.fusion),
            tcp_offset_m: cell.robot.motion.tcp_offset_m,
            part_top_z,
            t: 0.0,
            q: None,
            qd: Joints::zeros(),
            force: Vector3::zeros(),
            speed_scaling: 1.0,
            last_arrival: [None; 3],
            stale: [true; 3],
            started: false,
            held: true,
            fused_wrist: None,
            next_track_t: 0.0,
            detections: Vec::new(),
            command: Joints::zeros(),
            events: Vec::new(),
            safety: Vec::new(),
        })
    }

    /// Takes one message. It counts from the next step.
    pub fn push(&mut self, input: Input) {
        let arrival = input.arrival();
        match input {
            Input::Joints { q, qd, .. } => {
                self.q = Some(q);
                self.qd = qd;
                self.last_arrival[0] = Some(arrival);
            }
            Input::Wrench { force, in_base_frame, .. } => {
                self.force = if in_base_frame { force } else { self.flange_to_base(force) };
                self.last_arrival[1] = Some(arrival);
                self.observe_force();
            }
            Input::SpeedScaling { fraction, .. } => self.speed_scaling = fraction.clamp(0.0, 1.0),
            Input::Wrist { detection, .. } => {
                self.last_arrival[2] = Some(arrival);
                self.detections.push(detection);
                self.fusion.add(detection);
            }
        }
    }

    /// One control period at session time `t` (s, not earlier than the last
    /// step's): freshness, the 30 Hz tracking tick, the controller. Returns
    /// the flow's events of this period; the command is [`RealCell::command`].
    pub fn step(&mut self, t: f64) -> Vec<Event> {
        self.t = t.max(self.t);
        self.check_freshness();
        if self.t + 1e-12 >= self.next_track_t {
            // After a stall the tick comes once, not once per missed period.
            self.next_track_t = (self.next_track_t + TRACKING_PERIOD_S).max(self.t);
            self.track();
        }
        self.dispatch_events();
        self.control();
        std::mem::take(&mut self.events)
    }

    /// The joint velocity command of the last step (rad/s, Tandem's joint
    /// order): zero while held.
    pub fn command(&self) -> &Joints {
        &self.command
    }

    /// Holds the robot (the operator's e-stop, or a stale stream).
    pub fn hold(&mut self) {
        self.held = true;
        self.command = Joints::zeros();
    }

    /// Releases the hold, if every stream is fresh.
    pub fn resume(&mut self) -> Result<(), StaleError> {
        if let Some(i) = self.stale.iter().position(|s| *s) {
            return Err(StaleError { stream: Stream::ALL[i] });
        }
        self.held = false;
        Ok(())
    }

    pub fn held(&self) -> bool {
        self.held
    }

    /// Streams that are stale now.
    pub fn stale_streams(&self) -> impl Iterator<Item = Stream> + '_ {
        Stream::ALL.into_iter().zip(self.stale).filter(|(_, s)| *s).map(|(stream, _)| stream)
    }

    /// Replaces the flow's thresholds from the next tracking step.
    pub fn set_thresholds(&mut self, thresholds: Thresholds) -> Result<(), ThresholdError> {
        self.itvt.set_thresholds(thresholds)?;
        self.config.thresholds = thresholds;
        self.flow_log.push(FlowInput::Thresholds { t: self.t, thresholds });
        Ok(())
    }

    /// A new trial: the flow and the controller start over (the hold and
    /// the sensors' state stay).
    pub fn restart_flow(&mut self) -> Result<(), CellError> {
        self.itvt = Itvt::new(self.config.clone()).map_err(|e| CellError(e.to_string()))?;
        self.controller = new_controller(&self.robot, &self.regions);
        self.flow_log.push(FlowInput::Start { config: self.config.clone() });
        Ok(())
    }

    pub fn itvt(&self) -> &Itvt {
        &self.itvt
    }

    pub fn regions(&self) -> &[Region] {
        &self.regions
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
        Some(self.controller.robot().forward_tcp(q, self.tcp_offset_m).tool_position())
    }

    /// The fused wrist, while it is fresh.
    pub fn fused_wrist(&self) -> Option<Point3<f64>> {
        self.fused_wrist.filter(|(at, _)| self.t - at < WRIST_STALE_S).map(|(_, p)| p)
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
        std::mem::take(&mut self.flow_log)
    }

    fn flange_to_base(&self, force: Vector3<f64>) -> Vector3<f64> {
        match &self.q {
            Some(q) => self.controller.robot().forward_tcp(q, self.tcp_offset_m).tool().rotation * force,
            // No pose yet: the robot is held anyway, and only the magnitude
            // reaches the flow.
            None => force,
        }
    }

    fn observe_force(&mut self) {
        let force_n = self.force.norm();
        if !force_n.is_finite() {
            return;
        }
        // At the last step's time: the flow's calls stay in time order.
        let t = self.t;
        self.itvt.observe_force(t, force_n, &mut self.events).expect("a finite force");
        self.flow_log.push(FlowInput::Force { t, force_n });
    }

    fn check_freshness(&mut self) {
        for (i, stream) in Stream::ALL.into_iter().enumerate() {
            let silent_s = self.last_arrival[i].map(|at| self.t - at);
            let stale = silent_s.is_none_or(|s| s > stream.limit_s());
            let report_never = !self.started && silent_s.is_none();
            if stale != self.stale[i] || report_never {
                self.safety.push(SafetyEvent { t: self.t, stream, fresh: !stale, silent_s });
                if stale {
                    self.hold();
                }
            }
            self.stale[i] = stale;
        }
        self.started = true;
    }

    /// The 30 Hz tick: the fused wrist → a tracking step.
    fn track(&mut self) {
        let Some(estimate) = self.fusion.estimate(self.t) else { return };
        // The fusion filter predicts forward; without new points the track
        // is only as fresh as its newest camera point.
        let newest_point = self.last_arrival[2].unwrap_or(f64::NEG_INFINITY);
        if self.t - newest_point > WRIST_STALE_S {
            return;
        }
        self.fused_wrist = Some((self.t, estimate.position));
        let end_effector = self.tool();
        let obs = Observation { t: self.t, wrist: estimate.position, end_effector };
        if self.itvt.track(&obs, &mut self.events).is_ok() {
            let (wrist, end_effector) = (estimate.position.coords.into(), end_effector.map(|p| p.coords.into()));
            self.flow_log.push(FlowInput::Track { t: self.t, wrist, end_effector });
        }
    }

    fn dispatch_events(&mut self) {
        let Some(tool) = self.tool() else { return };
        for event in &self.events {
            self.controller.on_event(event, &tool, self.part_top_z);
        }
    }

    /// The controller takes the next queued push when it is free, then runs
    /// one period on the measured joints.
    fn control(&mut self) {
        let Some(q) = self.q else {
            self.command = Joints::zeros();
            return;
        };
        let mode = self.itvt.mode();
        if mode == Mode::Coexistence && self.controller.current_push().is_none() {
            let regions = &self.regions;
            if let Some(region) = self.itvt.pop_task() {
                let r = regions.iter().position(|x| x.name == region.name).expect("a region of the cell");
                self.flow_log.push(FlowInput::PopTask { t: self.t });
                self.controller.queue_push(r, regions[r].center, [0.0; 2]);
            }
        }
        let kinematics = self.controller.robot().forward_tcp(&q, self.tcp_offset_m);
        let input = ControlInput {
            dt_s: CONTROL_PERIOD_S,
            q: &q,
            kinematics: &kinematics,
            wrist: self.fused_wrist(),
            force: self.force,
            mode,
            speed_scaling: self.speed_scaling,
        };
        // The controller runs while held, so that its smoothing does not
        // replay old commands on resume; only its output is withheld.
        let command = self.controller.step(&input);
        self.command = if self.held { Joints::zeros() } else { command };
    }
}

/// The controller of a cell's robot, with the travel floor above its parts
/// (as the simulator's).
fn new_controller(robot: &RobotConfig, regions: &[Region]) -> Controller {
    let mut controller = Controller::new(*robot, CONTROL_PERIOD_S);
    let highest_part = regions.iter().filter(|r| r.is_task()).map(|r| r.center.z).fold(f64::NEG_INFINITY, f64::max);
    controller.set_travel_floor(highest_part + robot.push.approach_height_m - 0.01);
    controller
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::camera::{CameraPoint, to_detection};

    /// The pose the simulator starts from: a reachable, non-singular one.
    const START_Q: [f64; 6] = [std::f64::consts::PI, -1.4, 1.6, -1.77, -1.57, 0.0];

    fn cell() -> RealCell {
        let workcell = Workcell::default();
        RealCell::new(&workcell, ItvtConfig::new(workcell.in_base_frame().region)).unwrap()
    }

    /// Every stream fresh at `t`: a joint state, a wrench and a wrist point.
    fn feed(cell: &mut RealCell, t: f64, force: Vector3<f64>) {
        let q = Joints::from_row_slice(&START_Q);
        cell.push(Input::Joints { arrival: t, q, qd: Joints::zeros() });
        cell.push(Input::Wrench { arrival: t, force, in_base_frame: true });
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

    #[test]
    fn a_new_cell_is_held_and_says_which_streams_it_waits_for() {
        let mut cell = cell();
        cell.step(0.0);
        assert!(cell.held());
        assert_eq!(*cell.command(), Joints::zeros());
        let events = cell.take_safety_events();
        assert_eq!(events.iter().map(|e| e.stream).collect::<Vec<_>>(), Stream::ALL);
        assert!(events.iter().all(|e| !e.fresh && e.silent_s.is_none()));
        assert_eq!(cell.resume().unwrap_err().stream, Stream::JointStates);
    }

    #[test]
    fn fresh_data_and_a_resume_move_the_robot_and_stale_joints_hold_it() {
        let mut cell = cell();
        run(&mut cell, 0.0, 0.5);
        assert!(cell.take_safety_events().iter().filter(|e| e.fresh).count() == 3, "each stream came back");
        assert!(cell.held(), "fresh data alone does not release the hold");
        cell.resume().unwrap();
        run(&mut cell, 0.5, 1.0);
        assert!(cell.command().amax() > 1e-4, "the robot moves towards home");
        // Joint states stop; the wrench and wrist go on.
        let last_joints = 1.0 - CONTROL_PERIOD_S;
        let mut t = 1.0;
        let held_at = loop {
            cell.push(Input::Wrench { arrival: t, force: Vector3::zeros(), in_base_frame: true });
            cell.step(t);
            if cell.held() {
                break t;
            }
            assert!(*cell.command() != Joints::zeros(), "no zero command before the hold");
            t += CONTROL_PERIOD_S;
        };
        assert!(held_at - last_joints > JOINT_STATES_STALE_S && held_at - last_joints < JOINT_STATES_STALE_S + 0.005);
        assert_eq!(*cell.command(), Joints::zeros());
        let event = cell.take_safety_events().pop().unwrap();
        assert_eq!((event.stream, event.fresh), (Stream::JointStates, false));
        assert!(event.describe().contains("no joint_states for 10"), "{}", event.describe());
        assert!(cell.resume().unwrap_err().to_string().contains("joint_states is stale"));
    }

    #[test]
    fn speed_scaling_scales_the_command_within_the_limit() {
        let mut full = cell();
        let mut scaled = cell();
        scaled.push(Input::SpeedScaling { arrival: 0.0, fraction: 0.25 });
        for cell in [&mut full, &mut scaled] {
            run(cell, 0.0, 0.2);
            cell.resume().unwrap();
            run(cell, 0.2, 0.6);
        }
        let (a, b) = (full.command().amax(), scaled.command().amax());
        assert!(a > 1e-4 && b > 0.0, "{a} {b}");
        assert!(b <= 0.25 * 0.3 * std::f64::consts::PI + 1e-12, "the limit scales: {b}");
        assert!(b < a, "{b} < {a}");
        scaled.push(Input::SpeedScaling { arrival: 0.6, fraction: 7.0 });
        assert_eq!(scaled.speed_scaling(), 1.0, "clamped to a fraction");
    }

    #[test]
    fn a_flange_frame_wrench_is_turned_into_the_base_frame() {
        let mut cell = cell();
        feed(&mut cell, 0.0, Vector3::zeros());
        let f = Vector3::new(0.0, 0.0, 10.0);
        cell.push(Input::Wrench { arrival: 0.0, force: f, in_base_frame: false });
        let q = Joints::from_row_slice(&START_Q);
        let expected = cell.controller.robot().forward_tcp(&q, cell.tcp_offset_m).tool().rotation * f;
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
}
