//! The joint velocity limit: the last stage of every path to the joints.
//!
//! Data flow: any controller's joint velocities → [`VelocityLimit::apply`]
//! → robot (simulated or real). Nothing reaches the joints around it.
//!
//! The paper runs the UR5e at 30 % of its maximum speed (Sec. V-A). The
//! limit scales the whole command down uniformly, so the tool keeps moving in
//! the direction the controller asked for, only slower; it stops any joint
//! at its position limit; and it turns a command that is not finite into a
//! stop.

use serde::{Deserialize, Serialize};

use crate::robot::ur5e::{JOINT_LIMITS_RAD, Joints, MAX_JOINT_SPEED_RAD_S};

/// The velocity limit of Sec. V-A.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(default, deny_unknown_fields)]
pub struct VelocityLimit {
    /// Fraction of the UR5e's 180 °/s joint speed that any joint may reach.
    pub speed_fraction: f64,
}

impl Default for VelocityLimit {
    fn default() -> Self {
        VelocityLimit { speed_fraction: 0.3 }
    }
}

impl VelocityLimit {
    /// The fastest any joint may turn (rad/s).
    pub fn max_joint_speed_rad_s(&self) -> f64 {
        MAX_JOINT_SPEED_RAD_S * self.speed_fraction.clamp(0.0, 1.0)
    }

    /// The command the joints may receive for `desired` at positions `q`,
    /// over one control period `dt_s`. `scaling` is the robot's own speed
    /// scaling (1 in simulation; the driver's value on a real UR5e).
    pub fn apply(&self, q: &Joints, desired: &Joints, dt_s: f64, scaling: f64) -> Joints {
        if !desired.iter().all(|v| v.is_finite()) || !q.iter().all(|v| v.is_finite()) {
            return Joints::zeros();
        }
        let max = self.max_joint_speed_rad_s() * scaling.clamp(0.0, 1.0);
        let mut qd = *desired;
        // Uniform scaling keeps the direction of motion.
        let fastest = qd.amax();
        if fastest > max {
            qd *= if fastest > 0.0 { max / fastest } else { 0.0 };
        }
        // Never drive a joint past its position limit within this period.
        if dt_s > 0.0 {
            for (i, &(low, high)) in JOINT_LIMITS_RAD.iter().enumerate() {
                let next = q[i] + qd[i] * dt_s;
                if next > high {
                    qd[i] = ((high - q[i]) / dt_s).clamp(0.0, max);
                } else if next < low {
                    qd[i] = ((low - q[i]) / dt_s).clamp(-max, 0.0);
                }
            }
        }
        qd
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const DT: f64 = 0.002;

    #[test]
    fn thirty_percent_of_180_degrees_per_second() {
        let limit = VelocityLimit::default();
        assert!((limit.max_joint_speed_rad_s() - 0.3 * std::f64::consts::PI).abs() < 1e-15);
    }

    #[test]
    fn scaling_keeps_the_direction() {
        let limit = VelocityLimit::default();
        let desired = Joints::new(4.0, -2.0, 1.0, 0.0, 0.5, -0.25);
        let out = limit.apply(&Joints::zeros(), &desired, DT, 1.0);
        let k = out[0] / desired[0];
        assert!((out - desired * k).norm() < 1e-12);
        assert!((out[0] - limit.max_joint_speed_rad_s()).abs() < 1e-12);
    }

    #[test]
    fn non_finite_commands_stop_the_robot() {
        let limit = VelocityLimit::default();
        let desired = Joints::new(f64::NAN, 0.1, 0.0, 0.0, 0.0, 0.0);
        assert_eq!(limit.apply(&Joints::zeros(), &desired, DT, 1.0), Joints::zeros());
    }

    #[test]
    fn a_joint_at_its_limit_does_not_go_further() {
        let limit = VelocityLimit::default();
        let q = Joints::new(0.0, 0.0, std::f64::consts::PI, 0.0, 0.0, 0.0);
        let out = limit.apply(&q, &Joints::new(0.0, 0.0, 0.5, 0.0, 0.0, 0.0), DT, 1.0);
        assert_eq!(out[2], 0.0);
        let back = limit.apply(&q, &Joints::new(0.0, 0.0, -0.5, 0.0, 0.0, 0.0), DT, 1.0);
        assert_eq!(back[2], -0.5, "moving away from the limit is allowed");
    }

    fn any_value() -> impl Strategy<Value = f64> {
        prop_oneof![
            8 => -100.0..100.0f64,
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(-1e300),
        ]
    }

    proptest! {
        #[test]
        fn no_command_exceeds_the_limit(
            desired in prop::array::uniform6(any_value()),
            q in prop::array::uniform6(-7.0..7.0f64),
            fraction in 0.0..=1.0f64,
            scaling in -0.5..1.5f64,
        ) {
            let limit = VelocityLimit { speed_fraction: fraction };
            let out = limit.apply(&Joints::from(q), &Joints::from(desired), DT, scaling);
            let max = limit.max_joint_speed_rad_s() * scaling.clamp(0.0, 1.0);
            for v in out.iter() {
                prop_assert!(v.is_finite());
                prop_assert!(v.abs() <= max * (1.0 + 1e-12), "{v} > {max}");
            }
            for (i, &(low, high)) in JOINT_LIMITS_RAD.iter().enumerate() {
                let next = q[i] + out[i] * DT;
                let inside_before = (low..=high).contains(&q[i]);
                if inside_before {
                    prop_assert!((low - 1e-12..=high + 1e-12).contains(&next), "joint {i} leaves its range");
                }
            }
        }
    }
}
