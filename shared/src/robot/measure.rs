//! What Table I measures, defined once: a path's length and the human's
//! effort on the robot. The simulator (`crate::sim::world`, every control
//! period) and a recording's reader (`crate::session::metrics`, from the
//! recorded streams) both accumulate their figures through these types,
//! from the same signals, so that a metric cannot mean two things.
//!
//! Definitions, which are what a lab can measure (the paper's were
//! measured too):
//! - **Path length** is the sum of the straight distances between
//!   consecutive samples of a point (m). A gap in the samples is bridged
//!   by a straight line: the point went at least that far. The robot's is
//!   the tool point's, by the kinematics of the joint states; the human's
//!   is the fused wrist's, at the tracking steps (30 Hz). The cameras'
//!   noise, through the Kalman filter, lengthens the human's: about twice
//!   the true wrist's path on the paper's cell, which low-pass filtering
//!   does not undo (the fused error is slow; measured at 3 to 8 Hz cut-offs),
//!   so the simulator reports the true path beside it.
//! - **Human force** is the mean over the trial's duration of the force
//!   the sensor at the tool measures while the hand is on the tool
//!   ([`hand_on_tool`]), 0 otherwise (N). The sensed force then holds a
//!   guided push's reaction and the sensor's noise as well as the hand's.
//! - **Human energy** is that force's work, `∫ |F| |v| dt` (J), `v` the
//!   tool's velocity: a recording keeps the force's size, not its
//!   direction. Under admittance control the tool moves along the hand's
//!   force, so `|F| |v|` is close to `|F · v|`.

use nalgebra::Point3;

use crate::flow::itvt::Mode;
use crate::robot::controller::System;

/// The length of a sampled path.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PathLength {
    last: Option<Point3<f64>>,
    length_m: f64,
}

impl PathLength {
    /// The next sample of the point.
    pub fn add(&mut self, p: Point3<f64>) {
        if let Some(last) = self.last {
            self.length_m += (p - last).norm();
        }
        self.last = Some(p);
    }

    /// The path so far (m).
    pub fn length_m(&self) -> f64 {
        self.length_m
    }
}

/// The human's force and work on the robot, summed over a trial.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Effort {
    /// `∫ |F| dt` (N s).
    impulse_ns: f64,
    /// `∫ |F| |v| dt` (J).
    energy_j: f64,
}

impl Effort {
    /// A period of `dt_s` in which the hand pushed with `force_n` at
    /// `power_w` (`|F| |v|`).
    pub fn add(&mut self, force_n: f64, power_w: f64, dt_s: f64) {
        self.impulse_ns += force_n * dt_s;
        self.energy_j += power_w * dt_s;
    }

    /// The mean force over a trial of `duration_s` (N); a trial shorter
    /// than `min_duration_s` counts as that long.
    pub fn mean_force_n(&self, duration_s: f64, min_duration_s: f64) -> f64 {
        self.impulse_ns / duration_s.max(min_duration_s)
    }

    /// The work (J).
    pub fn energy_j(&self) -> f64 {
        self.energy_j
    }
}

/// Whether the hand is on the tool, as the system and the flow's mode tell
/// it: always in the Cooperation baseline (the human guides every push),
/// never in the Coexistence baseline (the robot keeps away), and in the
/// HIT systems during guidance, from a contact to its release.
pub fn hand_on_tool(system: System, mode: Mode) -> bool {
    match system {
        System::Cooperation => true,
        System::Coexistence => false,
        System::HitIt | System::HitItvt => mode == Mode::Guidance,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_path_sums_its_steps_and_bridges_a_gap() {
        let mut path = PathLength::default();
        assert_eq!(path.length_m(), 0.0);
        path.add(Point3::new(0.0, 0.0, 0.0));
        assert_eq!(path.length_m(), 0.0, "one sample is no path");
        path.add(Point3::new(3.0, 4.0, 0.0));
        path.add(Point3::new(3.0, 4.0, 2.0));
        assert_eq!(path.length_m(), 7.0);
    }

    #[test]
    fn effort_is_a_mean_force_over_the_duration_and_a_work() {
        let mut effort = Effort::default();
        effort.add(10.0, 2.0, 0.5);
        effort.add(0.0, 0.0, 1.5);
        assert_eq!(effort.mean_force_n(2.0, 0.002), 2.5);
        assert_eq!(effort.energy_j(), 1.0);
        assert_eq!(effort.mean_force_n(0.0, 0.5), 10.0, "a trial of no time counts as the minimum");
    }

    #[test]
    fn the_hand_is_on_the_tool_by_system_and_mode() {
        for mode in [Mode::Coexistence, Mode::Approach, Mode::Guidance] {
            assert!(hand_on_tool(System::Cooperation, mode));
            assert!(!hand_on_tool(System::Coexistence, mode));
            for hit in [System::HitIt, System::HitItvt] {
                assert_eq!(hand_on_tool(hit, mode), mode == Mode::Guidance);
            }
        }
    }
}
