//! A camera of the workcell, simulated or real: its configuration (pose,
//! noise, and the simulator's latency, dropouts and outliers), and its
//! reports of the wrist turned into base-frame detections for fusion.
//!
//! [`to_detection`] is the one conversion from a camera-frame point to the
//! base frame: the simulated cameras' reports and the ROS 2 bridge's
//! `PointStamped` in a camera frame both go through it.
//!
//! A camera's orientation is `orientation` when the file gives it (as
//! `tandem-detector calibrate` writes it), else it follows from `look_at`
//! by [`CameraConfig::pose`]'s convention, which the detector
//! (`detector/tandem_detector/workcell.py`) shares:
//! `tests/fixtures/camera_poses.json` pins it for both.

use nalgebra::{Isometry3, Matrix3, Point3, Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::field_error::FieldError;
use crate::robot::fusion::Detection;

/// One camera of the workcell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    pub name: String,
    /// Optical centre (m, workcell frame).
    #[serde(with = "crate::xyz::point")]
    #[schemars(with = "[f64; 3]")]
    pub position: Point3<f64>,
    /// The point the optical axis passes through (m, workcell frame).
    #[serde(with = "crate::xyz::point")]
    #[schemars(with = "[f64; 3]")]
    pub look_at: Point3<f64>,
    /// The optical frame's orientation in the workcell frame (z along the
    /// view, x right, y down): a unit quaternion `[x, y, z, w]`, ROS's
    /// order. Left out, it follows from `look_at` (see [`CameraConfig::pose`]);
    /// given, `look_at` must lie on its optical axis, within
    /// [`LOOK_AT_AGREEMENT_DEG`].
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub orientation: Option<[f64; 4]>,
    /// Noise standard deviation across the image (x, y) and in depth (m).
    #[serde(default = "default_noise", with = "crate::xyz::vector")]
    #[schemars(with = "[f64; 3]")]
    pub noise_m: Vector3<f64>,
    /// Mean delay from capture to delivery (s).
    #[serde(default = "default_latency")]
    pub latency_s: f64,
    /// Standard deviation of that delay (s).
    #[serde(default = "default_jitter")]
    pub latency_jitter_s: f64,
    /// Probability that a frame yields no detection.
    #[serde(default = "default_dropout")]
    pub dropout: f64,
    /// Probability that a detection is of something else (an outlier).
    #[serde(default = "default_outlier")]
    pub outlier: f64,
    #[serde(default = "default_rate")]
    pub rate_hz: f64,
    /// Radius of the robot's links for occlusion (m).
    #[serde(default = "default_link_radius")]
    pub link_radius_m: f64,
}

fn default_noise() -> Vector3<f64> {
    Vector3::new(0.004, 0.004, 0.010)
}
fn default_latency() -> f64 {
    0.05
}
fn default_jitter() -> f64 {
    0.008
}
fn default_dropout() -> f64 {
    0.03
}
fn default_outlier() -> f64 {
    0.01
}
fn default_rate() -> f64 {
    30.0
}
fn default_link_radius() -> f64 {
    0.05
}

/// How far `look_at` may point from the optical axis that `orientation`
/// gives (degrees): a calibration writes both, rounded.
pub const LOOK_AT_AGREEMENT_DEG: f64 = 1.0;

/// How far from 1 the norm of a given `orientation` may be.
const UNIT_NORM_TOLERANCE: f64 = 1e-3;

impl CameraConfig {
    /// Camera to workcell: optical z along the view, x right, y down. From
    /// `orientation` when given; else from `look_at`, with the image's x
    /// level: "up" is the workcell's z, or its x for a view within 26° of
    /// vertical, and x = forward × up, y = forward × x.
    pub fn pose(&self) -> Isometry3<f64> {
        if let Some(rotation) = self.given_orientation() {
            return Isometry3::from_parts(self.position.coords.into(), rotation);
        }
        let forward = (self.look_at - self.position).normalize();
        // Pick an "up" that is not parallel to the view.
        let up = if forward.z.abs() > 0.9 { Vector3::x() } else { Vector3::z() };
        let right = forward.cross(&up).normalize();
        let down = forward.cross(&right);
        let rotation =
            UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_basis_unchecked(&[right, down, forward]));
        Isometry3::from_parts(self.position.coords.into(), rotation)
    }

    /// `orientation` as a rotation, normalised.
    fn given_orientation(&self) -> Option<UnitQuaternion<f64>> {
        self.orientation.map(|[x, y, z, w]| UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)))
    }

    /// The same camera moved by `motion` (a change of frame): its points
    /// and, when given, its orientation.
    pub fn transformed(&self, motion: &Isometry3<f64>) -> CameraConfig {
        let orientation = self.given_orientation().map(|q| {
            let q = motion.rotation * q;
            [q.i, q.j, q.k, q.w]
        });
        CameraConfig { position: motion * self.position, look_at: motion * self.look_at, orientation, ..self.clone() }
    }

    /// The measurement covariance in the camera frame (m²).
    pub fn covariance_camera(&self) -> Matrix3<f64> {
        Matrix3::from_diagonal(&self.noise_m.map(|s| s * s))
    }

    /// Checks the values that the configuration's types cannot: each
    /// field named as in the file (`rate_hz`), the camera by the caller.
    pub fn validate(&self) -> Result<(), CameraError> {
        let field = |field: &'static str, value: f64, expected: &str| {
            CameraError::Field(FieldError { field, value, expected: expected.into() })
        };
        for (name, p) in [("dropout", self.dropout), ("outlier", self.outlier)] {
            if !(0.0..=1.0).contains(&p) {
                return Err(field(name, p, "a probability in [0, 1]"));
            }
        }
        for (name, point) in [("position", self.position), ("look_at", self.look_at)] {
            if let Some(&v) = point.iter().find(|v| !(v.is_finite() && v.abs() <= 100.0)) {
                return Err(field(name, v, "coordinates within 100 m"));
            }
        }
        if !(0.0..=1.0).contains(&self.link_radius_m) {
            return Err(field("link_radius_m", self.link_radius_m, "a radius in [0, 1] m"));
        }
        if (self.look_at - self.position).norm() < 1e-6 {
            return Err(CameraError::NoAxis);
        }
        if let Some(q) = self.orientation {
            let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
            if !(norm.is_finite() && (norm - 1.0).abs() <= UNIT_NORM_TOLERANCE) {
                return Err(field("orientation", norm, "a unit quaternion [x, y, z, w] (this is its norm)"));
            }
            let axis = self.pose().rotation * Vector3::z();
            let off_deg = axis.angle(&(self.look_at - self.position)).to_degrees();
            if off_deg > LOOK_AT_AGREEMENT_DEG {
                return Err(CameraError::LookAtOffAxis { off_deg });
            }
        }
        if !(self.rate_hz > 0.0 && self.rate_hz <= 1000.0) {
            return Err(field("rate_hz", self.rate_hz, "a rate in (0, 1000] Hz"));
        }
        for (name, value) in [("latency_s", self.latency_s), ("latency_jitter_s", self.latency_jitter_s)] {
            if !(0.0..=10.0).contains(&value) {
                return Err(field(name, value, "a time in [0, 10] s"));
            }
        }
        if let Some(&sigma) = self.noise_m.iter().find(|s| !(**s > 0.0 && **s <= 1.0)) {
            return Err(field("noise_m", sigma, "standard deviations in (0, 1] m"));
        }
        Ok(())
    }
}

/// What is wrong with one camera's configuration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    #[error(transparent)]
    Field(#[from] FieldError),
    #[error("look_at must differ from position (the optical axis has no direction)")]
    NoAxis,
    #[error(
        "look_at is {off_deg:.1}° off the optical axis of orientation (at most {LOOK_AT_AGREEMENT_DEG}°): fix one, or leave orientation out"
    )]
    LookAtOffAxis { off_deg: f64 },
}

/// A camera's report: the wrist in the camera frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPoint {
    pub camera: usize,
    pub stamp: f64,
    pub arrival: f64,
    pub p_camera: Point3<f64>,
}

/// A camera's report in the base frame, with its covariance rotated there.
pub fn to_detection(camera_pose: &Isometry3<f64>, covariance_camera: &Matrix3<f64>, point: &CameraPoint) -> Detection {
    let r = camera_pose.rotation.to_rotation_matrix();
    Detection {
        camera: point.camera,
        stamp: point.stamp,
        position: camera_pose * point.p_camera,
        covariance: r.matrix() * covariance_camera * r.matrix().transpose(),
    }
}
