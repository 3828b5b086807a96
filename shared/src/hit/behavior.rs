//! The intention-aware Gaussian human behaviour model (paper Sec. IV-D,
//! Eq. 13-15 and 17): the likelihood of the next wrist sample given a goal.
//!
//! Data flow: wrist motion ([`crate::hit::motion::MotionStep`]) + a leaf's goal →
//! [`log_likelihood`] → the leaves of [`crate::hit::filter::HitFilter`].
//!
//! Conventions (pinned by the tracker issue so that results are comparable
//! across implementations), with `x_t` the current wrist position, `g` the
//! goal, `d = |g - x_t|`, and `T_p` one sample:
//!
//! - `a = clamp(v_t dt / d, 0, 1)`, and `a = 1` when `d < 1e-9`;
//! - predicted mean `(1 - a) x_t + a g` (Eq. 14);
//! - isotropic variance per axis `(1 - a)^2 s_t + a^2 s_g + s_w` (Eq. 14 with
//!   `Cov(X_t, G) = 0`), with `s_t = s_g = 0.05 m^2`, and `s_w = d^2` when
//!   `v_t < 0.2 m/s`, else `0.5` (Eq. 17);
//! - the likelihood is the 3-D normal density of `x_{t+1}` (Eq. 15).
//!
//! With a horizon of `T_p > 1` samples (a parameter, 1 by default) the
//! predictive distribution is iterated from the last measurement with the
//! full Eq. 14, covariance term included, and the horizon's likelihood is the
//! product of the samples' densities (Eq. 16). For `T_p = 1` that is exactly
//! the one-step form above.
//!
//! Everything is returned as a natural logarithm: a far goal has a density
//! that underflows `f64`, but its logarithm is an ordinary number.
//!
//! `exp` and `ln` come from `libm`, not the platform: the same inputs then
//! give bit-identical results natively and in the browser.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::field_error::FieldError;

/// Parameters of the behaviour model. Every number the model uses is here,
/// with the paper's value as its default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct BehaviorParams {
    /// `Σ_t`: variance of the current wrist position, per axis (m²).
    pub wrist_var_m2: f64,
    /// `Σ_G`: variance of the goal position, per axis (m²).
    pub goal_var_m2: f64,
    /// Below this mean wrist speed the process noise is distance-based (m/s).
    pub slow_speed_mps: f64,
    /// `Σ_W` when the wrist moves at or above `slow_speed_mps` (m²).
    pub moving_noise_var_m2: f64,
    /// Number of sample intervals in the moving window for `v_t`.
    pub speed_window: usize,
    /// Below this wrist-to-goal distance the wrist is at the goal (`a = 1`), m.
    pub at_goal_distance_m: f64,
    /// `T_p`: samples per filter step. The intention is taken to stay the
    /// same over them, and their likelihoods multiply (Eq. 4, 16).
    pub horizon_samples: usize,
}

impl Default for BehaviorParams {
    fn default() -> Self {
        BehaviorParams {
            wrist_var_m2: 0.05,
            goal_var_m2: 0.05,
            slow_speed_mps: 0.2,
            moving_noise_var_m2: 0.5,
            speed_window: 5,
            at_goal_distance_m: 1e-9,
            horizon_samples: 1,
        }
    }
}

impl BehaviorParams {
    /// Checks every field. The variances must be positive so that the
    /// predicted variance is never 0 (a division by zero in the density).
    pub fn validate(&self) -> Result<(), FieldError> {
        let positive = [
            ("wrist_var_m2", self.wrist_var_m2),
            ("goal_var_m2", self.goal_var_m2),
            ("moving_noise_var_m2", self.moving_noise_var_m2),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(FieldError { field, value, expected: "a finite number > 0".into() });
            }
        }
        let non_negative = [("slow_speed_mps", self.slow_speed_mps), ("at_goal_distance_m", self.at_goal_distance_m)];
        for (field, value) in non_negative {
            if !(value.is_finite() && value >= 0.0) {
                return Err(FieldError { field, value, expected: "a finite number >= 0".into() });
            }
        }
        if !(1..=1000).contains(&self.speed_window) {
            return Err(FieldError {
                field: "speed_window",
                value: self.speed_window as f64,
                expected: "a whole number of intervals in 1..=1000".into(),
            });
        }
        if !(1..=1000).contains(&self.horizon_samples) {
            return Err(FieldError {
                field: "horizon_samples",
                value: self.horizon_samples as f64,
                expected: "a whole number of samples in 1..=1000".into(),
            });
        }
        Ok(())
    }
}

/// The predictive distribution of the wrist for one goal (Eq. 14), one or
/// more samples ahead of the last measurement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    pub mean: Point3<f64>,
    /// Isotropic: the same variance on each axis (m²).
    pub var_m2: f64,
    /// `Cov(X, G)` per axis (m²): 0 at a measurement, grows over a horizon.
    pub cov_goal_m2: f64,
}

impl Prediction {
    /// The wrist as measured: mean `x_t`, variance `Σ_t`, independent of the goal.
    pub fn at_measurement(params: &BehaviorParams, x_t: &Point3<f64>) -> Self {
        Prediction { mean: *x_t, var_m2: params.wrist_var_m2, cov_goal_m2: 0.0 }
    }

    /// One sample further (Eq. 14 in full): with `d` the distance from the
    /// current mean to the goal, `a = clamp(v_t dt / d, 0, 1)` (1 when at the
    /// goal), `Σ_W` from Eq. 17 with that `d`, and
    /// `Σ' = (1-a)² Σ + a² Σ_G + Σ_W + 2a(1-a) Cov(X, G)`,
    /// `Cov' = (1-a) Cov + a Σ_G`, `μ' = (1-a) μ + a μ_G`.
    pub fn advance(&self, params: &BehaviorParams, goal: &Point3<f64>, v_t: f64, dt: f64) -> Self {
        let to_goal = goal - self.mean;
        let d = to_goal.norm();
        let a = if d < params.at_goal_distance_m { 1.0 } else { (v_t * dt / d).clamp(0.0, 1.0) };
        let process_noise = if v_t < params.slow_speed_mps { d * d } else { params.moving_noise_var_m2 };
        let stay = 1.0 - a;
        let var_m2 =
            stay * stay * self.var_m2 + a * a * params.goal_var_m2 + process_noise + 2.0 * a * stay * self.cov_goal_m2;
        Prediction {
            mean: self.mean + to_goal * a,
            var_m2,
            cov_goal_m2: stay * self.cov_goal_m2 + a * params.goal_var_m2,
        }
    }
}

/// Eq. 14 under the pinned conventions: where the wrist is expected one
/// sample after `x_t` if it is heading for `goal`.
pub fn predict(params: &BehaviorParams, x_t: &Point3<f64>, goal: &Point3<f64>, v_t: f64, dt: f64) -> Prediction {
    Prediction::at_measurement(params, x_t).advance(params, goal, v_t, dt)
}

/// ln of the isotropic 3-D normal density at `x` (Eq. 15).
pub fn log_density(prediction: &Prediction, x: &Point3<f64>) -> f64 {
    let r2 = (x - prediction.mean).norm_squared();
    let two_pi_var = 2.0 * std::f64::consts::PI * prediction.var_m2;
    -1.5 * libm::log(two_pi_var) - r2 / (2.0 * prediction.var_m2)
}

/// The leaf measurement likelihood `ln p(x_{t+1} | x_{1:t}, g)` (Eq. 15).
pub fn log_likelihood(
    params: &BehaviorParams,
    x_t: &Point3<f64>,
    x_next: &Point3<f64>,
    goal: &Point3<f64>,
    v_t: f64,
    dt: f64,
) -> f64 {
    log_density(&predict(params, x_t, goal, v_t, dt), x_next)
}

#[cfg(test)]
mod tests {
    use super::*;

    const P: BehaviorParams = BehaviorParams {
        wrist_var_m2: 0.05,
        goal_var_m2: 0.05,
        slow_speed_mps: 0.2,
        moving_noise_var_m2: 0.5,
        speed_window: 5,
        at_goal_distance_m: 1e-9,
        horizon_samples: 1,
    };

    #[test]
    fn defaults_are_the_papers() {
        assert_eq!(BehaviorParams::default(), P);
    }

    #[test]
    fn slow_wrist_uses_distance_noise_and_stays_put() {
        let x = Point3::new(0.0, 0.0, 0.0);
        let g = Point3::new(0.3, 0.4, 0.0); // d = 0.5
        let p = predict(&P, &x, &g, 0.1, 1.0 / 30.0);
        let a: f64 = 0.1 / 30.0 / 0.5;
        assert!((p.mean - Point3::new(0.3 * a, 0.4 * a, 0.0)).norm() < 1e-15);
        let expected = (1.0 - a).powi(2) * 0.05 + a * a * 0.05 + 0.25;
        assert!((p.var_m2 - expected).abs() < 1e-15);
    }

    #[test]
    fn fast_wrist_uses_constant_noise() {
        let x = Point3::new(0.0, 0.0, 0.0);
        let g = Point3::new(1.0, 0.0, 0.0);
        let p = predict(&P, &x, &g, 0.2, 0.1); // exactly at the threshold: moving
        let a: f64 = 0.02;
        assert!((p.var_m2 - ((1.0 - a).powi(2) * 0.05 + a * a * 0.05 + 0.5)).abs() < 1e-15);
    }

    #[test]
    fn step_is_clamped_to_reach_the_goal() {
        let x = Point3::new(0.0, 0.0, 0.0);
        let g = Point3::new(0.01, 0.0, 0.0);
        let p = predict(&P, &x, &g, 1.0, 1.0);
        assert_eq!(p.mean, g);
        assert!((p.var_m2 - (0.05 + 0.5)).abs() < 1e-15);
    }

    #[test]
    fn wrist_at_goal_means_a_is_one() {
        let x = Point3::new(0.2, 0.2, 0.2);
        let p = predict(&P, &x, &x, 0.0, 1.0 / 30.0);
        assert_eq!(p.mean, x);
        // a = 1 and d = 0: only the goal variance remains.
        assert!((p.var_m2 - 0.05).abs() < 1e-15);
    }

    #[test]
    fn log_density_matches_the_closed_form() {
        let pred = Prediction { mean: Point3::new(0.0, 0.0, 0.0), var_m2: 0.1, cov_goal_m2: 0.0 };
        let x = Point3::new(0.1, 0.2, -0.2); // r² = 0.09
        let density = (2.0 * std::f64::consts::PI * 0.1_f64).powf(-1.5) * (-0.09_f64 / 0.2).exp();
        assert!((log_density(&pred, &x) - density.ln()).abs() < 1e-12);
    }

    #[test]
    fn far_goals_stay_finite_in_log_space() {
        let x = Point3::new(0.0, 0.0, 0.0);
        let g = Point3::new(1e6, 0.0, 0.0);
        let far = log_likelihood(&P, &x, &Point3::new(0.0, 0.0, 30.0), &g, 0.5, 0.1);
        // The density itself underflows to 0; its logarithm does not.
        assert!(far.is_finite(), "{far}");
        assert_eq!(far.exp(), 0.0, "ln p = {far} should be below f64's range");
    }

    #[test]
    fn advancing_twice_follows_eq_14_with_the_covariance_term() {
        let x = Point3::new(0.0, 0.0, 0.0);
        let g = Point3::new(1.0, 0.0, 0.0);
        let (v, dt) = (0.3, 0.1); // moving: Σ_W = 0.5
        let one = predict(&P, &x, &g, v, dt);
        let two = one.advance(&P, &g, v, dt);
        let a1: f64 = 0.03; // v dt / 1.0
        let a2: f64 = 0.03 / 0.97; // v dt / (1 - 0.03)
        let cov1 = a1 * 0.05;
        assert!((one.cov_goal_m2 - cov1).abs() < 1e-15);
        let var1 = (1.0 - a1).powi(2) * 0.05 + a1 * a1 * 0.05 + 0.5;
        assert!((one.var_m2 - var1).abs() < 1e-15);
        let var2 = (1.0 - a2).powi(2) * var1 + a2 * a2 * 0.05 + 0.5 + 2.0 * a2 * (1.0 - a2) * cov1;
        assert!((two.var_m2 - var2).abs() < 1e-15);
        assert!((two.mean.x - 0.06).abs() < 1e-15, "two steps of v dt towards the goal");
    }

    #[test]
    fn validate_names_the_field() {
        let bad = BehaviorParams { goal_var_m2: 0.0, ..P };
        let err = bad.validate().unwrap_err();
        assert_eq!(err.field, "goal_var_m2");
        let bad = BehaviorParams { speed_window: 0, ..P };
        assert_eq!(bad.validate().unwrap_err().field, "speed_window");
        let bad = BehaviorParams { horizon_samples: 0, ..P };
        assert_eq!(bad.validate().unwrap_err().field, "horizon_samples");
        assert!(P.validate().is_ok());
    }
}
