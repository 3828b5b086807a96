//! The cell core: the loop every workcell runs, simulated ([`World`]), real
//! ([`RealCell`]) or imported from a bag (`tandem sessions import`). It
//! owns perception fusion, the 30 Hz tracking tick, the ITVT flow and its
//! call log, event dispatch, the task queue, the controller and the
//! velocity limit. What differs between cells stays outside: the simulated
//! human, cameras and score in [`World`]; input freshness, holds and the
//! position target in [`RealCell`]; the bag's messages in the import.
//!
//! Data flow of one control period (the plant calls these in this order):
//!
//! ```text
//! force sample ─────────────────────────────▶ flow.observe_force ─┐
//! camera detections ─▶ fusion                                     │ events
//! 30 Hz tick ─▶ fusion.estimate ─(fresh)─▶ flow.track ────────────┤
//!                                                                 ▼
//!             Coexistence, controller free: pop a task ◀── controller.on_event
//!                                    │
//! joints, force, mode ─▶ controller.step ─▶ velocity limit ─▶ joint velocities
//! ```
//!
//! Every call into the flow also goes into the call log (when logging),
//! which a recording keeps and what-if replay re-runs.
//!
//! Conventions, pinned here once for every cell:
//! - **The 30 Hz tick.** Live cells ([`CellCore::tick_due`]): the tick is
//!   due at the first period at or after it, and the next one is a
//!   tracking period after it on the grid; a cell that stalled for longer
//!   than a tracking period gets one late tick, and the next a period
//!   after that (never a burst of catch-up ticks). An offline import
//!   ([`CellCore::next_tick_until`]) gets every tick of the grid from 0,
//!   however sparse the bag's messages: it is not in a hurry.
//! - **Wrist freshness.** The controller gets no wrist from a tracking
//!   step older than [`WRIST_STALE_S`]. The fusion filter predicts forward
//!   and drops a track itself only `lost_after_s` (0.5 s) after its last
//!   accepted detection, so a real cell also skips the tracking step when
//!   its newest camera detection is older than [`WRIST_STALE_S`]
//!   ([`WristGate::NewestDetection`]): silent cameras are a fault there.
//!   The simulator tracks whatever fusion estimates ([`WristGate::Fusion`]),
//!   as it did when the published figures (`tandem eval`) were made; gating
//!   it too changes them (both cameras of the simulator do go dark for
//!   0.3-0.5 s now and then), which is a change of the study, not of the
//!   structure.
//! - **The travel floor.** The controller travels no lower than the highest
//!   part's approach height less 1 cm.
//!
//! [`World`]: crate::sim::world::World
//! [`RealCell`]: crate::robot::real_cell::RealCell

use nalgebra::{Point3, Vector3};

use crate::flow::calls::FlowInput;
use crate::flow::cell::Region;
use crate::flow::itvt::{ConfigError, Event, Itvt, ItvtConfig, Mode};
use crate::flow::thresholds::{FieldError, Thresholds};
use crate::hit::tracker::{Observation, TrackError};
use crate::robot::controller::{ControlInput, Controller};
use crate::robot::fusion::{Detection, WristEstimate, WristFusion};
use crate::robot::ur5e::{Joints, Kinematics, Ur5e};
use crate::robot::workcell::{RobotConfig, Workcell};

/// The control period (s): the UR5e's 500 Hz.
pub const CONTROL_PERIOD_S: f64 = 1.0 / 500.0;
/// The tracking period (s): 30 Hz.
pub const TRACKING_PERIOD_S: f64 = 1.0 / 30.0;
/// A wrist whose newest camera detection is older than this is not tracked
/// nor given to the controller (s).
pub const WRIST_STALE_S: f64 = 0.3;

/// Whether a tracking step needs a fresh camera detection (see the module
/// doc's "Wrist freshness").
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum WristGate {
    /// Track whatever the fusion filter estimates (the simulator).
    Fusion,
    /// Track only while the newest detection is younger than
    /// [`WRIST_STALE_S`] (real and imported cameras).
    NewestDetection,
}

/// The robot's state in one control period, as the plant measured or
/// simulated it.
#[derive(Debug, Clone, Copy)]
pub struct RobotState<'a> {
    pub q: &'a Joints,
    /// Kinematics at `q`, with the tool point.
    pub kinematics: &'a Kinematics,
    /// External force at the tool (N, base frame).
    pub force: Vector3<f64>,
    /// The driver's speed scaling as a fraction (1 in simulation).
    pub speed_scaling: f64,
}

/// One cell's fusion, flow and controller.
#[derive(Debug, Clone)]
pub struct CellCore {
    regions: Vec<Region>,
    robot: RobotConfig,
    part_top_z: f64,
    /// The flow's configuration (its thresholds the current ones); `None`
    /// for the baselines, which track nothing.
    config: Option<ItvtConfig>,
    flow: Option<Itvt>,
    /// Every call into the flow since the last take, while logging.
    calls: Option<Vec<FlowInput>>,
    fusion: WristFusion,
    gate: WristGate,
    /// When the newest camera detection reached the core (s).
    newest_detection: Option<f64>,
    /// The last tracking step's time and fused wrist.
    fused_wrist: Option<(f64, Point3<f64>)>,
    next_tick_t: f64,
    controller: Controller,
    /// The flow's events since the last take.
    events: Vec<Event>,
}

impl CellCore {
    /// A core for `cell` (in the base frame: [`Workcell::in_base_frame`]),
    /// with a flow when `config` is given.
    pub fn new(cell: &Workcell, config: Option<ItvtConfig>, gate: WristGate) -> Result<Self, ConfigError> {
        let flow = config.clone().map(Itvt::new).transpose()?;
        let part_top_z = cell.region.iter().find(|r| r.is_task()).map_or(0.0, |r| r.center.z);
        Ok(CellCore {
            regions: cell.region.clone(),
            robot: cell.robot,
            part_top_z,
            config,
            flow,
            calls: None,
            fusion: WristFusion::new(cell.fusion),
            gate,
            newest_detection: None,
            fused_wrist: None,
            next_tick_t: 0.0,
            controller: new_controller(&cell.robot, &cell.region),
            events: Vec::new(),
        })
    }

    /// Starts the call log with the flow's configuration (a core without a
    /// flow logs nothing).
    pub fn log_calls(&mut self) {
        if let Some(config) = &self.config {
            self.calls = Some(vec![FlowInput::Start { config: config.clone() }]);
        }
    }

    /// The calls logged since the last take (empty unless logging).
    pub fn take_calls(&mut self) -> Vec<FlowInput> {
        self.calls.as_mut().map(std::mem::take).unwrap_or_default()
    }

    fn log(&mut self, call: FlowInput) {
        if let Some(calls) = &mut self.calls {
            calls.push(call);
        }
    }

    /// A new trial: the flow and the controller start over, and the log
    /// says so. Fusion keeps its track: the sensors did not restart.
    pub fn restart(&mut self) -> Result<(), ConfigError> {
        self.switch_flow(self.config.clone())
    }

    /// Another system's flow (`None`: the Cooperation baseline's, none),
    /// from a new trial: as [`CellCore::restart`], with `config` from now
    /// on. The log starts again with it.
    pub fn switch_flow(&mut self, config: Option<ItvtConfig>) -> Result<(), ConfigError> {
        let flow = config.clone().map(Itvt::new).transpose()?;
        self.config = config;
        self.flow = flow;
        self.controller = new_controller(&self.robot, &self.regions);
        if let (Some(calls), Some(config)) = (&mut self.calls, &self.config) {
            calls.push(FlowInput::Start { config: config.clone() });
        }
        Ok(())
    }

    /// Replaces the flow's thresholds from the next tracking step, at `t`.
    pub fn set_thresholds(&mut self, t: f64, thresholds: Thresholds) -> Result<(), FieldError> {
        match &mut self.flow {
            Some(flow) => flow.set_thresholds(thresholds)?,
            None => thresholds.validate()?,
        }
        if let Some(config) = &mut self.config {
            config.thresholds = thresholds;
        }
        self.log(FlowInput::Thresholds { t, thresholds });
        Ok(())
    }

    /// One force magnitude at `t` (N); a non-finite one is not a force.
    pub fn observe_force(&mut self, t: f64, force_n: f64) -> Result<(), TrackError> {
        let Some(flow) = &mut self.flow else { return Ok(()) };
        if !force_n.is_finite() {
            return Ok(());
        }
        flow.observe_force(t, force_n, &mut self.events)?;
        self.log(FlowInput::Force { t, force_n });
        Ok(())
    }

    /// A camera's detection, which reached the cell at `arrival_s`.
    pub fn add_detection(&mut self, detection: Detection, arrival_s: f64) {
        self.newest_detection = Some(self.newest_detection.map_or(arrival_s, |t| t.max(arrival_s)));
        self.fusion.add(detection);
    }

    /// When the newest camera detection reached the core (s): the clock of
    /// the wrist's stale gate, and of a real cell's wrist freshness hold.
    pub fn newest_detection(&self) -> Option<f64> {
        self.newest_detection
    }

    /// Live cells: whether the 30 Hz tick is due at `t` (then it is taken).
    pub fn tick_due(&mut self, t: f64) -> bool {
        if t + 1e-12 < self.next_tick_t {
            return false;
        }
        // On time, the grid holds; after a stall longer than a period, the
        // tick comes once, now, and the next one a period later.
        self.next_tick_t = if t >= self.next_tick_t + TRACKING_PERIOD_S {
            t + TRACKING_PERIOD_S
        } else {
            self.next_tick_t + TRACKING_PERIOD_S
        };
        true
    }

    /// Offline cells: the next tick of the 30 Hz grid at or before `t`, if
    /// any (then it is taken). `f64::INFINITY` takes the next one.
    pub fn next_tick_until(&mut self, t: f64) -> Option<f64> {
        (self.next_tick_t <= t).then(|| {
            let tick = self.next_tick_t;
            self.next_tick_t += TRACKING_PERIOD_S;
            tick
        })
    }

    /// The tracking step at tick `t`: the fused wrist, while fresh, to the
    /// flow (with the end-effector, when known). Returns the estimate used.
    pub fn track(&mut self, t: f64, end_effector: Option<Point3<f64>>) -> Result<Option<WristEstimate>, TrackError> {
        let Some(estimate) = self.fusion.estimate(t) else { return Ok(None) };
        let stale = self.newest_detection.is_none_or(|at| t - at > WRIST_STALE_S);
        if self.gate == WristGate::NewestDetection && stale {
            return Ok(None);
        }
        self.fused_wrist = Some((t, estimate.position));
        if let Some(flow) = &mut self.flow {
            let obs = Observation { t, wrist: estimate.position, end_effector };
            flow.track(&obs, &mut self.events)?;
            self.log(FlowInput::Track { t, wrist: estimate.position, end_effector });
        }
        Ok(Some(estimate))
    }

    /// The flow's events since the last take, for the plant to look at
    /// before [`CellCore::dispatch_events`].
    pub fn events(&self) -> &[Event] {
        &self.events
    }

    /// Hands the events to the controller (the tool at `tool`).
    pub fn dispatch_events(&mut self, tool: &Point3<f64>) {
        for event in &self.events {
            self.controller.on_event(event, tool, self.part_top_z);
        }
    }

    /// The events since the last take.
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    /// The controller takes the next queued task when it is free, pushing
    /// with the error `push_error` draws (m, x and y; asked only when a task
    /// is taken, so a random draw happens only then). Returns the mode to
    /// control in: the flow's, or Guidance without a flow.
    pub fn serve_queue(&mut self, t: f64, push_error: impl FnOnce() -> [f64; 2]) -> Mode {
        let Some(flow) = &mut self.flow else { return Mode::Guidance };
        if flow.mode() == Mode::Coexistence
            && self.controller.current_push().is_none()
            && let Some(region) = flow.pop_task()
        {
            let r = self.regions.iter().position(|x| x.name == region.name).expect("a region of the cell");
            self.log(FlowInput::PopTask { t });
            self.controller.queue_push(r, self.regions[r].center, push_error());
        }
        self.mode()
    }

    /// One period of the controller at `t`, after the velocity limit
    /// (rad/s). The wrist is the fused one, while fresh.
    pub fn control(&mut self, t: f64, robot: &RobotState, mode: Mode) -> Joints {
        let input = ControlInput {
            dt_s: CONTROL_PERIOD_S,
            q: robot.q,
            kinematics: robot.kinematics,
            wrist: self.fused_wrist(t),
            force: robot.force,
            mode,
            speed_scaling: robot.speed_scaling,
        };
        self.controller.step(&input)
    }

    /// The fused wrist at `t`, while its tracking step is fresh.
    pub fn fused_wrist(&self, t: f64) -> Option<Point3<f64>> {
        self.fused_wrist.filter(|(at, _)| t - at < WRIST_STALE_S).map(|(_, p)| p)
    }

    /// The last tracking step's time and fused wrist, however old.
    pub fn last_track(&self) -> Option<(f64, Point3<f64>)> {
        self.fused_wrist
    }

    /// The mode the flow is in (Guidance without a flow).
    pub fn mode(&self) -> Mode {
        self.flow.as_ref().map_or(Mode::Guidance, Itvt::mode)
    }

    /// The flow, for cells that track intentions.
    pub fn flow(&self) -> Option<&Itvt> {
        self.flow.as_ref()
    }

    pub fn regions(&self) -> &[Region] {
        &self.regions
    }

    /// The arm's kinematics.
    pub fn arm(&self) -> &Ur5e {
        self.controller.robot()
    }

    /// The kinematics at `q`, with the tool point.
    pub fn kinematics(&self, q: &Joints) -> Kinematics {
        self.arm().forward_tcp(q, self.robot.motion.tcp_offset_m)
    }

    /// The robot's configuration (limits, motion, push).
    pub fn robot(&self) -> &RobotConfig {
        &self.robot
    }
}

/// The controller of a cell's robot, with the travel floor above its parts.
fn new_controller(robot: &RobotConfig, regions: &[Region]) -> Controller {
    let mut controller = Controller::new(*robot, CONTROL_PERIOD_S);
    let highest_part = regions.iter().filter(|r| r.is_task()).map(|r| r.center.z).fold(f64::NEG_INFINITY, f64::max);
    controller.set_travel_floor(highest_part + robot.push.approach_height_m - 0.01);
    controller
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::itvt::Flow;

    fn core() -> CellCore {
        let cell = Workcell::default().in_base_frame();
        let config = ItvtConfig { flow: Flow::HitItvt, ..ItvtConfig::new(cell.region.clone()) };
        CellCore::new(&cell, Some(config), WristGate::NewestDetection).unwrap()
    }

    #[test]
    fn a_live_tick_comes_once_after_a_stall_and_an_offline_one_catches_up() {
        let mut live = core();
        assert!(live.tick_due(0.0));
        assert!(!live.tick_due(0.02));
        assert!(live.tick_due(1.0), "late, once");
        assert!(!live.tick_due(1.002), "no burst of catch-up ticks");
        assert!(live.tick_due(1.0 + TRACKING_PERIOD_S));

        let mut offline = core();
        let ticks: Vec<f64> = std::iter::from_fn(|| offline.next_tick_until(0.1)).collect();
        assert_eq!(ticks.len(), 4, "0, 1/30, 2/30 and 3/30 s: {ticks:?}");
        assert!(offline.next_tick_until(0.1).is_none());
        assert_eq!(offline.next_tick_until(f64::INFINITY), Some(4.0 * TRACKING_PERIOD_S));
    }

    #[test]
    fn a_wrist_without_new_detections_goes_stale() {
        let mut core = core();
        let detection = |stamp| Detection {
            camera: 0,
            stamp,
            position: Point3::new(0.4, 0.0, 0.9),
            covariance: nalgebra::Matrix3::identity() * 1e-4,
        };
        let ee = Some(Point3::new(0.5, 0.2, 0.3));
        core.add_detection(detection(0.0), 0.0);
        assert!(core.track(0.0, ee).unwrap().is_some());
        assert!(core.fused_wrist(0.1).is_some());
        assert!(core.track(0.2, ee).unwrap().is_some(), "the estimate coasts while fresh");
        assert!(core.track(0.35, ee).unwrap().is_none(), "no detection for 0.35 s: stale");
        assert!(core.fused_wrist(0.55).is_none(), "and the controller gets no wrist");
        let calls = {
            core.log_calls();
            core.add_detection(detection(0.6), 0.6);
            core.track(0.6, ee).unwrap();
            core.take_calls()
        };
        assert!(matches!(calls.as_slice(), [FlowInput::Start { .. }, FlowInput::Track { .. }]), "{calls:?}");
    }
}
