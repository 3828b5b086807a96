//! The UR5e arm: Denavit-Hartenberg kinematics, the geometric Jacobian, and
//! damped least squares from a Cartesian twist to joint velocities.
//!
//! Data flow: joint positions → [`Ur5e::forward`] → link frames and the
//! tool pose; controller twist → [`Ur5e::dls`] → joint velocities → the
//! velocity limit ([`crate::robot::safety`]) → robot.
//!
//! The DH parameters are Universal Robots' published ones for the UR5e
//! (standard DH: `T_i = Rz(θ_i) Tz(d_i) Tx(a_i) Rx(α_i)`). Positions are in
//! metres in the robot base frame; the tool point is the flange centre.

use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, Rotation3, Translation3, UnitQuaternion, Vector3, Vector6};

/// Joint positions or velocities, base to wrist 3 (rad, rad/s).
pub type Joints = Vector6<f64>;

/// Link offsets `d` (m).
pub const D: [f64; 6] = [0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996];
/// Link lengths `a` (m).
pub const A: [f64; 6] = [0.0, -0.425, -0.3922, 0.0, 0.0, 0.0];
/// Link twists `α` (rad).
pub const ALPHA: [f64; 6] =
    [std::f64::consts::FRAC_PI_2, 0.0, 0.0, std::f64::consts::FRAC_PI_2, -std::f64::consts::FRAC_PI_2, 0.0];

/// The UR5e's maximum joint speed, every joint (rad/s): 180 °/s.
pub const MAX_JOINT_SPEED_RAD_S: f64 = std::f64::consts::PI;

/// Joint position limits (rad): ±360° for every joint but the elbow, which
/// self-collision keeps within ±180°.
pub const JOINT_LIMITS_RAD: [(f64, f64); 6] = [
    (-std::f64::consts::TAU, std::f64::consts::TAU),
    (-std::f64::consts::TAU, std::f64::consts::TAU),
    (-std::f64::consts::PI, std::f64::consts::PI),
    (-std::f64::consts::TAU, std::f64::consts::TAU),
    (-std::f64::consts::TAU, std::f64::consts::TAU),
    (-std::f64::consts::TAU, std::f64::consts::TAU),
];

/// Every frame of one configuration: `frames[0]` is the base, `frames[i]`
/// the frame after joint `i` (so `frames[6]` is the flange).
#[derive(Debug, Clone, PartialEq)]
pub struct Kinematics {
    pub frames: [Isometry3<f64>; 7],
}

impl Kinematics {
    pub fn tool(&self) -> &Isometry3<f64> {
        &self.frames[6]
    }

    pub fn tool_position(&self) -> Point3<f64> {
        Point3::from(self.frames[6].translation.vector)
    }

    /// Positions of every joint origin and the flange, for drawing the arm and
    /// for occlusion checks.
    pub fn joint_positions(&self) -> [Point3<f64>; 7] {
        self.frames.map(|f| Point3::from(f.translation.vector))
    }

    /// The geometric Jacobian (6×6): rows 0-2 the linear velocity of the
    /// flange, rows 3-5 its angular velocity, in the base frame. Column `i`
    /// is `[z_i × (p_e - p_i); z_i]` with `z_i`, `p_i` the axis and origin of
    /// joint `i + 1` (frame `i`).
    pub fn jacobian(&self) -> Matrix6<f64> {
        let p_e = self.frames[6].translation.vector;
        let mut j = Matrix6::zeros();
        for i in 0..6 {
            let z = self.frames[i].rotation * Vector3::z();
            let p = self.frames[i].translation.vector;
            let linear = z.cross(&(p_e - p));
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&linear);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
        }
        j
    }
}

/// The UR5e, mounted at `base` in the workcell; by default at the
/// identity (`Isometry3::default()`: the workcell frame *is* the base frame).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Ur5e {
    /// Pose of the robot base in the workcell frame.
    pub base: Isometry3<f64>,
}

/// One DH link transform.
fn dh(theta: f64, d: f64, a: f64, alpha: f64) -> Isometry3<f64> {
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta);
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha);
    Isometry3::from_parts(Translation3::new(0.0, 0.0, d), rz)
        * Isometry3::from_parts(Translation3::new(a, 0.0, 0.0), rx)
}

impl Ur5e {
    pub fn forward(&self, q: &Joints) -> Kinematics {
        let mut frames = [self.base; 7];
        for i in 0..6 {
            frames[i + 1] = frames[i] * dh(q[i], D[i], A[i], ALPHA[i]);
        }
        Kinematics { frames }
    }

    /// Damped least squares: the joint velocities that best produce `twist`
    /// (linear m/s, then angular rad/s), `q̇ = Jᵀ (J Jᵀ + λ² I)⁻¹ v`. The
    /// damping `λ` keeps the answer bounded near singularities, at the cost
    /// of tracking accuracy there.
    pub fn dls(&self, kinematics: &Kinematics, twist: &Vector6<f64>, damping: f64) -> Joints {
        let j = kinematics.jacobian();
        let jjt = j * j.transpose() + Matrix6::identity() * (damping * damping);
        match jjt.cholesky() {
            Some(c) => j.transpose() * c.solve(twist),
            None => Joints::zeros(),
        }
    }
}

impl Ur5e {
    /// Joint positions that put the tool point at `target` with
    /// `orientation`, found by iterating damped least squares from `seed`.
    /// `None` if it does not converge to 0.1 mm (out of reach, or a seed on
    /// the wrong side of a singularity).
    pub fn inverse(
        &self,
        target: &Point3<f64>,
        orientation: &UnitQuaternion<f64>,
        tcp_offset_m: f64,
        seed: &Joints,
    ) -> Option<Joints> {
        let mut q = *seed;
        for _ in 0..500 {
            let k = self.forward_tcp(&q, tcp_offset_m);
            let twist = twist_towards(k.tool(), target, orientation, 1.0, 0.2);
            if twist.fixed_rows::<3>(0).norm() < 1e-4 && twist.fixed_rows::<3>(3).norm() < 1e-4 {
                return Some(q);
            }
            q += self.dls(&k, &twist, 0.01);
        }
        None
    }

    /// Like [`Ur5e::forward`], with the tool point `tcp_offset_m` along the
    /// flange's z axis (the gripper's fingertips for the Hand-E).
    pub fn forward_tcp(&self, q: &Joints, tcp_offset_m: f64) -> Kinematics {
        let mut k = self.forward(q);
        k.frames[6] *= Translation3::new(0.0, 0.0, tcp_offset_m);
        k
    }
}

/// The twist that moves the tool towards `target` at up to `max_speed_mps`
/// while turning it towards `orientation`: a proportional law with gains in
/// 1/s, saturated in speed.
pub fn twist_towards(
    tool: &Isometry3<f64>,
    target: &Point3<f64>,
    orientation: &UnitQuaternion<f64>,
    gain_per_s: f64,
    max_speed_mps: f64,
) -> Vector6<f64> {
    let error = target.coords - tool.translation.vector;
    let mut linear = error * gain_per_s;
    let speed = linear.norm();
    if speed > max_speed_mps {
        linear *= max_speed_mps / speed;
    }
    let angular = orientation_error(&tool.rotation, orientation) * gain_per_s;
    Vector6::new(linear.x, linear.y, linear.z, angular.x, angular.y, angular.z)
}

/// Axis-angle vector that rotates `current` onto `desired` (base frame).
pub fn orientation_error(current: &UnitQuaternion<f64>, desired: &UnitQuaternion<f64>) -> Vector3<f64> {
    (desired * current.inverse()).scaled_axis()
}

/// The tool pointing straight down (flange z along −z of the base), the
/// pose for pushing parts into the table.
pub fn tool_down() -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::new(
        1.0, 0.0, 0.0, //
        0.0, -1.0, 0.0, //
        0.0, 0.0, -1.0,
    )))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    fn close(a: Point3<f64>, b: Point3<f64>) -> bool {
        (a - b).norm() < 1e-9
    }

    #[test]
    fn zero_pose_is_the_arm_stretched_out_along_minus_x() {
        // At q = 0 the UR5e lies horizontal: the flange is at
        // (a2 + a3, -(d4 + d6), d1 - d5).
        let k = Ur5e::default().forward(&Joints::zeros());
        let expected = Point3::new(-0.425 - 0.3922, -(0.1333 + 0.0996), 0.1625 - 0.0997);
        assert!(close(k.tool_position(), expected), "{}", k.tool_position());
    }

    #[test]
    fn upright_pose_stacks_the_links_vertically() {
        // q = (0, -90°, 0, -90°, 0, 0): upper arm and forearm point up.
        let q = Joints::new(0.0, -FRAC_PI_2, 0.0, -FRAC_PI_2, 0.0, 0.0);
        let k = Ur5e::default().forward(&q);
        let expected = Point3::new(0.0, -(0.1333 + 0.0996), 0.1625 + 0.425 + 0.3922 + 0.0997);
        assert!(close(k.tool_position(), expected), "{}", k.tool_position());
        // The elbow sits on top of the upper arm.
        let elbow = k.joint_positions()[2];
        assert!(close(elbow, Point3::new(0.0, 0.0, 0.1625 + 0.425)), "{elbow}");
    }

    #[test]
    fn base_rotation_turns_the_whole_arm() {
        let q = Joints::new(FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0);
        let k = Ur5e::default().forward(&q);
        // (x, y) = (-0.8172, -0.2329) rotated by 90° about z.
        let expected = Point3::new(0.1333 + 0.0996, -0.425 - 0.3922, 0.1625 - 0.0997);
        assert!(close(k.tool_position(), expected), "{}", k.tool_position());
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let robot = Ur5e::default();
        for q in [
            Joints::new(0.1, -1.2, 1.4, -1.8, -1.5, 0.3),
            Joints::new(-0.7, -0.5, 0.9, 0.2, 1.1, -2.0),
            Joints::new(2.0, -2.2, -1.0, -0.4, 0.6, 1.0),
        ] {
            let k = robot.forward(&q);
            let j = k.jacobian();
            let h = 1e-6;
            for i in 0..6 {
                let mut plus = q;
                let mut minus = q;
                plus[i] += h;
                minus[i] -= h;
                let (kp, km) = (robot.forward(&plus), robot.forward(&minus));
                let linear = (kp.tool_position() - km.tool_position()) / (2.0 * h);
                let angular = orientation_error(&km.tool().rotation, &kp.tool().rotation) / (2.0 * h);
                for r in 0..3 {
                    assert!((j[(r, i)] - linear[r]).abs() < 1e-6, "linear {r},{i}");
                    assert!((j[(r + 3, i)] - angular[r]).abs() < 1e-6, "angular {r},{i}");
                }
            }
        }
    }

    #[test]
    fn dls_reproduces_a_reachable_twist() {
        let robot = Ur5e::default();
        let q = Joints::new(0.1, -1.2, 1.4, -1.8, -1.5, 0.3);
        let k = robot.forward(&q);
        let twist = Vector6::new(0.05, -0.02, 0.03, 0.0, 0.1, 0.0);
        let qd = robot.dls(&k, &twist, 1e-4);
        let achieved = k.jacobian() * qd;
        assert!((achieved - twist).norm() < 1e-6, "{achieved}");
    }

    #[test]
    fn dls_stays_bounded_at_a_singularity() {
        // Fully stretched (q = 0) is singular: the answer is finite and small.
        let robot = Ur5e::default();
        let k = robot.forward(&Joints::zeros());
        let qd = robot.dls(&k, &Vector6::new(-0.5, 0.0, 0.0, 0.0, 0.0, 0.0), 0.05);
        assert!(qd.iter().all(|v| v.is_finite()) && qd.norm() < 50.0, "{qd}");
    }

    #[test]
    fn inverse_kinematics_reaches_a_pose_in_front_of_the_robot() {
        let robot = Ur5e::default();
        let target = Point3::new(0.30, 0.05, 0.30);
        let seed = Joints::new(std::f64::consts::PI, -1.4, 1.6, -1.77, -1.57, 0.0);
        let q = robot.inverse(&target, &tool_down(), 0.15, &seed).expect("reachable");
        let k = robot.forward_tcp(&q, 0.15);
        assert!((k.tool_position() - target).norm() < 2e-4);
        let z = k.tool().rotation * Vector3::z();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-3);
    }

    #[test]
    fn tool_down_points_the_flange_at_the_table() {
        let z = tool_down() * Vector3::z();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
    }
}
