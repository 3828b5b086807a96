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

/// A message as a ROS 2 publisher sends it: little-endian CDR. (Tests
/// only, until Tandem publishes.)
#[cfg(test)]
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

    #[test]
    fn a_payload_that_is_not_cdr_says_so() {
        assert!(matches!(from_cdr::<Time>(&[0, 1]), Err(CdrError::NoHeader)));
        assert!(matches!(from_cdr::<Time>(&[0, 9, 0, 0, 1, 2, 3, 4]), Err(CdrError::Encapsulation(9))));
    }
}
