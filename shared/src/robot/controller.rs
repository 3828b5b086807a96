//! The robot's controllers (paper Sec. V-B): the Coexistence module (queued
//! pushes, force-controlled, with a repulsive field around the wrist) and
//! the Cooperation module (an attractive field towards the wrist, admittance
//! control under the hand, the recovery push at release). The same code
//! drives the simulated and the real UR5e.
//!
//! Data flow: mode and events from the ITVT flow, the fused wrist, the
//! sensed force, joint positions → [`Controller::step`] (500 Hz) → DLS →
//! running mean → [`VelocityLimit`] → joint velocity command.
//!
//! Every command leaves through the velocity limit, last, whatever the
//! controller asked for.
//!
//! *Chosen:* a push that has reached its part (descending or retracting) is
//! finished even if cooperation is detected meanwhile; one still travelling
//! is suspended and resumed when coexistence returns.

use std::collections::VecDeque;

use nalgebra::{Point3, Vector3, Vector6};
use serde::{Deserialize, Serialize};

use crate::flow::cell::Region;
use crate::flow::itvt::{Event, EventKind, Flow, ItvtConfig, Mode};
use crate::flow::thresholds::Thresholds;
use crate::robot::safety::VelocityLimit;
use crate::robot::ur5e::{Joints, Kinematics, Ur5e, tool_down, twist_towards};
use crate::robot::workcell::RobotConfig;

/// The four systems of the paper's study (Sec. VI-A). Every cell runs
/// one, the simulated and the real alike, and `tandem serve` switches
/// between them (`set_system`); the default is the paper's, HIT-ITVT, which
/// is also what sessions recorded before the system was named ran.
#[derive(
    Debug,
    Clone,
    Copy,
    Default,
    PartialEq,
    Eq,
    Hash,
    Serialize,
    Deserialize,
    PartialOrd,
    Ord,
    strum::IntoStaticStr,
    strum::EnumString,
    schemars::JsonSchema,
)]
#[serde(rename_all = "kebab-case")]
#[strum(serialize_all = "kebab-case")]
pub enum System {
    /// Low-level tracking only: one push per part, no recovery.
    Coexistence,
    /// Admittance only: the human guides every push.
    Cooperation,
    /// HIT with the IT tree alone.
    HitIt,
    /// HIT with IT and VT trees: the paper's system.
    #[default]
    HitItvt,
}

impl System {
    pub const ALL: [System; 4] = [System::Coexistence, System::Cooperation, System::HitIt, System::HitItvt];

    /// The decision flow the system runs, if it tracks intentions at all.
    pub fn flow(self) -> Option<Flow> {
        match self {
            System::Coexistence => Some(Flow::TaskOnly),
            System::Cooperation => None,
            System::HitIt => Some(Flow::HitIt),
            System::HitItvt => Some(Flow::HitItvt),
        }
    }

    /// The serde tag.
    pub fn as_str(self) -> &'static str {
        self.into()
    }

    /// HIT-IT or HIT-ITVT: the systems that recover failures by hand
    /// guidance, and so have recoveries and abnormal events to count.
    pub fn is_hit(self) -> bool {
        matches!(self, System::HitIt | System::HitItvt)
    }

    /// The name people read, as the paper writes it.
    pub fn label(self) -> &'static str {
        match self {
            System::Coexistence => "Coexistence",
            System::Cooperation => "Cooperation",
            System::HitIt => "HIT-IT",
            System::HitItvt => "HIT-ITVT",
        }
    }

    /// The decision flow's configuration for this system over `regions`
    /// (base frame), with `thresholds`; `None` for the Cooperation
    /// baseline, which tracks nothing. Every cell builds its flow here.
    pub fn flow_config(self, regions: Vec<Region>, thresholds: Thresholds) -> Option<ItvtConfig> {
        self.flow().map(|flow| ItvtConfig { thresholds, flow, ..ItvtConfig::new(regions) })
    }
}

/// What the controller needs from one control period.
#[derive(Debug, Clone, Copy)]
pub struct ControlInput<'a> {
    pub dt_s: f64,
    pub q: &'a Joints,
    /// Kinematics at `q`, with the tool point.
    pub kinematics: &'a Kinematics,
    /// The fused wrist, when the track is fresh.
    pub wrist: Option<Point3<f64>>,
    /// External force at the tool (N, base frame).
    pub force: Vector3<f64>,
    /// The ITVT mode (`Guidance` always for the Cooperation baseline).
    pub mode: Mode,
    /// The robot driver's speed scaling (1 in simulation).
    pub speed_scaling: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum PushPhase {
    /// Travel to above the part.
    Above,
    /// Straight down until the contact force completes the push.
    Descend,
    /// Back up to the approach height.
    Retract,
}

/// A push under way.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Push {
    /// The region index, or `None` for a push where the human left the tool.
    pub region: Option<usize>,
    /// Where the tool presses (m, base frame): the part's top plus the
    /// push's error in x and y.
    pub target: Point3<f64>,
    phase: PushPhase,
}

impl Push {
    /// The phase, in a word (for displays and logs).
    pub fn phase_name(&self) -> &'static str {
        match self.phase {
            PushPhase::Above => "above",
            PushPhase::Descend => "descend",
            PushPhase::Retract => "retract",
        }
    }
}

/// The controller of one robot.
#[derive(Debug, Clone)]
pub struct Controller {
    robot: Ur5e,
    config: RobotConfig,
    limit: VelocityLimit,
    push: Option<Push>,
    /// A push interrupted by an approach, resumed in coexistence.
    suspended: Option<Push>,
    /// Pushes waiting to start (regions, with their planned targets).
    pending: VecDeque<Push>,
    admittance_velocity: Vector3<f64>,
    smoothing: RunningMean,
    /// Lowest height of the tool outside a push's descent (m).
    travel_floor_z: f64,
}

impl Controller {
    pub fn new(config: RobotConfig, control_period_s: f64) -> Self {
        let window = (config.motion.smoothing_window_s / control_period_s).round().max(1.0) as usize;
        Controller {
            robot: Ur5e::default(),
            limit: config.limit,
            config,
            push: None,
            suspended: None,
            pending: VecDeque::new(),
            admittance_velocity: Vector3::zeros(),
            smoothing: RunningMean::new(window),
            travel_floor_z: f64::NEG_INFINITY,
        }
    }

    /// Keeps the tool at least `z` high except while it descends onto a part:
    /// the fields must never drive it into the table or the parts.
    pub fn set_travel_floor(&mut self, z: f64) {
        self.travel_floor_z = z;
    }

    pub fn robot(&self) -> &Ur5e {
        &self.robot
    }

    /// The push under way, if any.
    pub fn current_push(&self) -> Option<&Push> {
        self.push.as_ref()
    }

    /// Queues an autonomous push at `part_top`, displaced by `error_xy`.
    pub fn queue_push(&mut self, region: usize, part_top: Point3<f64>, error_xy: [f64; 2]) {
        let target = part_top + Vector3::new(error_xy[0], error_xy[1], 0.0);
        self.pending.push_back(Push { region: Some(region), target, phase: PushPhase::Above });
    }

    /// Reacts to the decision flow's events.
    pub fn on_event(&mut self, event: &Event, tool: &Point3<f64>, part_top_z: f64) {
        match &event.kind {
            // A push that has reached the part is finished first; one still
            // on its way waits until coexistence resumes.
            EventKind::CooperationDetected if self.push.is_some_and(|p| p.phase == PushPhase::Above) => {
                self.suspended = self.push.take().or(self.suspended.take());
            }
            EventKind::Release { region } => {
                // The recovery push: straight down from where the human left
                // the tool (unless configured to push only over a region).
                self.admittance_velocity = Vector3::zeros();
                if region.is_some() || !self.config.push.recover_near_regions_only {
                    let target = Point3::new(tool.x, tool.y, part_top_z);
                    self.push = Some(Push { region: None, target, phase: PushPhase::Descend });
                }
            }
            EventKind::Contact { .. } => self.admittance_velocity = Vector3::zeros(),
            _ => {}
        }
    }

    /// One control period: the joint velocities to command.
    pub fn step(&mut self, input: &ControlInput) -> Joints {
        let tool = input.kinematics.tool();
        let tool_position = Point3::from(tool.translation.vector);
        let twist = match input.mode {
            Mode::Coexistence => self.coexistence(input, &tool_position),
            // A push that has reached its part ends before the approach.
            Mode::Approach if self.push.is_some() => self.coexistence(input, &tool_position),
            Mode::Approach => self.approach(input, &tool_position),
            Mode::Guidance => self.guidance(input, &tool_position),
        };
        let descending = self.push.is_some_and(|p| p.phase == PushPhase::Descend) || input.mode == Mode::Guidance;
        let twist = if descending { twist } else { self.floor_guard(twist, &tool_position) };
        let desired = self.robot.dls(input.kinematics, &twist, 0.05);
        let smoothed = self.smoothing.push(desired);
        self.limit.apply(input.q, &smoothed, input.dt_s, input.speed_scaling)
    }

    /// No downward motion below the travel floor; climb back if below it.
    fn floor_guard(&self, mut twist: Vector6<f64>, tool: &Point3<f64>) -> Vector6<f64> {
        let below = self.travel_floor_z - tool.z;
        if below >= 0.0 {
            twist[2] = twist[2].max(below * self.config.motion.servo_gain_per_s);
        }
        twist
    }

    fn servo(&self, input: &ControlInput, target: &Point3<f64>, max_speed: f64) -> Vector6<f64> {
        twist_towards(input.kinematics.tool(), target, &tool_down(), self.config.motion.servo_gain_per_s, max_speed)
    }

    fn coexistence(&mut self, input: &ControlInput, tool: &Point3<f64>) -> Vector6<f64> {
        if self.push.is_none() {
            self.push = self.suspended.take().or_else(|| self.pending.pop_front());
        }
        let motion = self.config.motion;
        let push_cfg = self.config.push;
        let Some(mut push) = self.push else {
            return self.servo(input, &motion.home, motion.max_speed_mps) + self.repulsion(input, tool);
        };
        let above = push.target + Vector3::new(0.0, 0.0, push_cfg.approach_height_m);
        let twist = match push.phase {
            PushPhase::Above => {
                if (above - tool).norm() < 0.005 {
                    push.phase = PushPhase::Descend;
                }
                self.servo(input, &above, motion.max_speed_mps) + self.repulsion(input, tool)
            }
            PushPhase::Descend => {
                // Force control: down at a set speed until the part pushes back.
                if input.force.z > push_cfg.complete_force_n {
                    push.phase = PushPhase::Retract;
                }
                let mut twist = self.servo(input, &Point3::new(push.target.x, push.target.y, tool.z), 0.05);
                twist[2] = -push_cfg.descend_speed_mps;
                twist
            }
            PushPhase::Retract => {
                if (above - tool).norm() < 0.01 {
                    self.push = None;
                    return self.servo(input, &motion.home, motion.max_speed_mps);
                }
                self.servo(input, &above, motion.max_speed_mps)
            }
        };
        self.push = Some(push);
        twist
    }

    /// The repulsive potential field (Khatib): away from the wrist, growing
    /// as `1/d - 1/d0` inside the range `d0`.
    fn repulsion(&self, input: &ControlInput, tool: &Point3<f64>) -> Vector6<f64> {
        let motion = self.config.motion;
        let Some(wrist) = input.wrist else { return Vector6::zeros() };
        let away = tool - wrist;
        let d = away.norm().max(0.02);
        if d >= motion.repulsion_range_m {
            return Vector6::zeros();
        }
        let mut v = away / d * (motion.repulsion_gain * (1.0 / d - 1.0 / motion.repulsion_range_m) / (d * d));
        if v.norm() > motion.max_speed_mps {
            v *= motion.max_speed_mps / v.norm();
        }
        Vector6::new(v.x, v.y, v.z, 0.0, 0.0, 0.0)
    }

    /// The attractive field: towards the wrist, stopping a hand's width short.
    fn approach(&mut self, input: &ControlInput, tool: &Point3<f64>) -> Vector6<f64> {
        let motion = self.config.motion;
        let Some(wrist) = input.wrist else { return self.servo(input, tool, 0.0) };
        let from_wrist = tool - wrist;
        let standoff = if from_wrist.norm() > 1e-6 { from_wrist.normalize() } else { Vector3::z() };
        let target = wrist + standoff * motion.attraction_standoff_m;
        twist_towards(
            input.kinematics.tool(),
            &target,
            &tool_down(),
            motion.attraction_gain_per_s,
            motion.attraction_max_speed_mps,
        )
    }

    /// Admittance `M dv/dt + D v = F`, with a dead band on `F`; a recovery
    /// push after a release runs as in coexistence.
    fn guidance(&mut self, input: &ControlInput, tool: &Point3<f64>) -> Vector6<f64> {
        let a = self.config.admittance;
        let magnitude = input.force.norm();
        let force = if magnitude > a.dead_band_n {
            input.force * ((magnitude - a.dead_band_n) / magnitude)
        } else {
            Vector3::zeros()
        };
        let accel = (force - self.admittance_velocity * a.damping_ns_m) / a.mass_kg;
        self.admittance_velocity += accel * input.dt_s;
        if self.admittance_velocity.norm() > a.max_speed_mps {
            self.admittance_velocity *= a.max_speed_mps / self.admittance_velocity.norm();
        }
        let mut twist = self.servo(input, tool, 0.0); // hold the tool pointing down
        twist[0] = self.admittance_velocity.x;
        twist[1] = self.admittance_velocity.y;
        twist[2] = self.admittance_velocity.z;
        twist
    }
}

/// The running mean of the last `window` joint velocity commands.
#[derive(Debug, Clone)]
pub struct RunningMean {
    window: usize,
    values: VecDeque<Joints>,
}

impl RunningMean {
    pub fn new(window: usize) -> Self {
        RunningMean { window: window.max(1), values: VecDeque::with_capacity(window.max(1)) }
    }

    pub fn push(&mut self, value: Joints) -> Joints {
        if !value.iter().all(|v| v.is_finite()) {
            return value; // the velocity limit turns it into a stop
        }
        if self.values.len() == self.window {
            self.values.pop_front();
        }
        self.values.push_back(value);
        // Re-summed each time: no drift from a running sum over long runs.
        self.values.iter().sum::<Joints>() / self.values.len() as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_system_name_is_its_serde_tag_and_parses_back() {
        for system in System::ALL {
            assert_eq!(serde_json::to_value(system).unwrap(), system.as_str());
            assert_eq!(system.as_str().parse::<System>(), Ok(system));
        }
    }

    #[test]
    fn running_mean_smooths_a_step() {
        let mut mean = RunningMean::new(4);
        let one = Joints::repeat(1.0);
        assert_eq!(mean.push(Joints::zeros()), Joints::zeros());
        assert_eq!(mean.push(one), one * 0.5);
        mean.push(one);
        mean.push(one);
        assert_eq!(mean.push(one), one);
    }

    #[test]
    fn every_system_names_its_flow() {
        assert_eq!(System::Cooperation.flow(), None);
        assert_eq!(System::Cooperation.flow_config(Vec::new(), Thresholds::default()), None);
        let thresholds = Thresholds { align_dwell_s: 2.5, ..Thresholds::default() };
        let config = System::HitIt.flow_config(Vec::new(), thresholds).unwrap();
        assert_eq!((config.flow, config.thresholds), (Flow::HitIt, thresholds));
        assert_eq!(System::default(), System::HitItvt, "what sessions before the field ran");
        assert_eq!(System::HitItvt.flow(), Some(Flow::HitItvt));
        assert_eq!(serde_json::to_string(&System::HitIt).unwrap(), r#""hit-it""#);
    }
}
