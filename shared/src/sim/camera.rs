//! Simulated RGB-D cameras that report the right wrist as OpenPose and a
//! depth camera would: in the camera's own frame, at 30 Hz, with noise,
//! latency, dropouts, the odd wrong detection, and occlusion by the robot.
//!
//! Data flow: true wrist + robot link positions → [`SimCamera::capture`] →
//! (after its latency) [`SimCamera::deliver`] → [`to_detection`](crate::robot::camera::to_detection) → fusion.
//!
//! The camera's configuration and the conversion to the base frame,
//! `to_detection`, live with the robot ([`crate::robot::camera`]): the ROS
//! 2 bridge's real cameras use them too.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::Rng;

use crate::robot::camera::{CameraConfig, CameraPoint};

/// A simulated camera.
#[derive(Debug, Clone)]
pub struct SimCamera {
    pub index: usize,
    pub config: CameraConfig,
    pose: Isometry3<f64>,
    next_frame_s: f64,
    in_flight: Vec<CameraPoint>,
}

impl SimCamera {
    /// `phase_s` offsets the first frame, so that cameras are not in lockstep.
    pub fn new(index: usize, config: CameraConfig, phase_s: f64) -> Self {
        SimCamera { index, pose: config.pose(), config, next_frame_s: phase_s, in_flight: Vec::new() }
    }

    pub fn pose(&self) -> &Isometry3<f64> {
        &self.pose
    }

    /// Takes a frame if one is due at `t`. `links` are the robot's joint
    /// positions, base to flange, in the base frame.
    pub fn capture(&mut self, t: f64, wrist: &Point3<f64>, links: &[Point3<f64>], rng: &mut impl Rng) {
        if t + 1e-12 < self.next_frame_s {
            return;
        }
        self.next_frame_s += 1.0 / self.config.rate_hz;
        if rng.random::<f64>() < self.config.dropout || self.occluded(wrist, links) {
            return;
        }
        let mut p_camera = self.pose.inverse() * wrist;
        if rng.random::<f64>() < self.config.outlier {
            // Another person's wrist, or the left one: 25-50 cm off.
            let direction = Vector3::new(gauss(rng, 1.0), gauss(rng, 1.0), gauss(rng, 1.0)).normalize();
            p_camera += direction * (0.25 + 0.25 * rng.random::<f64>());
        }
        for (axis, sigma) in self.config.noise_m.iter().enumerate() {
            p_camera[axis] += gauss(rng, *sigma);
        }
        let latency = (self.config.latency_s + gauss(rng, self.config.latency_jitter_s)).max(0.0);
        self.in_flight.push(CameraPoint { camera: self.index, stamp: t, arrival: t + latency, p_camera });
    }

    /// The reports that have arrived by `t`.
    pub fn deliver(&mut self, t: f64, out: &mut Vec<CameraPoint>) {
        let mut i = 0;
        while i < self.in_flight.len() {
            if self.in_flight[i].arrival <= t {
                out.push(self.in_flight.swap_remove(i));
            } else {
                i += 1;
            }
        }
    }

    /// True when a robot link crosses the line of sight to the wrist.
    pub fn occluded(&self, wrist: &Point3<f64>, links: &[Point3<f64>]) -> bool {
        let eye = Point3::from(self.pose.translation.vector);
        let sight = wrist - eye;
        let length = sight.norm();
        if length < 1e-6 {
            return false;
        }
        // The last few centimetres before the wrist are the hand itself.
        let stop = eye + sight * ((length - 0.08).max(0.0) / length);
        links.windows(2).any(|link| segment_distance(&eye, &stop, &link[0], &link[1]) < self.config.link_radius_m)
    }
}

use crate::sim::noise::gauss;

/// The shortest distance between segments `p0-p1` and `q0-q1`.
pub fn segment_distance(p0: &Point3<f64>, p1: &Point3<f64>, q0: &Point3<f64>, q1: &Point3<f64>) -> f64 {
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let (a, e, f) = (d1.dot(&d1), d2.dot(&d2), d2.dot(&r));
    let eps = 1e-12;
    let (s, t) = if a <= eps && e <= eps {
        (0.0, 0.0)
    } else if a <= eps {
        (0.0, (f / e).clamp(0.0, 1.0))
    } else {
        let c = d1.dot(&r);
        if e <= eps {
            ((-c / a).clamp(0.0, 1.0), 0.0)
        } else {
            let b = d1.dot(&d2);
            let denom = a * e - b * b;
            let mut s = if denom > eps { ((b * f - c * e) / denom).clamp(0.0, 1.0) } else { 0.0 };
            let mut t = (b * s + f) / e;
            if t < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            }
            (s, t)
        }
    };
    ((p0 + d1 * s) - (q0 + d2 * t)).norm()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::camera::to_detection;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn top() -> CameraConfig {
        CameraConfig {
            name: "top".into(),
            position: Point3::new(0.55, 0.0, 1.5),
            look_at: Point3::new(0.55, 0.0, 0.0),
            noise_m: Vector3::new(0.004, 0.004, 0.010),
            latency_s: 0.05,
            latency_jitter_s: 0.0,
            dropout: 0.0,
            outlier: 0.0,
            rate_hz: 30.0,
            link_radius_m: 0.05,
            orientation: None,
        }
    }

    #[test]
    fn pose_looks_at_the_target() {
        let pose = top().pose();
        let axis = pose.rotation * Vector3::z();
        assert!((axis - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        let centre = pose * Point3::new(0.0, 0.0, 1.5);
        assert!((centre - Point3::new(0.55, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn reports_arrive_after_their_latency_and_convert_back() {
        let mut cam = SimCamera::new(0, top(), 0.0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let wrist = Point3::new(0.5, 0.1, 0.2);
        cam.capture(0.0, &wrist, &[], &mut rng);
        let mut out = Vec::new();
        cam.deliver(0.04, &mut out);
        assert!(out.is_empty());
        cam.deliver(0.05, &mut out);
        assert_eq!(out.len(), 1);
        let det = to_detection(cam.pose(), &cam.config.covariance_camera(), &out[0]);
        assert!((det.position - wrist).norm() < 0.1);
        // Depth noise is along the view, which is the base frame's z here.
        assert!((det.covariance[(2, 2)] - 0.010 * 0.010).abs() < 1e-12);
    }

    #[test]
    fn a_link_in_the_line_of_sight_occludes() {
        let cam = SimCamera::new(0, top(), 0.0);
        let wrist = Point3::new(0.55, 0.0, 0.1);
        let link = [Point3::new(0.3, 0.0, 0.5), Point3::new(0.8, 0.0, 0.5)];
        assert!(cam.occluded(&wrist, &link));
        let aside = [Point3::new(0.3, 0.4, 0.5), Point3::new(0.8, 0.4, 0.5)];
        assert!(!cam.occluded(&wrist, &aside));
    }

    #[test]
    fn segment_distance_of_crossing_and_parallel_segments() {
        let o = Point3::origin();
        let d = segment_distance(
            &o,
            &Point3::new(1.0, 0.0, 0.0),
            &Point3::new(0.5, -1.0, 0.3),
            &Point3::new(0.5, 1.0, 0.3),
        );
        assert!((d - 0.3).abs() < 1e-12);
        let d =
            segment_distance(&o, &Point3::new(1.0, 0.0, 0.0), &Point3::new(2.0, 0.0, 0.0), &Point3::new(3.0, 0.0, 0.0));
        assert!((d - 1.0).abs() < 1e-12);
    }
}
