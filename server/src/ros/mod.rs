//! ROS 2 on Tandem's side: the message types it reads and writes, in their
//! CDR wire form ([`msgs`]), the topic names of the Universal Robots driver
//! and the cameras, the `[ros]` configuration, and the live bridge
//! ([`bridge`], `tandem serve --ros`). `tandem sessions import` reads
//! rosbag2 files with the same types.

pub mod bridge;
pub mod msgs;
pub mod plant;

use std::net::IpAddr;

use anyhow::{Result, anyhow};
use nalgebra::{Point3, Vector3};
use ros2_client::Name;
use serde::{Deserialize, Serialize};
use tandem_shared::robot::camera::{CameraConfig, CameraPoint, to_detection};
use tandem_shared::robot::fusion::Detection;
use tandem_shared::robot::real_cell::CommandInterface;
use tandem_shared::robot::ur5e::Joints;

/// The ROS 2 topics Tandem reads and writes (`[ros.topics]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Topics {
    /// `sensor_msgs/msg/JointState` (the UR driver's `/joint_states`).
    pub joint_states: String,
    /// `geometry_msgs/msg/WrenchStamped` at the tool.
    pub wrench: String,
    /// `std_msgs/msg/Float64`: the driver's speed scaling, in percent.
    pub speed_scaling: String,
    /// `std_msgs/msg/Bool`, reliable and transient-local (the driver
    /// publishes it on change): whether the External Control program runs.
    pub robot_program_running: String,
    /// `ur_dashboard_msgs/msg/RobotMode`, transient-local, on change.
    pub robot_mode: String,
    /// `ur_dashboard_msgs/msg/SafetyMode`, transient-local, on change.
    pub safety_mode: String,
    /// `std_msgs/msg/Float64MultiArray`: the command, published; by default
    /// the command controller's (`ros.controller`) `~/commands`.
    pub commands: Option<String>,
    /// One `geometry_msgs/msg/PointStamped` topic per camera: the right
    /// wrist, in that camera's frame (or the base frame). `{camera}` is
    /// replaced by each camera's name.
    pub wrist: String,
    /// `std_msgs/msg/String`: each state frame as the protocol's JSON, published.
    pub intentions: String,
    /// `visualization_msgs/msg/MarkerArray`: regions and wrist, published.
    pub markers: String,
}

impl Default for Topics {
    fn default() -> Self {
        Topics {
            joint_states: "/joint_states".into(),
            wrench: "/force_torque_sensor_broadcaster/wrench".into(),
            speed_scaling: "/speed_scaling_state_broadcaster/speed_scaling".into(),
            robot_program_running: "/io_and_status_controller/robot_program_running".into(),
            robot_mode: "/io_and_status_controller/robot_mode".into(),
            safety_mode: "/io_and_status_controller/safety_mode".into(),
            commands: None,
            wrist: "/camera_{camera}/wrist".into(),
            intentions: "/tandem/intentions".into(),
            markers: "/tandem/markers".into(),
        }
    }
}

/// The ROS 2 distributions the bridge can speak (one per build).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Distro {
    Humble,
    Jazzy,
}

impl Distro {
    /// The distribution this binary was built for.
    pub const BUILT: Distro = if cfg!(feature = "ros-jazzy") { Distro::Jazzy } else { Distro::Humble };

    pub fn name(self) -> &'static str {
        match self {
            Distro::Humble => "humble",
            Distro::Jazzy => "jazzy",
        }
    }
}

/// The robot's ROS 2 middleware: it decides how services map onto DDS
/// (`ros2-client`'s `ServiceMapping`), which must match the robot's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
pub enum Rmw {
    /// Fast DDS (Jazzy's and Humble's default): the "enhanced" mapping.
    #[serde(rename = "rmw_fastrtps_cpp")]
    FastRtps,
    /// Cyclone DDS: its own mapping (a request header in the payload).
    #[serde(rename = "rmw_cyclonedds_cpp")]
    CycloneDds,
}

impl Rmw {
    pub fn service_mapping(self) -> ros2_client::ServiceMapping {
        match self {
            Rmw::FastRtps => ros2_client::ServiceMapping::Enhanced,
            Rmw::CycloneDds => ros2_client::ServiceMapping::Cyclone,
        }
    }
}

/// The `[ros]` table of a workcell file: how `tandem serve --ros` joins the
/// ROS 2 graph. Every field has a default.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RosConfig {
    /// Must be the distribution this binary was built for.
    pub distro: Distro,
    /// The DDS domain; `ROS_DOMAIN_ID` if unset, else 0.
    pub domain_id: Option<u16>,
    /// The addresses DDS may use: loopback only unless listed here.
    pub interfaces: Vec<IpAddr>,
    /// How the arm is commanded: joint positions (the default), or
    /// velocities, which keep the arm moving if Tandem dies and so must be
    /// asked for by name.
    pub command_interface: CommandInterface,
    /// The ros2_control controller that takes the commands; by default the
    /// driver's forward controller for the interface.
    pub controller: Option<String>,
    /// The controller manager's node (its services are checked before every
    /// resume).
    pub controller_manager: String,
    /// The robot's middleware, for the services' DDS mapping.
    pub rmw: Rmw,
    /// The command controller's joints, in its command order.
    pub command_joints: Vec<String>,
    pub topics: Topics,
}

impl Default for RosConfig {
    fn default() -> Self {
        RosConfig {
            distro: Distro::BUILT,
            domain_id: None,
            interfaces: vec![IpAddr::from([127, 0, 0, 1])],
            command_interface: CommandInterface::Position,
            controller: None,
            controller_manager: "/controller_manager".into(),
            rmw: Rmw::FastRtps,
            command_joints: UR_JOINTS.iter().map(|j| j.to_string()).collect(),
            topics: Topics::default(),
        }
    }
}

impl RosConfig {
    /// Checks what the build and the environment can honour.
    pub fn validate(&self) -> Result<()> {
        if self.distro != Distro::BUILT {
            return Err(anyhow!(
                "ros.distro is {} but this tandem was built for {} (the wire formats differ); \
                 rebuild with `--no-default-features --features ros-{}`",
                self.distro.name(),
                Distro::BUILT.name(),
                self.distro.name()
            ));
        }
        if self.interfaces.is_empty() {
            return Err(anyhow!("ros.interfaces is empty: list at least one address (127.0.0.1 for loopback)"));
        }
        command_order(&self.command_joints)?;
        // Positions into a velocity controller (or the reverse) would move
        // the arm wildly: the names must agree with the interface.
        let (controller, topic) = (self.controller(), self.command_topic());
        let other = match self.command_interface {
            CommandInterface::Position => "velocity",
            CommandInterface::Velocity => "position",
        };
        if controller.contains(other) || topic.contains(other) {
            return Err(anyhow!(
                "ros.command_interface is {} but the command controller is {controller} ({topic}); set \
                 ros.command_interface = \"{other}\" to stream {other}s{}",
                self.command_interface.as_str(),
                if other == "velocity" { " (a lost command stream then leaves the arm moving)" } else { "" }
            ));
        }
        Name::parse(&self.controller_manager)
            .map_err(|e| anyhow!("ros.controller_manager {:?} is not a node name: {e:?}", self.controller_manager))?;
        Ok(())
    }

    /// The controller that takes Tandem's commands.
    pub fn controller(&self) -> String {
        self.controller.clone().unwrap_or_else(|| match self.command_interface {
            CommandInterface::Position => "forward_position_controller".into(),
            CommandInterface::Velocity => "forward_velocity_controller".into(),
        })
    }

    /// The command topic: the config's, else the controller's `~/commands`.
    pub fn command_topic(&self) -> String {
        self.topics.commands.clone().unwrap_or_else(|| format!("/{}/commands", self.controller()))
    }

    /// A service of the controller manager (`list_controllers`, ...).
    pub fn controller_manager_service(&self, service: &str) -> String {
        format!("{}/{service}", self.controller_manager.trim_end_matches('/'))
    }

    /// The domain id: the config's, else `ROS_DOMAIN_ID`, else 0.
    pub fn domain(&self) -> Result<u16> {
        if let Some(id) = self.domain_id {
            return Ok(id);
        }
        match std::env::var("ROS_DOMAIN_ID") {
            Ok(text) if !text.trim().is_empty() => {
                text.trim().parse().map_err(|_| anyhow!("ROS_DOMAIN_ID={text:?} is not a domain id (0-232)"))
            }
            _ => Ok(0),
        }
    }
}

/// For each command slot, the index of its joint in Tandem's order.
pub fn command_order(joints: &[String]) -> Result<[usize; 6]> {
    if joints.len() != 6 {
        return Err(anyhow!("ros.command_joints names {} joints; the UR5e has 6: {UR_JOINTS:?}", joints.len()));
    }
    let mut order = [0; 6];
    for (slot, name) in joints.iter().enumerate() {
        order[slot] = UR_JOINTS.iter().position(|j| name.ends_with(j)).ok_or_else(|| {
            anyhow!("ros.command_joints: {name:?} is not a UR joint (expected one of {UR_JOINTS:?}, maybe prefixed)")
        })?;
    }
    let mut seen = order;
    seen.sort_unstable();
    if seen != [0, 1, 2, 3, 4, 5] {
        return Err(anyhow!("ros.command_joints names a joint twice: {joints:?}"));
    }
    Ok(order)
}

/// Positions (and velocities, when given) in Tandem's joint order, by name
/// (a name may carry a prefix, as `ur_shoulder_pan_joint`).
pub fn ur_order(m: &msgs::JointState) -> Result<(Joints, Option<Joints>)> {
    let mut q = Joints::zeros();
    let mut qd = Joints::zeros();
    let mut all_velocities = m.velocity.len() == m.position.len();
    for (i, joint) in UR_JOINTS.iter().enumerate() {
        let k = m.name.iter().position(|n| n.ends_with(joint)).ok_or_else(|| {
            anyhow!("a joint state without {joint} (it names {:?}); expected the six UR joints", m.name)
        })?;
        q[i] = *m.position.get(k).ok_or_else(|| anyhow!("a joint state without a position for {joint}"))?;
        match m.velocity.get(k) {
            Some(v) => qd[i] = *v,
            None => all_velocities = false,
        }
    }
    Ok((q, all_velocities.then_some(qd)))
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

/// The UR controller's base frame, Tandem's: points in it are taken as
/// they are, and markers are published in it.
pub const BASE_FRAME: &str = "base";

/// The ROS base frame of the UR description (REP 103), turned half a turn
/// about z from the controller's `base`.
pub const BASE_LINK_FRAME: &str = "base_link";

/// A point or vector given in a base frame (`base` or `base_link`), in
/// Tandem's base frame; `None` for any other frame.
pub fn in_base_frame(frame_id: &str, v: Vector3<f64>) -> Option<Vector3<f64>> {
    match frame_id.trim_start_matches('/') {
        BASE_FRAME => Some(v),
        BASE_LINK_FRAME => Some(Vector3::new(-v.x, -v.y, v.z)),
        _ => None,
    }
}

/// A camera's wrist point as a detection in the base frame, with the
/// camera's noise model: a point in a base frame is taken as it is, one in
/// any other frame is placed by the camera's pose.
pub fn wrist_detection(
    camera: usize,
    config: &CameraConfig,
    m: &msgs::PointStamped,
    stamp: f64,
    arrival: f64,
) -> Detection {
    let p = Point3::new(m.point.x, m.point.y, m.point.z);
    let seen = CameraPoint { camera, stamp, arrival, p_camera: p };
    let mut detection = to_detection(&config.pose(), &config.covariance_camera(), &seen);
    if let Some(v) = in_base_frame(&m.header.frame_id, p.coords) {
        detection.position = Point3::from(v);
    }
    detection
}
