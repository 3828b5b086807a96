//! `tandem sessions export FILE --rosbag2 OUT`: a session's inputs as a
//! rosbag2 bag, the ROS messages `tandem sessions import` reads, so that
//! `ros2 bag play OUT` feeds a recorded session back to a ROS graph, and
//! importing the export gives the session's decisions again.
//!
//! The bag is what `ros2 bag record -s mcap` writes: a folder `OUT` holding
//! `OUT_0.mcap` (profile `ros2`, schemas `ros2msg` with each type's
//! definition, messages CDR, chunks zstd) and `metadata.yaml` (format
//! version 9, Jazzy's). `metadata.yaml` is written as JSON, which is YAML
//! 1.2 in flow style: yaml-cpp (rosbag2) and every YAML reader read it.
//!
//! What each input becomes, on the topics of `--topics` (default the UR
//! driver's, as for the import):
//! - `/tandem/joint_states` → `sensor_msgs/JointState` (the six UR joints by
//!   name, positions and velocities), at the frame that recorded them (the
//!   30 Hz tick). A frame from before the first measurement holds zeros in
//!   its place and is left out.
//! - `/tandem/wrench` → `geometry_msgs/WrenchStamped` in `tool0`, every
//!   sample (a message holds a frame's samples, logged at the first one's
//!   time; the others are stamped after it by their sample times). A session keeps the force's magnitude, not its direction, so
//!   the export puts it on z (the import reads the magnitude back exactly).
//! - `/tandem/camera/detections` → one `geometry_msgs/PointStamped` topic
//!   per camera (`wrist` with `{camera}`), in the base frame `base`.
//!
//! Stamps: each message's header stamp and its log time are the session's
//! log time of that input (Unix epoch; the capture stamp of a detection,
//! the sample time of a force). A session whose log times count from 0
//! (written before epoch log times) exports stamps from 1970, consistently.
//!
//! An import of the export runs the same 30 Hz grid and the same decisions
//! when the session's first input is a force sample or a detection, as in
//! any session of a running cell (the grid starts at the bag's first stamp).

use std::collections::BTreeMap;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use serde::Serialize;
use tandem_shared::protocol::DetectionReport;
use tandem_shared::session::topics::{self, JointStates};

use crate::record::{FileMessages, OnCollision, create_new};
use crate::ros::msgs::{Definition, Header, JointState, PointStamped, Time, Wrench, WrenchStamped, Xyz, to_cdr};
use crate::ros::{BASE_FRAME, Topics, UR_JOINTS};

/// The force sensor's frame on a UR's flange.
pub const TOOL_FRAME: &str = "tool0";

/// What an export wrote.
#[derive(Debug)]
pub struct Exported {
    /// The bag's folder and its MCAP file.
    pub bag: PathBuf,
    pub file: PathBuf,
    /// Messages per ROS topic.
    pub counts: BTreeMap<String, u64>,
    /// From the first stamp to the last (s).
    pub duration_s: f64,
}

/// Writes the inputs of `session` as the rosbag2 bag `out`, a folder that
/// must not exist yet (nothing is overwritten). A damaged session is
/// refused, and the partial bag removed: repair it first.
pub fn export_rosbag2(session: &Path, out: &Path, topics: &Topics) -> Result<Exported> {
    let mut messages = FileMessages::open(session)?;
    let name = out
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .ok_or_else(|| anyhow!("{}: a bag is a folder; name it", out.display()))?;
    if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::create_dir_all(parent).with_context(|| format!("cannot create {}", parent.display()))?;
    }
    std::fs::create_dir(out).map_err(|e| match e.kind() {
        std::io::ErrorKind::AlreadyExists => {
            anyhow!("{} already exists; it is not overwritten (choose another --rosbag2, or remove it)", out.display())
        }
        _ => anyhow!("cannot create {}: {e}", out.display()),
    })?;
    let written = (|| {
        let file_name = format!("{name}_0.mcap");
        let (file, path) = create_new(&out.join(&file_name), OnCollision::Refuse)?;
        let mut bag = BagWriter::new(BufWriter::new(file))?;
        for message in messages.by_ref() {
            bag.take(&message, topics).with_context(|| {
                format!("{}: a {} message at {} ns", session.display(), message.channel.topic, message.log_time)
            })?;
        }
        if let Some(damage) = &messages.damage {
            bail!(
                "{}: damaged ({damage}), or still being recorded; `tandem sessions repair` it, then export the repair",
                session.display()
            );
        }
        if bag.counts.is_empty() {
            bail!("{}: no joint states, forces or detections to export", session.display());
        }
        let metadata = bag.finish(&file_name)?;
        let (yaml, _) = create_new(&out.join("metadata.yaml"), OnCollision::Refuse)?;
        let mut yaml = BufWriter::new(yaml);
        serde_json::to_writer_pretty(&mut yaml, &metadata)?;
        yaml.write_all(b"\n")?;
        yaml.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        let info = &metadata.rosbag2_bagfile_information;
        let counts =
            info.topics_with_message_count.iter().map(|t| (t.topic_metadata.name.clone(), t.message_count)).collect();
        Ok(Exported { bag: out.to_owned(), file: path, counts, duration_s: info.duration.nanoseconds as f64 * 1e-9 })
    })();
    if written.is_err() {
        // Only what this call created: the folder was new.
        let _ = std::fs::remove_dir_all(out);
    }
    written
}

/// The bag's MCAP file as it is written: a channel per topic, registered
/// when its first message comes, and the counts `metadata.yaml` gives.
struct BagWriter<W: Write + std::io::Seek> {
    mcap: mcap::Writer<W>,
    /// Channel id and ROS type of each topic, in the order they came.
    channels: BTreeMap<String, (u16, String)>,
    order: Vec<String>,
    counts: BTreeMap<String, u64>,
    /// The first and last stamp (ns).
    span_ns: Option<(u64, u64)>,
    sequence: u32,
}

impl<W: Write + std::io::Seek> BagWriter<W> {
    fn new(writer: W) -> Result<Self> {
        let mcap = mcap::WriteOptions::new()
            .profile("ros2")
            .library(concat!("tandem ", env!("CARGO_PKG_VERSION")))
            .compression(Some(mcap::Compression::Zstd))
            .compression_threads(0)
            .create(writer)?;
        Ok(BagWriter {
            mcap,
            channels: BTreeMap::new(),
            order: Vec::new(),
            counts: BTreeMap::new(),
            span_ns: None,
            sequence: 0,
        })
    }

    /// One session message: an input becomes its ROS message; the rest
    /// (outputs, configuration) is not part of a bag.
    fn take(&mut self, message: &mcap::Message<'_>, topics: &Topics) -> Result<()> {
        let stamp_ns = message.log_time;
        let stamp = ros_time(stamp_ns)?;
        match message.channel.topic.as_str() {
            topics::JOINT_STATES => {
                let joints: JointStates = serde_json::from_slice(&message.data)?;
                if joints.position == [0.0; 6] {
                    return Ok(()); // before the first measurement
                }
                let m = JointState {
                    header: Header { stamp, frame_id: String::new() },
                    name: UR_JOINTS.iter().map(|j| j.to_string()).collect(),
                    position: joints.position.to_vec(),
                    velocity: joints.velocity.to_vec(),
                    effort: Vec::new(),
                };
                self.write(&topics.joint_states, stamp_ns, &m)
            }
            topics::WRENCH => {
                let samples = topics::Wrench::samples_of(&message.data)?;
                let Some(first_t) = samples.first().map(|s| s.t) else { return Ok(()) };
                for force in samples {
                    // The message's log time is its first sample's; the
                    // others follow by their sample times.
                    let stamp_ns = stamp_ns + ((force.t - first_t).max(0.0) * 1e9).round() as u64;
                    let m = WrenchStamped {
                        header: Header { stamp: ros_time(stamp_ns)?, frame_id: TOOL_FRAME.into() },
                        wrench: Wrench { force: Xyz { x: 0.0, y: 0.0, z: force.force_n }, torque: Xyz::default() },
                    };
                    self.write(&topics.wrench, stamp_ns, &m)?;
                }
                Ok(())
            }
            topics::DETECTIONS => {
                let detection: DetectionReport = serde_json::from_slice(&message.data)?;
                let p = detection.position;
                let m = PointStamped {
                    header: Header { stamp, frame_id: BASE_FRAME.into() },
                    point: Xyz { x: p.x, y: p.y, z: p.z },
                };
                self.write(&topics.wrist_of(&detection.camera), stamp_ns, &m)
            }
            _ => Ok(()),
        }
    }

    fn write<M: Definition + Serialize>(&mut self, topic: &str, stamp_ns: u64, message: &M) -> Result<()> {
        let channel_id = match self.channels.get(topic) {
            Some((id, _)) => *id,
            None => {
                let ros_type = format!("{}/msg/{}", M::PACKAGE, M::NAME);
                let schema = self.mcap.add_schema(&ros_type, "ros2msg", M::DEFINITION.as_bytes())?;
                let id = self.mcap.add_channel(schema, topic, "cdr", &BTreeMap::new())?;
                self.channels.insert(topic.to_owned(), (id, ros_type));
                self.order.push(topic.to_owned());
                id
            }
        };
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: stamp_ns,
            publish_time: stamp_ns,
        };
        self.mcap.write_to_known_channel(&header, &to_cdr(message)?)?;
        *self.counts.entry(topic.to_owned()).or_default() += 1;
        let (first, last) = self.span_ns.unwrap_or((stamp_ns, stamp_ns));
        self.span_ns = Some((first.min(stamp_ns), last.max(stamp_ns)));
        Ok(())
    }

    /// Closes the MCAP file; the bag's `metadata.yaml`.
    fn finish(mut self, file_name: &str) -> Result<Metadata> {
        self.mcap.finish()?;
        let mut inner = self.mcap.into_inner();
        inner.flush()?;
        let (first, last) = self.span_ns.unwrap_or_default();
        let duration = Nanoseconds { nanoseconds: last - first };
        let starting_time = SinceEpoch { nanoseconds_since_epoch: first };
        let message_count = self.counts.values().sum();
        let topics_with_message_count = self
            .order
            .iter()
            .map(|topic| TopicCount {
                topic_metadata: TopicMetadata {
                    name: topic.clone(),
                    r#type: self.channels[topic].1.clone(),
                    serialization_format: "cdr",
                    offered_qos_profiles: Vec::new(),
                    type_description_hash: String::new(),
                },
                message_count: self.counts[topic],
            })
            .collect();
        Ok(Metadata {
            rosbag2_bagfile_information: BagInformation {
                version: 9,
                storage_identifier: "mcap",
                duration,
                starting_time,
                message_count,
                topics_with_message_count,
                compression_format: "",
                compression_mode: "",
                relative_file_paths: vec![file_name.to_owned()],
                files: vec![FileInformation { path: file_name.to_owned(), starting_time, duration, message_count }],
                custom_data: BTreeMap::new(),
                ros_distro: "jazzy",
            },
        })
    }
}

/// A log time as `builtin_interfaces/Time`, whose seconds are an `i32`.
fn ros_time(ns: u64) -> Result<Time> {
    let sec = i32::try_from(ns / 1_000_000_000)
        .map_err(|_| anyhow!("{ns} ns since the epoch is beyond builtin_interfaces/Time (2038)"))?;
    Ok(Time { sec, nanosec: (ns % 1_000_000_000) as u32 })
}

// `metadata.yaml`, as rosbag2's `rosbag2_storage/yaml.hpp` names its fields
// (version 9). QoS profiles are not recorded in a session: the list is
// empty, and `ros2 bag play` publishes with its defaults.

#[derive(Debug, Serialize)]
struct Metadata {
    rosbag2_bagfile_information: BagInformation,
}

#[derive(Debug, Serialize)]
struct BagInformation {
    version: u32,
    storage_identifier: &'static str,
    duration: Nanoseconds,
    starting_time: SinceEpoch,
    message_count: u64,
    topics_with_message_count: Vec<TopicCount>,
    compression_format: &'static str,
    compression_mode: &'static str,
    relative_file_paths: Vec<String>,
    files: Vec<FileInformation>,
    custom_data: BTreeMap<String, String>,
    ros_distro: &'static str,
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Nanoseconds {
    nanoseconds: u64,
}

#[derive(Debug, Clone, Copy, Serialize)]
struct SinceEpoch {
    nanoseconds_since_epoch: u64,
}

#[derive(Debug, Serialize)]
struct TopicCount {
    topic_metadata: TopicMetadata,
    message_count: u64,
}

#[derive(Debug, Serialize)]
struct TopicMetadata {
    name: String,
    r#type: String,
    serialization_format: &'static str,
    offered_qos_profiles: Vec<serde_json::Value>,
    type_description_hash: String,
}

#[derive(Debug, Serialize)]
struct FileInformation {
    path: String,
    starting_time: SinceEpoch,
    duration: Nanoseconds,
    message_count: u64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::msgs::from_cdr;

    #[test]
    fn a_log_time_is_a_ros_time_until_2038() {
        assert_eq!(ros_time(1_700_000_000_250_000_001).unwrap(), Time { sec: 1_700_000_000, nanosec: 250_000_001 });
        assert!(ros_time(3_000_000_000_000_000_000).unwrap_err().to_string().contains("2038"));
    }

    #[test]
    fn each_input_becomes_its_ros_message_and_outputs_stay_out() {
        let mut bag = BagWriter::new(std::io::Cursor::new(Vec::new())).unwrap();
        let topics = Topics::default();
        let channel = |topic: &str| {
            std::sync::Arc::new(mcap::Channel {
                id: 1,
                topic: topic.into(),
                schema: None,
                message_encoding: "json".into(),
                metadata: BTreeMap::new(),
            })
        };
        let message = |topic: &str, json: &str| mcap::Message {
            channel: channel(topic),
            sequence: 0,
            log_time: 1_700_000_000_500_000_000,
            publish_time: 0,
            data: json.as_bytes().to_vec().into(),
        };
        let joints = r#"{"t":0.5,"position":[1,2,3,4,5,6],"velocity":[0,0,0,0,0,0.5]}"#;
        bag.take(&message(topics::JOINT_STATES, joints), &topics).unwrap();
        let unmeasured = r#"{"t":0.0,"position":[0,0,0,0,0,0],"velocity":[0,0,0,0,0,0]}"#;
        bag.take(&message(topics::JOINT_STATES, unmeasured), &topics).unwrap();
        // A session's from before frames' samples were batched: one each.
        bag.take(&message(topics::WRENCH, r#"{"t":0.5,"force_n":3.25}"#), &topics).unwrap();
        let batch = r#"{"samples":[{"t":0.5,"force_n":1.0},{"t":0.502,"force_n":2.0}]}"#;
        bag.take(&message(topics::WRENCH, batch), &topics).unwrap();
        let seen = r#"{"camera":"top","stamp":0.5,"position":[0.5,-0.25,0.75]}"#;
        bag.take(&message(topics::DETECTIONS, seen), &topics).unwrap();
        bag.take(&message(topics::STATE, "{}"), &topics).unwrap();
        let expected: BTreeMap<String, u64> = [
            ("/joint_states".to_owned(), 1),
            ("/force_torque_sensor_broadcaster/wrench".to_owned(), 3),
            ("/camera_top/wrist".to_owned(), 1),
        ]
        .into();
        assert_eq!(bag.counts, expected, "the unmeasured joints and the state frame are left out");
        assert_eq!(
            bag.span_ns,
            Some((1_700_000_000_500_000_000, 1_700_000_000_502_000_000)),
            "each at its sample time"
        );
        let metadata = bag.finish("b_0.mcap").unwrap();
        let info = serde_json::to_value(&metadata).unwrap()["rosbag2_bagfile_information"].clone();
        assert_eq!(info["message_count"], 5);
        assert_eq!(info["starting_time"]["nanoseconds_since_epoch"], 1_700_000_000_500_000_000u64);
        let types: Vec<&str> = info["topics_with_message_count"]
            .as_array()
            .unwrap()
            .iter()
            .map(|t| t["topic_metadata"]["type"].as_str().unwrap())
            .collect();
        assert_eq!(
            types,
            ["sensor_msgs/msg/JointState", "geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/PointStamped"]
        );
    }

    #[test]
    fn the_force_magnitude_comes_back_exactly() {
        for force_n in [0.0, 0.1, 3.0, 20.000000000000004, 1234.5678] {
            let m = WrenchStamped {
                header: Header::default(),
                wrench: Wrench { force: Xyz { x: 0.0, y: 0.0, z: force_n }, torque: Xyz::default() },
            };
            let back: WrenchStamped = from_cdr(&to_cdr(&m).unwrap()).unwrap();
            let f = back.wrench.force;
            assert_eq!((f.x * f.x + f.y * f.y + f.z * f.z).sqrt(), force_n, "as the import computes it");
        }
    }
}
