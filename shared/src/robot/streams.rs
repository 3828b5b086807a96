//! What the real cell hears and what holds it: the streams it depends on
//! and their freshness limits, the UR driver's robot and safety modes, the
//! inputs with their checks ([`Input::check`]: a value the robot cannot
//! have is dropped), and the [`SafetyEvent`] each change of a cause raises.
//! [`RealCell`](crate::robot::real_cell::RealCell) acts on them.

use std::sync::Arc;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::robot::fusion::Detection;
use crate::robot::ur5e::{JOINT_LIMITS_RAD, Joints, MAX_JOINT_SPEED_RAD_S};

/// Joint states older than this hold the robot (s).
pub const JOINT_STATES_STALE_S: f64 = 0.1;
/// A wrench older than this holds the robot (s).
pub const WRENCH_STALE_S: f64 = 0.1;
/// A wrist track older than this holds the robot (s): the core's limit for
/// tracking it at all.
use crate::robot::core::WRIST_STALE_S;
/// Speed scaling older than this holds the robot (s): the driver's
/// broadcaster publishes it at 100 Hz.
pub const SPEED_SCALING_STALE_S: f64 = 0.5;

/// A controller check older than this holds the robot (s): the node checks
/// four times a second, so a resume never rests on an older check.
pub const CONTROLLER_CHECK_STALE_S: f64 = 1.0;

/// The force-torque sensor's range, each axis (N): the UR5e datasheet's
/// 50 N. A reading beyond it is saturated or broken, so it is dropped.
pub const FORCE_RANGE_N: f64 = 50.0;

/// A measured joint speed beyond this is impossible (rad/s): a quarter over
/// the UR5e's 180 °/s, for the measurement's noise.
pub const MAX_MEASURED_SPEED_RAD_S: f64 = 1.25 * MAX_JOINT_SPEED_RAD_S;

/// A wrist further than this from the robot's base is no wrist (m).
pub const MAX_WRIST_DISTANCE_M: f64 = 5.0;

/// What holds the robot, and so what a safety message is about: an input
/// stream whose freshness the robot's motion depends on, the robot's own
/// state, or Tandem's. Every variant is a cause the cell keeps a state for,
/// so [`HoldCause::index`] is total: arrays of causes are indexed by it,
/// in the order resume checks them (declaration order, [`HoldCause::ALL`]).
/// The wire name of the type stays `Stream` (the JSON Schemas of recorded
/// sessions).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    strum::IntoStaticStr,
    strum::VariantArray,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
#[schemars(rename = "Stream")]
pub enum HoldCause {
    /// Tandem's control loop (a panic in a control step).
    ControlLoop,
    /// Tandem's ROS 2 node (its thread failed).
    RosNode,
    /// Tandem is stopping (SIGTERM, Ctrl-C).
    Shutdown,
    JointStates,
    Wrench,
    Wrist,
    SpeedScaling,
    /// The driver's `robot_program_running` (the External Control program).
    RobotProgram,
    /// The driver's robot mode (RUNNING to move).
    RobotMode,
    /// The driver's safety mode (NORMAL or REDUCED to move).
    SafetyMode,
    /// The command controller's check (`list_controllers`, its subscriber).
    Controller,
}

impl HoldCause {
    /// Every cause, in the order resume checks them (strum's list of the
    /// variants, in declaration order).
    pub const ALL: &'static [HoldCause] = <HoldCause as strum::VariantArray>::VARIANTS;
    /// How many causes there are: the length of an array indexed by them.
    pub const COUNT: usize = HoldCause::ALL.len();
    /// The streams that go stale when silent, in the order resume checks them.
    pub const FRESHNESS: [HoldCause; 4] =
        [HoldCause::JointStates, HoldCause::Wrench, HoldCause::Wrist, HoldCause::SpeedScaling];
    /// The robot's own state: while one of these holds, the robot itself
    /// stops the arm (it brakes and ignores commands).
    pub const ROBOT_STATE: [HoldCause; 3] = [HoldCause::RobotProgram, HoldCause::RobotMode, HoldCause::SafetyMode];

    /// How long the stream may stay silent (s); `None` for the driver's
    /// state (published on change) and Tandem's own causes.
    pub fn limit_s(self) -> Option<f64> {
        match self {
            HoldCause::JointStates => Some(JOINT_STATES_STALE_S),
            HoldCause::Wrench => Some(WRENCH_STALE_S),
            HoldCause::Wrist => Some(WRIST_STALE_S),
            HoldCause::SpeedScaling => Some(SPEED_SCALING_STALE_S),
            _ => None,
        }
    }

    /// The serde tag.
    pub fn as_str(self) -> &'static str {
        self.into()
    }

    /// The cause's place in [`HoldCause::ALL`]: defined for every cause.
    pub fn index(self) -> usize {
        self as usize
    }
}

/// What holds the robot for one cause, as a value: the cell checks every
/// cause every period, and a value allocates nothing. [`std::fmt::Display`]
/// says it for people, only when a message or a refusal needs it.
#[derive(Debug, Clone, PartialEq)]
pub enum HoldReason {
    /// A stream never heard since the start.
    NeverHeard(HoldCause),
    /// A stream silent for longer than its limit.
    Stale {
        cause: HoldCause,
        silent_s: f64,
        limit_s: f64,
    },
    ProgramStateUnknown,
    ProgramNotRunning,
    RobotModeUnknown,
    /// A robot mode other than RUNNING.
    RobotMode(i8),
    SafetyModeUnknown,
    /// A safety mode the robot may not move in.
    SafetyMode(u8),
    ControllerUnchecked,
    /// The controller manager has not answered for `silent_s`.
    ControllerSilent {
        silent_s: f64,
    },
    /// What the last controller check found wrong.
    Controller(Arc<str>),
    /// A fault of Tandem's own; it never clears.
    Fault(Arc<str>),
}

impl std::fmt::Display for HoldReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            HoldReason::NeverHeard(cause) => write!(f, "no {} yet", cause.as_str()),
            HoldReason::Stale { cause, silent_s, limit_s } => write!(
                f,
                "{} is stale (silent {:.0} ms, limit {:.0} ms)",
                cause.as_str(),
                silent_s * 1e3,
                limit_s * 1e3
            ),
            HoldReason::ProgramStateUnknown => {
                f.write_str("the robot program's state is not known yet (robot_program_running)")
            }
            HoldReason::ProgramNotRunning => f.write_str("the robot program (External Control) is not running"),
            HoldReason::RobotModeUnknown => f.write_str("the robot mode is not known yet"),
            HoldReason::RobotMode(mode) => {
                write!(f, "the robot mode is {} ({mode}), not RUNNING", robot_mode_name(*mode))
            }
            HoldReason::SafetyModeUnknown => f.write_str("the safety mode is not known yet"),
            HoldReason::SafetyMode(mode) => write!(f, "the safety mode is {} ({mode})", safety_mode_name(*mode)),
            HoldReason::ControllerUnchecked => f.write_str("the command controller has not been checked yet"),
            HoldReason::ControllerSilent { silent_s } => write!(
                f,
                "the controller manager has not answered for {silent_s:.1} s (limit {CONTROLLER_CHECK_STALE_S} s)"
            ),
            HoldReason::Controller(problem) | HoldReason::Fault(problem) => f.write_str(problem),
        }
    }
}

/// The UR robot modes (`ur_dashboard_msgs/msg/RobotMode`) by name.
pub fn robot_mode_name(mode: i8) -> &'static str {
    match mode {
        -1 => "NO_CONTROLLER",
        0 => "DISCONNECTED",
        1 => "CONFIRM_SAFETY",
        2 => "BOOTING",
        3 => "POWER_OFF",
        4 => "POWER_ON",
        5 => "IDLE",
        6 => "BACKDRIVE",
        7 => "RUNNING",
        8 => "UPDATING_FIRMWARE",
        _ => "unknown",
    }
}

/// `ur_dashboard_msgs/msg/RobotMode.RUNNING`.
pub const ROBOT_MODE_RUNNING: i8 = 7;

/// The UR safety modes (`ur_dashboard_msgs/msg/SafetyMode`) by name.
pub fn safety_mode_name(mode: u8) -> &'static str {
    match mode {
        1 => "NORMAL",
        2 => "REDUCED",
        3 => "PROTECTIVE_STOP",
        4 => "RECOVERY",
        5 => "SAFEGUARD_STOP",
        6 => "SYSTEM_EMERGENCY_STOP",
        7 => "ROBOT_EMERGENCY_STOP",
        8 => "VIOLATION",
        9 => "FAULT",
        10 => "VALIDATE_JOINT_ID",
        11 => "UNDEFINED_SAFETY_MODE",
        12 => "AUTOMATIC_MODE_SAFEGUARD_STOP",
        13 => "SYSTEM_THREE_POSITION_ENABLING_STOP",
        _ => "unknown",
    }
}

/// `ur_dashboard_msgs/msg/SafetyMode.NORMAL` and `REDUCED`: the modes the
/// robot may move in.
pub const SAFETY_MODES_THAT_MOVE: [u8; 2] = [1, 2];

/// A change in what holds the robot: an input stream went stale or came
/// back, the robot's state stopped or allowed motion, Tandem faulted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct SafetyEvent {
    /// Session time (s).
    pub t: f64,
    pub stream: HoldCause,
    /// `false`: this holds the robot now. `true`: it has cleared (the hold
    /// stays until the operator resumes).
    pub fresh: bool,
    /// Time since the stream's last message, when it went stale (s); `None`
    /// if it never sent one, or for a cause that is not a stream's silence.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub silent_s: Option<f64>,
    /// What is wrong, for a cause that is not a stream's silence.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<String>,
}

impl SafetyEvent {
    /// One sentence for people.
    pub fn describe(&self) -> String {
        let name = self.stream.as_str();
        match (self.fresh, self.silent_s, &self.detail, self.stream.limit_s()) {
            (true, ..) => format!("{name} is fine again; the robot stays held until the operator resumes"),
            (false, _, Some(detail), _) => format!("{detail}: the robot is held"),
            (false, Some(s), None, Some(limit)) => {
                format!("no {name} for {:.0} ms (limit {:.0} ms): the robot is held", s * 1e3, limit * 1e3)
            }
            (false, ..) => format!("no {name} yet: the robot is held"),
        }
    }
}

/// One message from the robot or the cameras, with its arrival time.
#[derive(Debug, Clone, PartialEq)]
pub enum Input {
    /// Joint positions and velocities in Tandem's joint order (rad, rad/s).
    Joints { arrival: f64, q: Joints, qd: Joints },
    /// The force at the tool (N), in the base frame or the flange's.
    Wrench { arrival: f64, force: Vector3<f64>, in_base_frame: bool },
    /// The driver's speed scaling, a fraction.
    SpeedScaling { arrival: f64, fraction: f64 },
    /// A camera's wrist detection, in the base frame.
    Wrist { arrival: f64, detection: Detection },
    /// The driver's `robot_program_running`.
    ProgramRunning { arrival: f64, running: bool },
    /// The driver's robot mode (`ur_dashboard_msgs/msg/RobotMode`).
    RobotMode { arrival: f64, mode: i8 },
    /// The driver's safety mode (`ur_dashboard_msgs/msg/SafetyMode`).
    SafetyMode { arrival: f64, mode: u8 },
    /// A check of the command controller: `None` when it is active and
    /// hears Tandem, else what is wrong.
    Controller { arrival: f64, problem: Option<String> },
}

/// Why an input was dropped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{what}: {value} is {problem}")]
pub struct InputError {
    pub what: &'static str,
    pub value: String,
    pub problem: &'static str,
}

impl Input {
    pub(crate) fn arrival(&self) -> f64 {
        match *self {
            Input::Joints { arrival, .. }
            | Input::Wrench { arrival, .. }
            | Input::SpeedScaling { arrival, .. }
            | Input::Wrist { arrival, .. }
            | Input::ProgramRunning { arrival, .. }
            | Input::RobotMode { arrival, .. }
            | Input::SafetyMode { arrival, .. }
            | Input::Controller { arrival, .. } => arrival,
        }
    }

    /// The cause the input informs.
    pub fn cause(&self) -> HoldCause {
        match self {
            Input::Joints { .. } => HoldCause::JointStates,
            Input::Wrench { .. } => HoldCause::Wrench,
            Input::SpeedScaling { .. } => HoldCause::SpeedScaling,
            Input::Wrist { .. } => HoldCause::Wrist,
            Input::ProgramRunning { .. } => HoldCause::RobotProgram,
            Input::RobotMode { .. } => HoldCause::RobotMode,
            Input::SafetyMode { .. } => HoldCause::SafetyMode,
            Input::Controller { .. } => HoldCause::Controller,
        }
    }

    /// Whether the input can be true: finite, joints inside their limits at
    /// speeds the arm can reach, forces inside the sensor's range, a wrist
    /// within reach of the cell, speed scaling a fraction.
    pub fn check(&self) -> Result<(), InputError> {
        let bad = |what, value: String, problem| Err(InputError { what, value, problem });
        match self {
            Input::Joints { q, qd, .. } => {
                if !q.iter().chain(qd.iter()).all(|v| v.is_finite()) {
                    return bad("joint state", format!("{:?}", (q.as_slice(), qd.as_slice())), "not finite");
                }
                for (i, (lo, hi)) in JOINT_LIMITS_RAD.iter().enumerate() {
                    if !(lo - 1e-6..=hi + 1e-6).contains(&q[i]) {
                        return bad("joint state", format!("joint {i} at {} rad", q[i]), "outside its limits");
                    }
                }
                if qd.amax() > MAX_MEASURED_SPEED_RAD_S {
                    return bad("joint state", format!("{} rad/s", qd.amax()), "faster than the arm can turn");
                }
                Ok(())
            }
            Input::Wrench { force, .. } => {
                if !force.iter().all(|v| v.is_finite()) {
                    return bad("wrench", format!("{:?}", force.as_slice()), "not finite");
                }
                if force.amax() > FORCE_RANGE_N {
                    return bad("wrench", format!("{} N", force.amax()), "beyond the sensor's 50 N range");
                }
                Ok(())
            }
            Input::SpeedScaling { fraction, .. } => {
                if !(fraction.is_finite() && (0.0..=1.0 + 1e-9).contains(fraction)) {
                    return bad("speed scaling", format!("{fraction}"), "not a fraction (0-1)");
                }
                Ok(())
            }
            Input::Wrist { detection, .. } => {
                let p = detection.position;
                if !(p.coords.iter().all(|v| v.is_finite()) && detection.stamp.is_finite()) {
                    return bad("wrist point", format!("{p:?}"), "not finite");
                }
                if p.coords.norm() > MAX_WRIST_DISTANCE_M {
                    return bad("wrist point", format!("{} m from the base", p.coords.norm()), "out of the cell");
                }
                Ok(())
            }
            Input::ProgramRunning { .. }
            | Input::RobotMode { .. }
            | Input::SafetyMode { .. }
            | Input::Controller { .. } => Ok(()),
        }
    }
}
