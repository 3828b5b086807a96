//! Perception fusion: the Kalman filter that fuses the cameras' wrist
//! detections into one 3-D wrist track at 30 Hz (paper Sec. V-A). The
//! simulator and the real server (ROS 2 cameras) both use it.
//!
//! Data flow: camera detections (each in the base frame, with its
//! covariance, stamped with its capture time) → [`WristFusion::add`];
//! 30 Hz tick → [`WristFusion::estimate`] → the tracker.
//!
//! Model: constant velocity, white acceleration noise (state: position and
//! velocity). Choices a real camera rig needs:
//! - **Latency.** Detections arrive late and out of order (each camera has
//!   its own delay). The filter keeps an *anchor* state a short lag behind,
//!   and at each tick re-runs the detections newer than the anchor in
//!   capture order. Detections older than the anchor are counted and dropped.
//! - **Either camera missing.** Each detection updates the state on its own,
//!   so one camera suffices; with none, the estimate coasts and its age grows.
//! - **Outliers.** A detection whose innovation's squared Mahalanobis
//!   distance exceeds a χ² gate (3 d.o.f.) is rejected. If nothing has been
//!   accepted for `lost_after_s`, the track is dropped and restarts from the
//!   next detection.

use nalgebra::{Matrix3, Matrix6, Point3, Vector3, Vector6};
use serde::{Deserialize, Serialize};

/// Tuning of the fusion filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct FusionParams {
    /// Standard deviation of the wrist's acceleration (m/s²). Low enough
    /// that a still hand looks still to the behaviour model (its speed
    /// switch is at 0.2 m/s), high enough to follow a reach.
    pub accel_noise_mps2: f64,
    /// Squared Mahalanobis gate; 16.27 is χ²(3) at 0.999.
    pub gate_chi2: f64,
    /// How far behind the newest tick the anchor state stays (s).
    pub lag_window_s: f64,
    /// With no accepted detection for this long the track restarts (s).
    pub lost_after_s: f64,
    /// Initial velocity variance of a new track ((m/s)²).
    pub initial_velocity_var: f64,
}

impl Default for FusionParams {
    fn default() -> Self {
        FusionParams {
            accel_noise_mps2: 0.8,
            gate_chi2: 16.27,
            lag_window_s: 0.25,
            lost_after_s: 0.5,
            initial_velocity_var: 1.0,
        }
    }
}

/// One camera's detection of the right wrist, in the base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    pub camera: usize,
    /// Capture time (s).
    pub stamp: f64,
    pub position: Point3<f64>,
    /// Measurement covariance in the base frame (m²).
    pub covariance: Matrix3<f64>,
}

/// The fused wrist at one time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WristEstimate {
    pub t: f64,
    pub position: Point3<f64>,
    pub velocity: Vector3<f64>,
    /// Position covariance (m²).
    pub covariance: Matrix3<f64>,
    /// Time since the newest accepted detection (s).
    pub age_s: f64,
}

/// Counters, for monitoring. A detection is counted once it is older than
/// the lag window (until then it may be re-run).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, schemars::JsonSchema)]
pub struct FusionStats {
    pub accepted: u64,
    pub rejected_outliers: u64,
    pub dropped_late: u64,
    pub restarts: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct State {
    t: f64,
    x: Vector6<f64>,
    p: Matrix6<f64>,
    last_accepted: f64,
}

/// The fusion filter.
#[derive(Debug, Clone, Default)]
pub struct WristFusion {
    params: FusionParams,
    anchor: Option<State>,
    /// Detections newer than the anchor, in arrival order.
    pending: Vec<Detection>,
    stats: FusionStats,
}

impl WristFusion {
    pub fn new(params: FusionParams) -> Self {
        WristFusion { params, ..WristFusion::default() }
    }

    pub fn stats(&self) -> FusionStats {
        self.stats
    }

    /// Takes one detection as it arrives.
    pub fn add(&mut self, detection: Detection) {
        let finite = detection.stamp.is_finite()
            && detection.position.iter().all(|v| v.is_finite())
            && detection.covariance.iter().all(|v| v.is_finite());
        if !finite {
            self.stats.rejected_outliers += 1;
            return;
        }
        if self.anchor.is_some_and(|a| detection.stamp <= a.t) {
            self.stats.dropped_late += 1;
            return;
        }
        self.pending.push(detection);
    }

    /// The wrist at `t`, from every detection captured up to `t`. Detections
    /// older than `t - lag_window_s` become part of the anchor for good.
    pub fn estimate(&mut self, t: f64) -> Option<WristEstimate> {
        let mut pending = std::mem::take(&mut self.pending);
        pending.sort_by(|a, b| a.stamp.total_cmp(&b.stamp));
        let commit_until = t - self.params.lag_window_s;
        let mut state = self.anchor;
        let mut committed = 0;
        for (i, det) in pending.iter().enumerate() {
            if det.stamp > t {
                break;
            }
            let (next, outcome) = self.update(state, det);
            state = Some(next);
            if det.stamp <= commit_until {
                // Counted once, when it becomes part of the anchor for good.
                match outcome {
                    Outcome::Accepted => self.stats.accepted += 1,
                    Outcome::Rejected => self.stats.rejected_outliers += 1,
                }
                self.anchor = state;
                committed = i + 1;
            }
        }
        pending.drain(..committed);
        self.pending = pending;
        let state = state?;
        if t - state.last_accepted > self.params.lost_after_s {
            // Lost: restart from the next detection.
            self.anchor = None;
            self.pending.retain(|d| d.stamp > t);
            self.stats.restarts += 1;
            return None;
        }
        let (x, p) = predict(&state, t, self.params.accel_noise_mps2);
        Some(WristEstimate {
            t,
            position: Point3::new(x[0], x[1], x[2]),
            velocity: Vector3::new(x[3], x[4], x[5]),
            covariance: p.fixed_view::<3, 3>(0, 0).into_owned(),
            age_s: t - state.last_accepted,
        })
    }

    /// One Kalman update (or the start of a track), and whether the
    /// detection passed the gate.
    fn update(&self, state: Option<State>, det: &Detection) -> (State, Outcome) {
        let Some(state) = state else {
            let mut p = Matrix6::identity() * self.params.initial_velocity_var;
            p.fixed_view_mut::<3, 3>(0, 0).copy_from(&det.covariance);
            let x = Vector6::new(det.position.x, det.position.y, det.position.z, 0.0, 0.0, 0.0);
            return (State { t: det.stamp, x, p, last_accepted: det.stamp }, Outcome::Accepted);
        };
        let (x, p) = predict(&state, det.stamp, self.params.accel_noise_mps2);
        let rejected = (State { t: det.stamp, x, p, ..state }, Outcome::Rejected);
        let innovation = det.position.coords - x.fixed_rows::<3>(0);
        let s = p.fixed_view::<3, 3>(0, 0) + det.covariance;
        let Some(s_inv) = s.try_inverse() else { return rejected };
        if (innovation.transpose() * s_inv * innovation)[0] > self.params.gate_chi2 {
            return rejected;
        }
        // K = P Hᵀ S⁻¹ with H = [I 0].
        let k = p.fixed_view::<6, 3>(0, 0) * s_inv;
        let x = x + k * innovation;
        let mut kh = Matrix6::zeros();
        kh.fixed_view_mut::<6, 3>(0, 0).copy_from(&k);
        // Joseph form keeps P symmetric and positive definite.
        let i_kh = Matrix6::identity() - kh;
        let p = i_kh * p * i_kh.transpose() + k * det.covariance * k.transpose();
        (State { t: det.stamp, x, p, last_accepted: det.stamp }, Outcome::Accepted)
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Outcome {
    Accepted,
    Rejected,
}

/// The constant-velocity prediction from the state's time to `t`.
fn predict(state: &State, t: f64, accel_noise: f64) -> (Vector6<f64>, Matrix6<f64>) {
    let dt = (t - state.t).max(0.0);
    let mut f = Matrix6::identity();
    for i in 0..3 {
        f[(i, i + 3)] = dt;
    }
    let q = accel_noise * accel_noise;
    let (dt2, dt3, dt4) = (dt * dt, dt * dt * dt, dt * dt * dt * dt);
    let mut noise = Matrix6::zeros();
    for i in 0..3 {
        noise[(i, i)] = q * dt4 / 4.0;
        noise[(i, i + 3)] = q * dt3 / 2.0;
        noise[(i + 3, i)] = q * dt3 / 2.0;
        noise[(i + 3, i + 3)] = q * dt2;
    }
    (f * state.x, f * state.p * f.transpose() + noise)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn det(camera: usize, stamp: f64, p: Point3<f64>, sigma: f64) -> Detection {
        Detection { camera, stamp, position: p, covariance: Matrix3::identity() * sigma * sigma }
    }

    fn circle(t: f64) -> Point3<f64> {
        Point3::new(0.5 + 0.2 * t.cos(), 0.2 * t.sin(), 0.1)
    }

    #[test]
    fn late_out_of_order_detections_are_fused_in_capture_order() {
        let mut f = WristFusion::new(FusionParams::default());
        // Camera 1 delivers 60 ms late, camera 0 20 ms late: arrival order differs.
        let mut error = Vec::new();
        for k in 0..300 {
            let t = k as f64 / 30.0;
            f.add(det(0, t - 0.02, circle(t - 0.02), 0.005));
            if k > 1 {
                f.add(det(1, t - 0.06, circle(t - 0.06), 0.005));
            }
            if let Some(e) = f.estimate(t)
                && k > 30
            {
                error.push((e.position - circle(t)).norm());
            }
        }
        let mean = error.iter().sum::<f64>() / error.len() as f64;
        assert!(mean < 0.02, "mean error {mean}");
        assert_eq!(f.stats().dropped_late, 0);
    }

    #[test]
    fn an_outlier_is_rejected() {
        let mut f = WristFusion::new(FusionParams::default());
        for k in 0..60 {
            let t = k as f64 / 30.0;
            f.add(det(0, t, Point3::new(0.5, 0.0, 0.1), 0.01));
            f.estimate(t);
        }
        f.add(det(1, 2.01, Point3::new(1.2, 0.4, 0.1), 0.01));
        let e = f.estimate(2.02).unwrap();
        assert!((e.position - Point3::new(0.5, 0.0, 0.1)).norm() < 0.01);
        for k in 0..30 {
            let t = 2.05 + k as f64 / 30.0;
            f.add(det(0, t, Point3::new(0.5, 0.0, 0.1), 0.01));
            f.estimate(t);
        }
        assert_eq!(f.stats().rejected_outliers, 1);
    }

    #[test]
    fn a_lost_track_restarts() {
        let mut f = WristFusion::new(FusionParams::default());
        f.add(det(0, 0.0, Point3::new(0.5, 0.0, 0.1), 0.01));
        assert!(f.estimate(0.0).is_some());
        assert!(f.estimate(1.0).is_none(), "nothing accepted for 1 s");
        f.add(det(0, 1.1, Point3::new(0.2, 0.3, 0.1), 0.01));
        let e = f.estimate(1.1).unwrap();
        assert!((e.position - Point3::new(0.2, 0.3, 0.1)).norm() < 1e-9);
        assert_eq!(f.stats().restarts, 1);
    }

    #[test]
    fn detections_older_than_the_anchor_are_dropped() {
        let mut f = WristFusion::new(FusionParams::default());
        for k in 0..30 {
            let t = k as f64 / 30.0;
            f.add(det(0, t, circle(t), 0.01));
            f.estimate(t);
        }
        f.add(det(1, 0.1, circle(0.1), 0.01));
        assert_eq!(f.stats().dropped_late, 1);
    }
}
