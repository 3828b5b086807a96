//! The ROS 2 messages Tandem uses, as serde types laid out field for field
//! like their `.msg` definitions, so that `cdr-encoding` (RustDDS's CDR
//! codec) reads and writes their wire form.

use serde::{Deserialize, Serialize};

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    pub fn seconds(&self) -> f64 {
        self.sec as f64 + self.nanosec as f64 * 1e-9
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}

/// `geometry_msgs/msg/Vector3` and `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Xyz {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// `geometry_msgs/msg/Wrench`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Wrench {
    pub force: Xyz,
    pub torque: Xyz,
}

/// `geometry_msgs/msg/WrenchStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct WrenchStamped {
    pub header: Header,
    pub wrench: Wrench,
}

/// `geometry_msgs/msg/PointStamped`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct PointStamped {
    pub header: Header,
    pub point: Xyz,
}

/// `std_msgs/msg/Float64`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Float64 {
    pub data: f64,
}

/// `std_msgs/msg/String`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct StringMessage {
    pub data: String,
}

/// `std_msgs/msg/MultiArrayDimension`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MultiArrayDimension {
    pub label: String,
    pub size: u32,
    pub stride: u32,
}

/// `std_msgs/msg/MultiArrayLayout`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MultiArrayLayout {
    pub dim: Vec<MultiArrayDimension>,
    pub data_offset: u32,
}

/// `std_msgs/msg/Float64MultiArray` (the velocity controller's command).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Float64MultiArray {
    pub layout: MultiArrayLayout,
    pub data: Vec<f64>,
}

/// `builtin_interfaces/msg/Duration`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Duration {
    pub sec: i32,
    pub nanosec: u32,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }
    }
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub position: Xyz,
    pub orientation: Quaternion,
}

/// `std_msgs/msg/ColorRGBA`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ColorRgba {
    pub r: f32,
    pub g: f32,
    pub b: f32,
    pub a: f32,
}

/// `sensor_msgs/msg/CompressedImage` (a marker's texture; Iron and later).
#[cfg(feature = "ros-jazzy")]
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage {
    pub header: Header,
    pub format: String,
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/UVCoordinate`.
#[cfg(feature = "ros-jazzy")]
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct UvCoordinate {
    pub u: f32,
    pub v: f32,
}

/// `visualization_msgs/msg/MeshFile`.
#[cfg(feature = "ros-jazzy")]
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MeshFile {
    pub filename: String,
    pub data: Vec<u8>,
}

/// `visualization_msgs/msg/Marker`, in the layout of the distribution this
/// build speaks: Iron added the texture, UV and mesh-file fields that
/// Humble lacks, and CDR has no field names, so the layout must match.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Marker {
    pub header: Header,
    pub ns: String,
    pub id: i32,
    #[serde(rename = "type")]
    pub kind: i32,
    pub action: i32,
    pub pose: Pose,
    pub scale: Xyz,
    pub color: ColorRgba,
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub points: Vec<Xyz>,
    pub colors: Vec<ColorRgba>,
    #[cfg(feature = "ros-jazzy")]
    pub texture_resource: String,
    #[cfg(feature = "ros-jazzy")]
    pub texture: CompressedImage,
    #[cfg(feature = "ros-jazzy")]
    pub uv_coordinates: Vec<UvCoordinate>,
    pub text: String,
    pub mesh_resource: String,
    #[cfg(feature = "ros-jazzy")]
    pub mesh_file: MeshFile,
    pub mesh_use_embedded_materials: bool,
}

impl Marker {
    pub const CUBE: i32 = 1;
    pub const SPHERE: i32 = 2;
    pub const ADD: i32 = 0;
    pub const DELETE: i32 = 2;
}

/// `visualization_msgs/msg/MarkerArray`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MarkerArray {
    pub markers: Vec<Marker>,
}

/// `std_msgs/msg/Bool` (the driver's `robot_program_running`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Bool {
    pub data: bool,
}

/// `ur_dashboard_msgs/msg/RobotMode` (`RUNNING` = 7; the constants are in
/// `tandem_shared::robot::streams::robot_mode_name`).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct RobotMode {
    pub mode: i8,
}

/// `ur_dashboard_msgs/msg/SafetyMode` (`NORMAL` = 1, `REDUCED` = 2, ...).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SafetyMode {
    pub mode: u8,
}

/// A request without fields: rosidl gives an empty message one byte,
/// `structure_needs_at_least_one_member`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Empty {
    pub structure_needs_at_least_one_member: u8,
}

/// `controller_manager_msgs/srv/ListControllers` request.
pub type ListControllersRequest = Empty;

/// `controller_manager_msgs/msg/ChainConnection`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChainConnection {
    pub name: String,
    pub reference_interfaces: Vec<String>,
}

/// `controller_manager_msgs/msg/ControllerState`, in the layout of the
/// distribution built: Jazzy added `is_async`, `update_rate` and
/// `exported_state_interfaces`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ControllerState {
    pub name: String,
    /// `unconfigured`, `inactive`, `active` or `finalized`.
    pub state: String,
    #[serde(rename = "type")]
    pub kind: String,
    #[cfg(feature = "ros-jazzy")]
    pub is_async: bool,
    #[cfg(feature = "ros-jazzy")]
    pub update_rate: u16,
    pub claimed_interfaces: Vec<String>,
    pub required_command_interfaces: Vec<String>,
    pub required_state_interfaces: Vec<String>,
    pub is_chainable: bool,
    pub is_chained: bool,
    #[cfg(feature = "ros-jazzy")]
    pub exported_state_interfaces: Vec<String>,
    pub reference_interfaces: Vec<String>,
    pub chain_connections: Vec<ChainConnection>,
}

/// `controller_manager_msgs/srv/ListControllers` response.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ListControllersResponse {
    pub controller: Vec<ControllerState>,
}

/// `controller_manager_msgs/srv/SwitchController` request, in the layout of
/// the distribution built: Humble still carries the deprecated
/// `start_controllers`, `stop_controllers` and `start_asap`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SwitchControllerRequest {
    pub activate_controllers: Vec<String>,
    pub deactivate_controllers: Vec<String>,
    #[cfg(feature = "ros-humble")]
    pub start_controllers: Vec<String>,
    #[cfg(feature = "ros-humble")]
    pub stop_controllers: Vec<String>,
    pub strictness: i32,
    #[cfg(feature = "ros-humble")]
    pub start_asap: bool,
    pub activate_asap: bool,
    pub timeout: Duration,
}

impl SwitchControllerRequest {
    /// `SwitchController.STRICT`: all or nothing.
    pub const STRICT: i32 = 2;

    /// A STRICT switch, as soon as possible, within `timeout` (Humble's
    /// deprecated fields left empty).
    pub fn strict(activate: Vec<String>, deactivate: Vec<String>, timeout: Duration) -> Self {
        SwitchControllerRequest {
            activate_controllers: activate,
            deactivate_controllers: deactivate,
            strictness: Self::STRICT,
            activate_asap: true,
            timeout,
            #[cfg(feature = "ros-humble")]
            start_controllers: Vec::new(),
            #[cfg(feature = "ros-humble")]
            stop_controllers: Vec::new(),
            #[cfg(feature = "ros-humble")]
            start_asap: false,
        }
    }
}

/// `controller_manager_msgs/srv/SwitchController` response (Jazzy added
/// `message`).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SwitchControllerResponse {
    pub ok: bool,
    #[cfg(feature = "ros-jazzy")]
    pub message: String,
}

/// The (package, name) of each message type, as ROS 2 names it.
pub trait RosType {
    const PACKAGE: &'static str;
    const NAME: &'static str;
}

macro_rules! ros_types {
    ($($ty:ty => $package:literal / $name:literal),* $(,)?) => {$(
        impl RosType for $ty {
            const PACKAGE: &'static str = $package;
            const NAME: &'static str = $name;
        }
        impl ros2_client::Message for $ty {}
    )*};
}

ros_types! {
    JointState => "sensor_msgs" / "JointState",
    WrenchStamped => "geometry_msgs" / "WrenchStamped",
    PointStamped => "geometry_msgs" / "PointStamped",
    Float64 => "std_msgs" / "Float64",
    StringMessage => "std_msgs" / "String",
    Float64MultiArray => "std_msgs" / "Float64MultiArray",
    MarkerArray => "visualization_msgs" / "MarkerArray",
    Bool => "std_msgs" / "Bool",
    RobotMode => "ur_dashboard_msgs" / "RobotMode",
    SafetyMode => "ur_dashboard_msgs" / "SafetyMode",
}

/// A message's definition as `ros2 bag record` stores it in a rosbag2
/// MCAP file (schema encoding `ros2msg`): the type's fields, then each type
/// it uses after a line of 80 `=` and `MSG: package/Name`. Readers of the
/// bag (`ros2 bag play`, Foxglove, the Python `rosbags`) decode the CDR
/// payloads by it. Comments and constants of the `.msg` files are left out.
pub trait Definition: RosType {
    const DEFINITION: &'static str;
}

/// A stamped message's definition: `std_msgs/Header header`, then its own
/// `fields`, the header's types, and the `sections` of the types it uses.
macro_rules! stamped_definition {
    ($fields:literal $(, $name:literal => $section:literal)*) => {
        concat!(
            "std_msgs/Header header\n", $fields,
            "================================================================================\n",
            "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n",
            "================================================================================\n",
            "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n",
            $("================================================================================\n",
            "MSG: ", $name, "\n", $section,)*
        )
    };
}

impl Definition for JointState {
    const DEFINITION: &'static str =
        stamped_definition!("string[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n");
}

impl Definition for WrenchStamped {
    const DEFINITION: &'static str = stamped_definition!(
        "geometry_msgs/Wrench wrench\n",
        "geometry_msgs/Wrench" => "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n",
        "geometry_msgs/Vector3" => "float64 x\nfloat64 y\nfloat64 z\n"
    );
}

impl Definition for PointStamped {
    const DEFINITION: &'static str = stamped_definition!(
        "geometry_msgs/Point point\n",
        "geometry_msgs/Point" => "float64 x\nfloat64 y\nfloat64 z\n"
    );
}

// The services' halves: `ros2-client` names them from the service type.
impl ros2_client::Message for Empty {}
impl ros2_client::Message for ListControllersResponse {}
impl ros2_client::Message for SwitchControllerRequest {}
impl ros2_client::Message for SwitchControllerResponse {}

/// Why a CDR payload could not be read.
#[derive(Debug, thiserror::Error)]
pub enum CdrError {
    #[error("shorter than its 4-byte encapsulation header")]
    NoHeader,
    #[error("encapsulation {0:#06x} is not plain CDR (0x0000 big-endian, 0x0001 little-endian)")]
    Encapsulation(u16),
    #[error(transparent)]
    Decode(#[from] cdr_encoding::Error),
}

/// A serialised ROS 2 message: the encapsulation header (which says the
/// byte order), then the CDR body.
pub fn from_cdr<'de, T: Deserialize<'de>>(payload: &'de [u8]) -> Result<T, CdrError> {
    let (header, body) = payload.split_first_chunk::<4>().ok_or(CdrError::NoHeader)?;
    match u16::from_be_bytes([header[0], header[1]]) {
        0x0000 => Ok(cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body)?.0),
        0x0001 => Ok(cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body)?.0),
        other => Err(CdrError::Encapsulation(other)),
    }
}

/// A message as a ROS 2 publisher sends it: little-endian CDR (the
/// rosbag2 export, and tests; the bridge's publishers encode through
/// RustDDS).
pub fn to_cdr<T: Serialize>(message: &T) -> Result<Vec<u8>, cdr_encoding::Error> {
    let mut payload = vec![0x00, 0x01, 0x00, 0x00];
    cdr_encoding::to_writer::<T, byteorder::LittleEndian, _>(&mut payload, message)?;
    Ok(payload)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_joint_state_survives_the_wire_form() {
        let message = JointState {
            header: Header { stamp: Time { sec: 12, nanosec: 500_000_000 }, frame_id: "base_link".into() },
            name: vec!["elbow_joint".into()],
            position: vec![1.25],
            velocity: vec![-0.5],
            effort: vec![],
        };
        let payload = to_cdr(&message).unwrap();
        assert_eq!(&payload[..4], &[0, 1, 0, 0]);
        assert_eq!(from_cdr::<JointState>(&payload).unwrap(), message);
        assert_eq!(message.header.stamp.seconds(), 12.5);
    }

    /// A CDR string: its length with the NUL, the bytes, the NUL.
    fn cdr_string(text: &str) -> Vec<u8> {
        let mut out = ((text.len() + 1) as u32).to_le_bytes().to_vec();
        out.extend_from_slice(text.as_bytes());
        out.push(0);
        out
    }

    fn pad(out: &mut Vec<u8>, to: usize) {
        while !(out.len() - 4).is_multiple_of(to) {
            out.push(0);
        }
    }

    /// `SwitchController.srv` field by field, in the layout of the
    /// distribution built (Humble keeps the deprecated fields), so that a
    /// layout that drifts from the `.srv` file fails here.
    #[test]
    fn a_switch_request_is_laid_out_as_the_distributions_srv_file() {
        let request =
            SwitchControllerRequest::strict(vec!["fpc".into()], vec!["sjtc".into()], Duration { sec: 2, nanosec: 5 });
        let mut expected = vec![0x00, 0x01, 0x00, 0x00];
        for list in [["fpc"], ["sjtc"]] {
            expected.extend(1u32.to_le_bytes());
            expected.extend(cdr_string(list[0]));
            pad(&mut expected, 4);
        }
        if cfg!(feature = "ros-humble") {
            expected.extend(0u32.to_le_bytes()); // start_controllers
            expected.extend(0u32.to_le_bytes()); // stop_controllers
        }
        expected.extend(2i32.to_le_bytes());
        if cfg!(feature = "ros-humble") {
            expected.push(0); // start_asap
        }
        expected.push(1); // activate_asap
        pad(&mut expected, 4);
        expected.extend(2i32.to_le_bytes());
        expected.extend(5u32.to_le_bytes());
        assert_eq!(to_cdr(&request).unwrap(), expected);
    }

    /// `ControllerState.msg` in the distribution's layout: Jazzy's
    /// `is_async`, `update_rate` and `exported_state_interfaces`, decoded
    /// from bytes written field by field.
    #[test]
    fn a_controller_list_is_read_in_the_distributions_layout() {
        // CDR pads before an aligned field, never after a string.
        let mut bytes = vec![0x00, 0x01, 0x00, 0x00];
        let count = |bytes: &mut Vec<u8>, n: u32| {
            pad(bytes, 4);
            bytes.extend(n.to_le_bytes());
        };
        let string = |bytes: &mut Vec<u8>, text: &str| {
            pad(bytes, 4);
            bytes.extend(cdr_string(text));
        };
        count(&mut bytes, 1); // one controller
        for text in ["forward_position_controller", "active", "position_controllers/JointGroupPositionController"] {
            string(&mut bytes, text);
        }
        if cfg!(feature = "ros-jazzy") {
            bytes.push(0); // is_async
            pad(&mut bytes, 2);
            bytes.extend(500u16.to_le_bytes()); // update_rate
        }
        count(&mut bytes, 1); // claimed_interfaces
        string(&mut bytes, "elbow_joint/position");
        count(&mut bytes, 0); // required_command_interfaces
        count(&mut bytes, 0); // required_state_interfaces
        bytes.extend([0, 0]); // is_chainable, is_chained
        if cfg!(feature = "ros-jazzy") {
            count(&mut bytes, 0); // exported_state_interfaces
        }
        count(&mut bytes, 0); // reference_interfaces
        count(&mut bytes, 0); // chain_connections
        let list: ListControllersResponse = from_cdr(&bytes).unwrap();
        let state = &list.controller[0];
        assert_eq!((state.name.as_str(), state.state.as_str()), ("forward_position_controller", "active"));
        assert_eq!(state.claimed_interfaces, ["elbow_joint/position"]);
        #[cfg(feature = "ros-jazzy")]
        assert_eq!(state.update_rate, 500);
    }

    #[test]
    fn each_middleware_has_its_service_mapping() {
        use ros2_client::ServiceMapping;
        assert_eq!(super::super::Rmw::FastRtps.service_mapping(), ServiceMapping::Enhanced);
        assert_eq!(super::super::Rmw::CycloneDds.service_mapping(), ServiceMapping::Cyclone);
    }

    #[test]
    fn a_payload_that_is_not_cdr_says_so() {
        assert!(matches!(from_cdr::<Time>(&[0, 1]), Err(CdrError::NoHeader)));
        assert!(matches!(from_cdr::<Time>(&[0, 9, 0, 0, 1, 2, 3, 4]), Err(CdrError::Encapsulation(9))));
    }
}
