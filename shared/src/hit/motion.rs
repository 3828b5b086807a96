//! Wrist motion between tracking steps: the previous sample, the step length
//! `dt`, and the moving-window mean speed `v_t` of the behaviour model.
//!
//! Data flow: wrist track samples → [`WristMotion`] → [`MotionStep`] →
//! behaviour model.
//!
//! Convention (pinned): `v_t` is the mean of `|x_j - x_{j-1}| / (t_j - t_{j-1})`
//! over the last `speed_window` intervals ending at sample `t` (fewer at the
//! start, 0 when there are none). For the step from sample `t` to `t+1`, the
//! interval `t → t+1` is therefore not yet part of `v_t`.

use std::collections::VecDeque;

use nalgebra::Point3;

/// One step of wrist motion, from sample `t` to sample `t+1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionStep {
    pub x_t: Point3<f64>,
    pub x_next: Point3<f64>,
    /// Mean wrist speed over the window ending at sample `t` (m/s).
    pub v_t: f64,
    /// `t_{t+1} - t_t` (s).
    pub dt: f64,
}

/// A sample that cannot follow the previous one.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MotionError {
    #[error("t = {t} is not after the previous sample's t = {previous}; time must strictly increase")]
    TimeNotIncreasing { t: f64, previous: f64 },
    #[error("{what} is not finite")]
    NotFinite { what: &'static str },
}

/// The wrist history that the behaviour model needs.
#[derive(Debug, Clone)]
pub struct WristMotion {
    window: usize,
    last: Option<(f64, Point3<f64>)>,
    speeds: VecDeque<f64>,
}

impl WristMotion {
    pub fn new(speed_window: usize) -> Self {
        WristMotion { window: speed_window.max(1), last: None, speeds: VecDeque::with_capacity(speed_window.max(1)) }
    }

    /// Forgets all history, e.g. when tracking resumes after hand guidance:
    /// the next sample only primes the window and produces no step.
    pub fn restart(&mut self) {
        self.last = None;
        self.speeds.clear();
    }

    /// The time of the last accepted sample.
    pub fn last_time(&self) -> Option<f64> {
        self.last.map(|(t, _)| t)
    }

    /// Mean speed over the window ending at the last sample (0 with none).
    pub fn mean_speed(&self) -> f64 {
        if self.speeds.is_empty() {
            0.0
        } else {
            // Re-summing the few values (rather than keeping a running sum)
            // makes v_t depend only on the window, not on rounding history.
            self.speeds.iter().sum::<f64>() / self.speeds.len() as f64
        }
    }

    /// Accepts the next sample. Returns the step from the previous sample to
    /// this one, or `None` for the first sample after a (re)start.
    pub fn push(&mut self, t: f64, x: Point3<f64>) -> Result<Option<MotionStep>, MotionError> {
        if !t.is_finite() {
            return Err(MotionError::NotFinite { what: "t" });
        }
        if !(x.x.is_finite() && x.y.is_finite() && x.z.is_finite()) {
            return Err(MotionError::NotFinite { what: "the wrist position" });
        }
        let Some((t_prev, x_prev)) = self.last else {
            self.last = Some((t, x));
            return Ok(None);
        };
        if t <= t_prev {
            return Err(MotionError::TimeNotIncreasing { t, previous: t_prev });
        }
        let dt = t - t_prev;
        let step = MotionStep { x_t: x_prev, x_next: x, v_t: self.mean_speed(), dt };
        if self.speeds.len() == self.window {
            self.speeds.pop_front();
        }
        self.speeds.push_back((x - x_prev).norm() / dt);
        self.last = Some((t, x));
        Ok(Some(step))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p(x: f64) -> Point3<f64> {
        Point3::new(x, 0.0, 0.0)
    }

    #[test]
    fn first_sample_primes_and_has_zero_speed() {
        let mut m = WristMotion::new(5);
        assert_eq!(m.push(0.0, p(0.0)).unwrap(), None);
        let step = m.push(0.1, p(0.05)).unwrap().unwrap();
        assert_eq!(step.v_t, 0.0, "no interval ends at the first sample");
        assert!((step.dt - 0.1).abs() < 1e-15);
        assert_eq!(step.x_t, p(0.0));
        assert_eq!(step.x_next, p(0.05));
    }

    #[test]
    fn speed_excludes_the_current_interval_and_uses_the_last_five() {
        let mut m = WristMotion::new(5);
        // Speeds of intervals 1..=7 are 1, 2, ..., 7 m/s (dt = 1 s).
        let mut x = 0.0;
        m.push(0.0, p(x)).unwrap();
        let mut v_seen = Vec::new();
        for k in 1..=8 {
            x += k as f64;
            let step = m.push(k as f64, p(x)).unwrap().unwrap();
            v_seen.push(step.v_t);
        }
        // Step k sees intervals 1..k-1, at most the last five of them.
        assert_eq!(v_seen[0], 0.0);
        assert_eq!(v_seen[1], 1.0);
        assert_eq!(v_seen[2], 1.5);
        assert_eq!(v_seen[5], 3.0); // mean of 1..=5
        assert_eq!(v_seen[6], 4.0); // mean of 2..=6
        assert_eq!(v_seen[7], 5.0); // mean of 3..=7
    }

    #[test]
    fn time_must_strictly_increase() {
        let mut m = WristMotion::new(5);
        m.push(1.0, p(0.0)).unwrap();
        assert_eq!(m.push(1.0, p(0.0)).unwrap_err(), MotionError::TimeNotIncreasing { t: 1.0, previous: 1.0 });
        assert!(m.push(0.5, p(0.0)).is_err());
        assert!(m.push(1.5, p(0.0)).unwrap().is_some(), "a rejected sample leaves the history intact");
    }

    #[test]
    fn restart_forgets_history() {
        let mut m = WristMotion::new(5);
        m.push(0.0, p(0.0)).unwrap();
        m.push(1.0, p(1.0)).unwrap();
        m.restart();
        assert_eq!(m.push(5.0, p(9.0)).unwrap(), None);
        assert_eq!(m.push(6.0, p(9.0)).unwrap().unwrap().v_t, 0.0);
    }

    #[test]
    fn rejects_non_finite_input() {
        let mut m = WristMotion::new(5);
        assert!(m.push(f64::NAN, p(0.0)).is_err());
        assert!(m.push(0.0, p(f64::INFINITY)).is_err());
    }
}
