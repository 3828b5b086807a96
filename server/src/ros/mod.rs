//! ROS 2 on Tandem's side: the message types it reads and writes, in their
//! CDR wire form, and the topic names of the Universal Robots driver and
//! the cameras. `tandem sessions import` reads rosbag2 files with them.

pub mod msgs;

use serde::Deserialize;

/// The ROS 2 topics Tandem reads, from a config file's `[ros]` table.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Topics {
    /// `sensor_msgs/msg/JointState` (the UR driver's `/joint_states`).
    pub joint_states: String,
    /// `geometry_msgs/msg/WrenchStamped` at the tool.
    pub wrench: String,
    /// One `geometry_msgs/msg/PointStamped` topic per camera: the right
    /// wrist, in that camera's frame (or the base frame). `{camera}` is
    /// replaced by each camera's name.
    pub wrist: String,
}

impl Default for Topics {
    fn default() -> Self {
        Topics {
            joint_states: "/joint_states".into(),
            wrench: "/force_torque_sensor_broadcaster/wrench".into(),
            wrist: "/camera_{camera}/wrist".into(),
        }
    }
}

impl Topics {
    /// The wrist topic of the camera named `camera`.
    pub fn wrist_of(&self, camera: &str) -> String {
        self.wrist.replace("{camera}", camera)
    }
}

/// The UR5e's joints, in the order of Tandem's kinematics (and the driver's
/// velocity controller).
pub const UR_JOINTS: [&str; 6] =
    ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"];

/// Frame ids that name the robot base: points in them are taken as they are.
pub const BASE_FRAMES: [&str; 2] = ["base_link", "base"];
