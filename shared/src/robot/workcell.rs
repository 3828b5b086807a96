//! The workcell configuration: one TOML file for the regions, the robot,
//! the cameras, the simulated human and the perception filter. Every field
//! has a default (the paper's setup), and [`Workcell::validate`] names the
//! field and its range.
//!
//! Data flow: `workcell.toml` → [`Workcell`] → the simulator, the server and
//! `tandem itvt --cell` (which reads the regions from the same file).
//!
//! Frames: positions in the file are in the *workcell* frame (the table).
//! `robot.base` places the robot in it; [`Workcell::in_base_frame`] turns the
//! whole cell into the robot base frame, where the tracker and the
//! controllers work. With the default identity base the two frames agree.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::field_error::FieldError;
use crate::flow::cell::{CellError, Region, default_regions, validate_regions};
use crate::robot::camera::{CameraConfig, CameraError};
use crate::robot::fusion::FusionParams;
use crate::robot::safety::VelocityLimit;

/// Where the robot stands, in the workcell frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct BasePose {
    #[serde(with = "crate::xyz::point")]
    #[schemars(with = "[f64; 3]")]
    pub position: Point3<f64>,
    /// Rotation about the vertical axis (degrees).
    pub yaw_deg: f64,
}

impl Default for BasePose {
    fn default() -> Self {
        BasePose { position: Point3::origin(), yaw_deg: 0.0 }
    }
}

impl BasePose {
    /// Base frame to workcell frame.
    pub fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.position.coords),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw_deg.to_radians()),
        )
    }
}

/// Admittance control for hand guidance: `M a + D v = F` (Sec. V-B).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct Admittance {
    pub mass_kg: f64,
    pub damping_ns_m: f64,
    /// Forces below this are ignored (sensor noise and the hand's weight), N.
    pub dead_band_n: f64,
    /// The fastest the tool may be guided (m/s).
    pub max_speed_mps: f64,
}

impl Default for Admittance {
    fn default() -> Self {
        Admittance { mass_kg: 11.25, damping_ns_m: 12.5, dead_band_n: 3.0, max_speed_mps: 0.5 }
    }
}

/// The push that assembles a part: force-controlled, with the paper's small
/// uniform error in its position (Sec. V-B) so that some pushes fail.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct PushConfig {
    /// Half-width of the uniform error in x and y of an autonomous push (m).
    pub error_m: f64,
    /// A push assembles the part when within this of its centre, in x and y (m).
    pub tolerance_m: f64,
    /// Contact force that ends a push (N).
    pub complete_force_n: f64,
    /// Stiffness of a part under the tool (N/m).
    pub contact_stiffness_n_m: f64,
    /// Height above the part where the descent starts (m).
    pub approach_height_m: f64,
    pub descend_speed_mps: f64,
    /// After a release the robot pushes straight down where the human left
    /// the tool, wherever that is (the paper, Sec. V-B: "the robot
    /// immediately executes a pushing action at that position"). With
    /// `true` it pushes only after a release over a task region (within the
    /// flow's `release_radius_m`), so that a tool the human moved out of its
    /// way is not pushed onto the table. Off by default, as in the paper.
    pub recover_near_regions_only: bool,
}

impl Default for PushConfig {
    fn default() -> Self {
        PushConfig {
            error_m: 0.012,
            tolerance_m: 0.009,
            complete_force_n: 15.0,
            contact_stiffness_n_m: 5000.0,
            approach_height_m: 0.08,
            descend_speed_mps: 0.04,
            recover_near_regions_only: false,
        }
    }
}

/// The Cartesian behaviours of the controllers (Sec. V-B).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct MotionConfig {
    /// Where the tool waits (m, workcell frame).
    #[serde(with = "crate::xyz::point")]
    #[schemars(with = "[f64; 3]")]
    pub home: Point3<f64>,
    /// Proportional gain of Cartesian servoing (1/s).
    pub servo_gain_per_s: f64,
    /// Fastest Cartesian speed in coexistence (m/s).
    pub max_speed_mps: f64,
    /// Repulsive field: range (m) and strength (m³/s, `v = k (1/d - 1/d0) / d²`).
    pub repulsion_range_m: f64,
    pub repulsion_gain: f64,
    /// Attractive field: gain (1/s), top speed (m/s), and how close to the
    /// wrist the tool stops (m).
    pub attraction_gain_per_s: f64,
    pub attraction_max_speed_mps: f64,
    pub attraction_standoff_m: f64,
    /// Window of the running mean of joint velocities that smooths every
    /// switch between modes (s).
    pub smoothing_window_s: f64,
    /// Tool point along the flange's z axis (m).
    pub tcp_offset_m: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig {
            home: Point3::new(0.30, 0.05, 0.30),
            servo_gain_per_s: 3.0,
            max_speed_mps: 0.4,
            repulsion_range_m: 0.20,
            repulsion_gain: 0.002,
            attraction_gain_per_s: 1.5,
            attraction_max_speed_mps: 0.20,
            attraction_standoff_m: 0.06,
            smoothing_window_s: 0.1,
            tcp_offset_m: 0.15,
        }
    }
}

/// Everything about the robot.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct RobotConfig {
    pub base: BasePose,
    pub limit: VelocityLimit,
    pub admittance: Admittance,
    pub push: PushConfig,
    pub motion: MotionConfig,
    /// Standard deviation of the force sensor's noise (N).
    pub force_noise_n: f64,
}

/// The simulated human's habits. Times are ranges `[min, max]` drawn
/// uniformly; probabilities are per occasion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct HumanParams {
    /// Where the hand rests between actions (m, workcell frame).
    #[serde(with = "crate::xyz::point")]
    #[schemars(with = "[f64; 3]")]
    pub rest: Point3<f64>,
    /// Peak speed of a reach (m/s); reaches follow minimum-jerk profiles.
    pub peak_speed_mps: f64,
    /// Speed while guiding the robot by hand (m/s).
    pub guide_speed_mps: f64,
    pub pick_s: [f64; 2],
    pub align_s: [f64; 2],
    pub realign_s: [f64; 2],
    /// Delay before a failed push is noticed (s).
    pub inspect_s: [f64; 2],
    /// How long the hand lingers when it passes near the robot (s).
    pub linger_s: [f64; 2],
    /// Chance that a reach passes by the end-effector on its way.
    pub pass_near_prob: f64,
    /// Chance that a request for help is abandoned halfway (the human
    /// goes back to fix the alignment first).
    pub change_mind_prob: f64,
    /// Chance that a good push is taken for a failed one: the human asks
    /// for help, then looks again and withdraws the request (Fig. 6a).
    pub misjudge_prob: f64,
    /// The human's reaction time to an intruding robot (s, drawn uniformly
    /// for each intrusion). Choice reaction times to a visual stimulus lie
    /// between 0.3 and 0.5 s (Welford, *Reaction Times*, Academic Press,
    /// 1980; Kosinski, "A literature review on reaction time", Clemson
    /// University, 2013): longer than a simple reaction (about 0.2 s), since
    /// the human must first judge that the robot is in the way.
    pub reaction_s: [f64; 2],
    /// How long the human waits for the robot to react before doing the
    /// push itself or giving up (s).
    pub patience_s: f64,
    /// How many times the human asks for help with a part (each for
    /// `patience_s`, reaching out afresh) before it gives the part up.
    pub requests: u32,
    /// After an alignment, how long the human gives an idle robot before
    /// concluding that it will not push on its own (s).
    pub expect_push_s: f64,
    /// Impedance of the arm holding the tool: stiffness (N/m) and damping
    /// (N s/m). Human arms hold ~200-400 N/m with enough damping to guide an
    /// admittance-controlled robot without oscillating.
    pub grip_stiffness_n_m: f64,
    pub grip_damping_ns_m: f64,
    /// The arm's stiffness while placing the tool the last few millimetres
    /// (N/m). People co-contract their muscles for precise positioning,
    /// which raises the arm's endpoint stiffness two- to fourfold (Gomi and
    /// Osu, J. Neurosci. 18(21), 1998; Burdet et al., Nature 414, 2001).
    /// Against the admittance's dead band it sets how far from the hand the
    /// tool stops: dead band / stiffness.
    pub precision_stiffness_n_m: f64,
    /// The pull with which a grab starts (N).
    pub grab_force_n: f64,
    /// Largest force the hand applies (N).
    pub max_force_n: f64,
    /// Standard deviation of where the hand places the tool for a recovery (m).
    pub placement_error_m: f64,
}

impl Default for HumanParams {
    fn default() -> Self {
        HumanParams {
            rest: Point3::new(0.75, 0.25, 0.20),
            peak_speed_mps: 0.7,
            guide_speed_mps: 0.2,
            pick_s: [0.8, 1.6],
            align_s: [3.0, 4.5],
            realign_s: [2.6, 3.4],
            inspect_s: [0.5, 1.2],
            linger_s: [0.6, 1.0],
            pass_near_prob: 0.12,
            change_mind_prob: 0.2,
            misjudge_prob: 0.1,
            reaction_s: [0.3, 0.5],
            patience_s: 8.0,
            requests: 3,
            expect_push_s: 2.5,
            grip_stiffness_n_m: 250.0,
            grip_damping_ns_m: 40.0,
            precision_stiffness_n_m: 800.0,
            grab_force_n: 26.0,
            max_force_n: 45.0,
            placement_error_m: 0.002,
        }
    }
}

/// The whole workcell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct Workcell {
    pub region: Vec<Region>,
    pub robot: RobotConfig,
    pub camera: Vec<CameraConfig>,
    pub human: HumanParams,
    pub fusion: FusionParams,
    /// The longest a simulated trial may run before it counts as unfinished (s).
    pub max_trial_s: f64,
}

impl Default for Workcell {
    fn default() -> Self {
        Workcell {
            region: default_regions(),
            robot: RobotConfig { force_noise_n: 0.3, ..RobotConfig::default() },
            camera: default_cameras(),
            human: HumanParams::default(),
            fusion: FusionParams::default(),
            max_trial_s: 400.0,
        }
    }
}

/// The paper's two views: top-down and side (Sec. V-A, Fig. 6).
pub fn default_cameras() -> Vec<CameraConfig> {
    let camera = |name: &str, position: [f64; 3], look_at: [f64; 3]| CameraConfig {
        name: name.into(),
        position: Point3::from(position),
        look_at: Point3::from(look_at),
        noise_m: Vector3::new(0.004, 0.004, 0.010),
        latency_s: 0.05,
        latency_jitter_s: 0.008,
        dropout: 0.03,
        outlier: 0.01,
        rate_hz: 30.0,
        link_radius_m: 0.05,
        orientation: None,
    };
    vec![camera("top", [0.55, 0.0, 1.6], [0.55, 0.0, 0.0]), camera("side", [0.55, 1.3, 0.45], [0.55, 0.0, 0.1])]
}

/// The longest of the human's habits, and its patience (s).
const MAX_INTERVAL_S: f64 = 3600.0;

/// What is wrong with a workcell file, naming the field as the file does.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorkcellError {
    #[error(transparent)]
    Regions(#[from] CellError),
    #[error("the cell needs at least one task region (not prep)")]
    NoTaskRegion,
    #[error("camera '{camera}': {problem}")]
    Camera { camera: String, problem: CameraError },
    #[error(transparent)]
    Field(#[from] FieldError),
    /// A `[min, max]` pair of durations that is not one.
    #[error("{field} = [{min}, {max}] is not a range [min, max] of seconds in [0, 3600]")]
    Interval { field: &'static str, min: f64, max: f64 },
}

/// The numbers a field may take: finite, within `[min, max]`, and above
/// `min` itself when `min_open`. Every bound is physical (a collaborative
/// robot's speeds, a person's forces) or keeps the code's arithmetic sane
/// (a smoothing window of 10^13 s would allocate 10^15 samples).
#[derive(Debug, Clone, Copy)]
struct Bounds {
    min: f64,
    min_open: bool,
    max: f64,
}

/// `(0, max]`.
const fn positive(max: f64) -> Bounds {
    Bounds { min: 0.0, min_open: true, max }
}

/// `[0, max]`.
const fn non_negative(max: f64) -> Bounds {
    Bounds { min: 0.0, min_open: false, max }
}

/// `[0, 1]`.
const PROBABILITY: Bounds = non_negative(1.0);
/// A coordinate of the cell (m): far beyond any workcell is a typo.
const COORDINATE: Bounds = Bounds { min: -100.0, min_open: false, max: 100.0 };

impl Bounds {
    fn check(self, field: &'static str, value: f64) -> Result<(), WorkcellError> {
        let above = if self.min_open { value > self.min } else { value >= self.min };
        if value.is_finite() && above && value <= self.max {
            return Ok(());
        }
        let open = if self.min_open { "(" } else { "[" };
        let expected = format!("a number in {open}{}, {}]", self.min, self.max);
        Err(WorkcellError::Field(FieldError { field, value, expected }))
    }
}

impl Workcell {
    /// Checks every number of the file, naming the field as the file does.
    pub fn validate(&self) -> Result<(), WorkcellError> {
        validate_regions(&self.region)?;
        if !self.region.iter().any(|r| r.is_task()) {
            return Err(WorkcellError::NoTaskRegion);
        }
        for camera in &self.camera {
            camera.validate().map_err(|problem| WorkcellError::Camera { camera: camera.name.clone(), problem })?;
        }
        for (field, value, bounds) in self.numbers() {
            bounds.check(field, value)?;
        }
        for (field, [min, max]) in [
            ("human.pick_s", self.human.pick_s),
            ("human.align_s", self.human.align_s),
            ("human.realign_s", self.human.realign_s),
            ("human.inspect_s", self.human.inspect_s),
            ("human.reaction_s", self.human.reaction_s),
            ("human.linger_s", self.human.linger_s),
        ] {
            if !(min >= 0.0 && max >= min && max <= MAX_INTERVAL_S) {
                return Err(WorkcellError::Interval { field, min, max });
            }
        }
        Ok(())
    }

    /// Every scalar of the file with its name and bounds (the cameras and
    /// the `[min, max]` intervals are checked on their own).
    fn numbers(&self) -> Vec<(&'static str, f64, Bounds)> {
        let (robot, human, fusion) = (&self.robot, &self.human, &self.fusion);
        let (base, home, rest) = (robot.base.position, robot.motion.home, human.rest);
        vec![
            ("robot.base.position[0]", base.x, COORDINATE),
            ("robot.base.position[1]", base.y, COORDINATE),
            ("robot.base.position[2]", base.z, COORDINATE),
            ("robot.base.yaw_deg", robot.base.yaw_deg, Bounds { min: -360.0, min_open: false, max: 360.0 }),
            ("robot.limit.speed_fraction", robot.limit.speed_fraction, positive(1.0)),
            ("robot.admittance.mass_kg", robot.admittance.mass_kg, positive(1000.0)),
            ("robot.admittance.damping_ns_m", robot.admittance.damping_ns_m, positive(1e4)),
            ("robot.admittance.dead_band_n", robot.admittance.dead_band_n, non_negative(100.0)),
            ("robot.admittance.max_speed_mps", robot.admittance.max_speed_mps, positive(2.0)),
            ("robot.push.error_m", robot.push.error_m, non_negative(0.1)),
            ("robot.push.tolerance_m", robot.push.tolerance_m, positive(0.1)),
            ("robot.push.complete_force_n", robot.push.complete_force_n, positive(150.0)),
            ("robot.push.contact_stiffness_n_m", robot.push.contact_stiffness_n_m, positive(1e6)),
            ("robot.push.approach_height_m", robot.push.approach_height_m, non_negative(0.5)),
            ("robot.push.descend_speed_mps", robot.push.descend_speed_mps, positive(0.5)),
            ("robot.motion.home[0]", home.x, COORDINATE),
            ("robot.motion.home[1]", home.y, COORDINATE),
            ("robot.motion.home[2]", home.z, COORDINATE),
            ("robot.motion.servo_gain_per_s", robot.motion.servo_gain_per_s, positive(100.0)),
            ("robot.motion.max_speed_mps", robot.motion.max_speed_mps, positive(2.0)),
            ("robot.motion.repulsion_range_m", robot.motion.repulsion_range_m, positive(2.0)),
            // Negative would attract the tool to the hand.
            ("robot.motion.repulsion_gain", robot.motion.repulsion_gain, non_negative(1.0)),
            ("robot.motion.attraction_gain_per_s", robot.motion.attraction_gain_per_s, positive(100.0)),
            ("robot.motion.attraction_max_speed_mps", robot.motion.attraction_max_speed_mps, positive(2.0)),
            // Negative would put the target inside the hand.
            ("robot.motion.attraction_standoff_m", robot.motion.attraction_standoff_m, non_negative(1.0)),
            ("robot.motion.smoothing_window_s", robot.motion.smoothing_window_s, positive(5.0)),
            ("robot.motion.tcp_offset_m", robot.motion.tcp_offset_m, non_negative(1.0)),
            ("robot.force_noise_n", robot.force_noise_n, non_negative(50.0)),
            ("human.rest[0]", rest.x, COORDINATE),
            ("human.rest[1]", rest.y, COORDINATE),
            ("human.rest[2]", rest.z, COORDINATE),
            ("human.peak_speed_mps", human.peak_speed_mps, positive(5.0)),
            ("human.guide_speed_mps", human.guide_speed_mps, positive(5.0)),
            ("human.pass_near_prob", human.pass_near_prob, PROBABILITY),
            ("human.change_mind_prob", human.change_mind_prob, PROBABILITY),
            ("human.misjudge_prob", human.misjudge_prob, PROBABILITY),
            ("human.patience_s", human.patience_s, positive(MAX_INTERVAL_S)),
            ("human.requests", f64::from(human.requests), positive(100.0)),
            ("human.expect_push_s", human.expect_push_s, non_negative(MAX_INTERVAL_S)),
            ("human.grip_stiffness_n_m", human.grip_stiffness_n_m, positive(1e5)),
            ("human.grip_damping_ns_m", human.grip_damping_ns_m, non_negative(1e4)),
            ("human.precision_stiffness_n_m", human.precision_stiffness_n_m, positive(1e5)),
            ("human.grab_force_n", human.grab_force_n, non_negative(500.0)),
            ("human.max_force_n", human.max_force_n, positive(500.0)),
            ("human.placement_error_m", human.placement_error_m, non_negative(0.1)),
            ("fusion.accel_noise_mps2", fusion.accel_noise_mps2, positive(100.0)),
            ("fusion.gate_chi2", fusion.gate_chi2, positive(1e6)),
            ("fusion.lag_window_s", fusion.lag_window_s, non_negative(5.0)),
            ("fusion.lost_after_s", fusion.lost_after_s, positive(60.0)),
            ("fusion.initial_velocity_var", fusion.initial_velocity_var, positive(1e4)),
            ("max_trial_s", self.max_trial_s, positive(86_400.0)),
        ]
    }

    /// The same cell with every position in the robot base frame.
    pub fn in_base_frame(&self) -> Workcell {
        let to_base = self.robot.base.isometry().inverse();
        let mut cell = self.clone();
        for r in &mut cell.region {
            r.center = to_base * r.center;
        }
        for c in &mut cell.camera {
            *c = c.transformed(&to_base);
        }
        cell.human.rest = to_base * cell.human.rest;
        cell.robot.motion.home = to_base * cell.robot.motion.home;
        cell.robot.base = BasePose::default();
        cell
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_round_trip_through_toml_shape() {
        let cell = Workcell::default();
        cell.validate().unwrap();
        let json = serde_json::to_string(&cell).unwrap();
        let back: Workcell = serde_json::from_str(&json).unwrap();
        assert_eq!(back, cell);
    }

    #[test]
    fn base_pose_moves_everything_into_the_base_frame() {
        let mut cell = Workcell::default();
        cell.robot.base = BasePose { position: Point3::new(1.0, 0.0, 0.0), yaw_deg: 90.0 };
        let base = cell.in_base_frame();
        // A point 1 m along workcell x is at the base's origin.
        let r0 = cell.region[0].center;
        let expected = Point3::new(r0.y, -(r0.x - 1.0), r0.z);
        assert!((base.region[0].center - expected).norm() < 1e-12, "{}", base.region[0].center);
        assert_eq!(base.robot.base, BasePose::default());
    }

    #[test]
    fn validate_names_the_field() {
        let mut cell = Workcell::default();
        cell.robot.limit.speed_fraction = 1.5;
        let err = cell.validate().unwrap_err();
        assert!(matches!(&err, WorkcellError::Field(f) if f.field == "robot.limit.speed_fraction" && f.value == 1.5));
        assert_eq!(err.to_string(), "robot.limit.speed_fraction = 1.5 is out of range: expected a number in (0, 1]");
        let mut cell = Workcell::default();
        cell.human.align_s = [4.0, 3.0];
        let err = cell.validate().unwrap_err();
        assert_eq!(err, WorkcellError::Interval { field: "human.align_s", min: 4.0, max: 3.0 });
        let mut cell = Workcell::default();
        cell.camera[1].rate_hz = 0.0;
        let err = cell.validate().unwrap_err();
        assert_eq!(err.to_string(), "camera 'side': rate_hz = 0 is out of range: expected a rate in (0, 1000] Hz");
    }
}

/// The cameras of the default workcell, placed by the camera's conventions
/// ([`crate::robot::camera`]).
#[cfg(test)]
mod camera_tests {
    use nalgebra::{Point3, Quaternion, UnitQuaternion, Vector3};

    use super::{BasePose, Workcell, default_cameras};
    use crate::robot::camera::{CameraConfig, CameraError};

    fn xyzw(q: UnitQuaternion<f64>) -> [f64; 4] {
        [q.i, q.j, q.k, q.w]
    }

    /// The detector places its points by the same poses: its tests and this
    /// one read the same file.
    #[test]
    fn the_look_at_convention_is_the_one_the_detector_shares() {
        let fixture: serde_json::Value =
            serde_json::from_str(include_str!("../../../tests/fixtures/camera_poses.json")).unwrap();
        for camera in default_cameras() {
            let pinned = &fixture[&camera.name];
            let [x, y, z, w]: [f64; 4] = serde_json::from_value(pinned["orientation"].clone()).unwrap();
            let position: [f64; 3] = serde_json::from_value(pinned["position"].clone()).unwrap();
            let pose = camera.pose();
            let expected = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z));
            assert!(pose.rotation.angle_to(&expected) < 1e-9, "{}: {:?}", camera.name, xyzw(pose.rotation));
            assert!((pose.translation.vector - Vector3::from(position)).norm() < 1e-12, "{}", camera.name);
        }
    }

    #[test]
    fn an_orientation_gives_the_roll_that_look_at_cannot() {
        let top = default_cameras()[0].clone();
        let level = top.pose().rotation;
        let rolled = level * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians());
        let camera = CameraConfig { orientation: Some(xyzw(rolled)), ..top };
        camera.validate().unwrap();
        let pose = camera.pose();
        assert!(pose.rotation.angle_to(&rolled) < 1e-12);
        // The same optical axis, the image's x turned 30°.
        assert!((pose.rotation * Vector3::z()).angle(&(level * Vector3::z())) < 1e-12);
        assert!(((pose.rotation * Vector3::x()).angle(&(level * Vector3::x())).to_degrees() - 30.0).abs() < 1e-9);
    }

    #[test]
    fn an_orientation_off_look_at_or_not_a_unit_quaternion_is_refused() {
        let top = default_cameras()[0].clone();
        let tilted = top.pose().rotation * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), 5f64.to_radians());
        let camera = CameraConfig { orientation: Some(xyzw(tilted)), ..top.clone() };
        assert_eq!(
            camera.validate().unwrap_err().to_string(),
            "look_at is 5.0° off the optical axis of orientation (at most 1°): fix one, or leave orientation out"
        );
        let camera = CameraConfig { orientation: Some([0.0, 0.0, 0.0, 2.0]), ..top };
        assert!(matches!(camera.validate(), Err(CameraError::Field(f)) if f.field == "orientation" && f.value == 2.0));
    }

    #[test]
    fn the_base_frame_turns_a_given_orientation_with_the_points() {
        let mut cell = Workcell::default();
        cell.robot.base = BasePose { position: Point3::new(1.0, 0.2, 0.0), yaw_deg: 90.0 };
        let side = &mut cell.camera[1];
        side.orientation = Some(xyzw(side.pose().rotation * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3)));
        let expected = cell.robot.base.isometry().inverse() * cell.camera[1].pose();
        let moved = &cell.in_base_frame().camera[1];
        moved.validate().unwrap();
        let got = moved.pose();
        assert!((got.translation.vector - expected.translation.vector).norm() < 1e-12);
        assert!(got.rotation.angle_to(&expected.rotation) < 1e-12);
    }
}
