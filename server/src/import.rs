//! `tandem sessions import`: a rosbag2 recording (MCAP, CDR-encoded ROS 2
//! messages) of a real workcell turned into a Tandem session, which then
//! replays, and re-runs with other thresholds, like any recorded one.
//!
//! The bag is one MCAP file, or a bag's folder as `ros2 bag record` (and
//! `tandem sessions export`) writes it: its `.mcap` files are read in the
//! order of their split index (`NAME_0.mcap`, `NAME_1.mcap`, ...), one
//! stream of messages.
//!
//! Data flow, in the bag's stamp order: joint states → forward kinematics
//! (the end-effector); wrench → force magnitude → the flow's force input;
//! each camera's wrist point → the same fusion filter as the live system →
//! at 30 Hz a tracking step. Every call into the flow is logged
//! (`/tandem/flow_inputs`), and a state frame is written at each tracking
//! tick, through the recorder's own writer.
//!
//! Conventions:
//! - Time is each message's header stamp, from the earliest believable
//!   stamp in the bag (a session starts at 0). A stamp more than
//!   [`STAMP_SLACK_S`] outside the bag's own receive times is not believed
//!   (one message stamped 0 would otherwise make a session of decades);
//!   the session ends at `--max-duration`. Both are skipped and counted.
//! - The bag is streamed, never loaded: stamp order comes from a buffer of
//!   [`REORDER_S`], and a message later than that is skipped and counted.
//! - A wrist point whose `frame_id` is the base frame (`base_link`, `base`)
//!   is taken as it is (`base_link` is `base` turned half a turn about z,
//!   REP 103); any other frame is that camera's optical frame, and
//!   the camera's pose in the config places it.
//! - The flow runs in the same cell core as the live systems
//!   (`tandem_shared::robot::core`), which also gates the wrist on its
//!   newest detection as a real cell does. Its tick is the offline one:
//!   every tick of the 30 Hz grid, however sparse the bag.
//! - There is no controller: nothing takes tasks off the queue, so the
//!   queue shows what Tandem would have asked the robot to do.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{Context, Result, anyhow, bail};
use nalgebra::Point3;
use tandem_shared::Thresholds;
use tandem_shared::flow::itvt::{Flow, ItvtConfig};
use tandem_shared::protocol::{DetectionReport, ForceSample, PlantFrame, StateFrame};
use tandem_shared::robot::controller::System;
use tandem_shared::robot::core::{CellCore, WristGate};
use tandem_shared::robot::fusion::Detection;
use tandem_shared::robot::ur5e::Joints;
use tandem_shared::robot::workcell::Workcell;
use tandem_shared::session::topics::SessionConfig;

use crate::record::{FileMessages, OnCollision, Record, SessionWriter, create_new};
use crate::ros::msgs::{JointState, PointStamped, WrenchStamped, from_cdr};
use crate::ros::{Topics, ur_order, wrist_detection};

/// What an import did.
#[derive(Debug)]
pub struct Imported {
    /// Where the session was written (a suffix is added to a default name
    /// that is taken).
    pub path: std::path::PathBuf,
    pub messages: u64,
    pub frames: u64,
    pub events: usize,
    pub duration_s: f64,
    /// Messages on Tandem's topics that were not imported, and why.
    pub skipped: Skipped,
}

/// Messages left out of an import, by reason.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Skipped {
    /// Stamped more than [`STAMP_SLACK_S`] outside the bag's own receive
    /// times (a stamp of 0 from `ros2 topic pub`, a clock that jumped).
    pub outside_bag: u64,
    /// Stamped more than `--max-duration` after the first stamp.
    pub beyond_max_duration: u64,
    /// Stamped more than [`REORDER_S`] before a message already imported.
    pub late: u64,
}

impl Skipped {
    pub fn total(&self) -> u64 {
        self.outside_bag + self.beyond_max_duration + self.late
    }
}

/// A header stamp is believed when it lies within this much of the bag's
/// own receive times (MCAP log times); NTP keeps lab machines within
/// milliseconds, so a minute is generous.
pub const STAMP_SLACK_S: f64 = 60.0;
/// How far out of stamp order the bag's messages may be (s): messages are
/// put in stamp order through a buffer of this span, as a time sequencer
/// does, so the bag is streamed rather than loaded and sorted.
pub const REORDER_S: f64 = 1.0;
/// The longest session an import writes by default (s): four hours.
pub const DEFAULT_MAX_DURATION_S: f64 = 4.0 * 3600.0;

/// One bag message Tandem reads, decoded.
enum Input {
    Joints(JointState),
    Wrench(WrenchStamped),
    Wrist { camera: usize, point: PointStamped },
}

/// Reads `bag` and writes the session `out`, at most `max_duration_s` long.
///
/// The bag is streamed three times (memory is one record and the reorder
/// buffer, whatever its size): the receive times of Tandem's topics, then
/// the first believable stamp, then the import in stamp order.
pub fn import(
    bag: &Path,
    out: &Path,
    on_collision: OnCollision,
    cell: &Workcell,
    topics: &Topics,
    thresholds: Thresholds,
    max_duration_s: f64,
) -> Result<Imported> {
    let bag_reader = BagReader::new(bag, cell, topics)?;
    let window = bag_reader.stamp_window()?;
    let mut skipped = Skipped::default();
    let mut t0 = f64::INFINITY;
    bag_reader.for_each(|stamp, _| {
        if window.contains(&stamp) {
            t0 = t0.min(stamp);
        }
        Ok(())
    })?;
    if !t0.is_finite() {
        bail!(
            "{}: every stamp on Tandem's topics is more than {STAMP_SLACK_S} s outside the bag's receive times \
             ({:.3}..{:.3} s): was the bag recorded with simulated time?",
            bag.display(),
            window.start() + STAMP_SLACK_S,
            window.end() - STAMP_SLACK_S
        );
    }
    let base = cell.in_base_frame();
    let config = ItvtConfig { thresholds, flow: Flow::HitItvt, ..ItvtConfig::new(base.region.clone()) };
    let mut run = Run::new(cell, config)?;
    let (file, path) = create_new(out, on_collision)?;
    // The session starts at the bag's first believed stamp: its log times
    // are the bag's own (Unix epoch) times.
    let mut session = SessionWriter::new(file, &path, (t0 * 1e9).round() as u64)?;
    session.write_config(&session_config(cell, thresholds, bag)?)?;
    let mut order = StampOrder::default();
    let (mut messages, mut last_t) = (0u64, 0.0);
    let mut feed = |t: f64, input: Input, session: &mut SessionWriter| -> Result<()> {
        while let Some(tick) = run.core.next_tick_until(t) {
            run.track(tick, session)?;
        }
        run.take(t, &input, session)?;
        (messages, last_t) = (messages + 1, t);
        Ok(())
    };
    bag_reader.for_each(|stamp, input| {
        let t = stamp - t0;
        if !window.contains(&stamp) {
            skipped.outside_bag += 1;
        } else if t > max_duration_s {
            skipped.beyond_max_duration += 1;
        } else if !order.push(t, input) {
            skipped.late += 1;
        }
        while let Some((t, input)) = order.pop_ready() {
            feed(t, input, &mut session)?;
        }
        Ok(())
    })?;
    while let Some((t, input)) = order.pop() {
        feed(t, input, &mut session)?;
    }
    // One last tick, so that the samples after the last one are in a frame.
    let tick = run.core.next_tick_until(f64::INFINITY).expect("the next tick");
    run.track(tick, &mut session)?;
    session.finish()?;
    Ok(Imported { path, messages, frames: run.seq, events: run.events, duration_s: last_t, skipped })
}

/// The MCAP files of `bag`: itself, or a bag folder's `.mcap` files in the
/// order of their split index (the number after the name's last `_`), the
/// files without one after them by name.
pub fn bag_files(bag: &Path) -> Result<Vec<PathBuf>> {
    if !bag.is_dir() {
        return Ok(vec![bag.to_owned()]);
    }
    let mut files = Vec::new();
    for entry in std::fs::read_dir(bag).with_context(|| format!("cannot read the bag folder {}", bag.display()))? {
        let path = entry.with_context(|| format!("cannot read the bag folder {}", bag.display()))?.path();
        if path.extension().is_some_and(|e| e == "mcap") && path.is_file() {
            files.push(path);
        }
    }
    let split_index = |path: &PathBuf| {
        let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        stem.rsplit_once('_').and_then(|(_, n)| n.parse::<u64>().ok()).unwrap_or(u64::MAX)
    };
    files.sort_by_key(|p| (split_index(p), p.clone()));
    if files.is_empty() {
        bail!("{}: a folder without .mcap files; is it a rosbag2 bag recorded with -s mcap?", bag.display());
    }
    Ok(files)
}

/// A bag's messages on Tandem's topics, decoded, streamed from its files.
struct BagReader<'a> {
    bag: &'a Path,
    files: Vec<PathBuf>,
    topics: &'a Topics,
    wrist_topics: BTreeMap<String, usize>,
}

impl<'a> BagReader<'a> {
    fn new(bag: &'a Path, cell: &Workcell, topics: &'a Topics) -> Result<Self> {
        let wrist_topics = cell.camera.iter().enumerate().map(|(i, c)| (topics.wrist_of(&c.name), i)).collect();
        Ok(BagReader { bag, files: bag_files(bag)?, topics, wrist_topics })
    }

    fn wanted(&self, topic: &str) -> bool {
        topic == self.topics.joint_states || topic == self.topics.wrench || self.wrist_topics.contains_key(topic)
    }

    /// Every message in the order of the files; a damaged file is an error.
    fn messages(&self, mut each: impl FnMut(mcap::Message<'static>) -> Result<()>) -> Result<()> {
        for file in &self.files {
            let mut messages = FileMessages::open(file)?;
            for message in messages.by_ref() {
                if self.wanted(&message.channel.topic) {
                    each(message)?;
                }
            }
            if let Some(damage) = messages.damage {
                bail!("{}: not an MCAP file, or damaged: {damage}", file.display());
            }
        }
        Ok(())
    }

    /// The stamps believed: the receive times of Tandem's topics, widened
    /// by [`STAMP_SLACK_S`] (s since the Unix epoch).
    fn stamp_window(&self) -> Result<std::ops::RangeInclusive<f64>> {
        let (mut first, mut last) = (u64::MAX, 0u64);
        self.messages(|message| {
            (first, last) = (first.min(message.log_time), last.max(message.log_time));
            Ok(())
        })?;
        if first > last {
            bail!(
                "{}: none of the topics Tandem reads ({}, {}, {}) has a message",
                self.bag.display(),
                self.topics.joint_states,
                self.topics.wrench,
                self.topics.wrist
            );
        }
        Ok(first as f64 / 1e9 - STAMP_SLACK_S..=last as f64 / 1e9 + STAMP_SLACK_S)
    }

    /// Every message decoded, with its header stamp (s).
    fn for_each(&self, mut each: impl FnMut(f64, Input) -> Result<()>) -> Result<()> {
        self.messages(|message| {
            let (stamp, input) = self.decode(&message)?;
            each(stamp, input)
        })
    }

    fn decode(&self, message: &mcap::Message<'_>) -> Result<(f64, Input)> {
        let (bag, topic) = (self.bag.display(), message.channel.topic.as_str());
        if message.channel.message_encoding != "cdr" {
            bail!("{bag}: {topic} is {:?}-encoded; a rosbag2 file holds CDR", message.channel.message_encoding);
        }
        let at = |e| anyhow!("{bag}: a {topic} message at {} ns: {e}", message.log_time);
        let input = if topic == self.topics.joint_states {
            Input::Joints(from_cdr(&message.data).map_err(at)?)
        } else if topic == self.topics.wrench {
            Input::Wrench(from_cdr(&message.data).map_err(at)?)
        } else {
            Input::Wrist { camera: self.wrist_topics[topic], point: from_cdr(&message.data).map_err(at)? }
        };
        let stamp = match &input {
            Input::Joints(m) => m.header.stamp,
            Input::Wrench(m) => m.header.stamp,
            Input::Wrist { point, .. } => point.header.stamp,
        };
        Ok((stamp.seconds(), input))
    }
}

/// Puts messages in stamp order through a buffer [`REORDER_S`] long.
#[derive(Default)]
struct StampOrder {
    waiting: std::collections::BinaryHeap<std::cmp::Reverse<Pending>>,
    /// The newest stamp pushed, and the stamp of the last message let out.
    newest: f64,
    released: f64,
    arrivals: u64,
}

/// A message waiting in [`StampOrder`]; ties keep the bag's order.
struct Pending {
    t: f64,
    arrival: u64,
    input: Input,
}

impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.t.total_cmp(&other.t).then(self.arrival.cmp(&other.arrival))
    }
}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other).is_eq()
    }
}
impl Eq for Pending {}

impl StampOrder {
    /// Takes a message at `t`; false (and dropped) if it comes too late,
    /// behind one already let out.
    fn push(&mut self, t: f64, input: Input) -> bool {
        if t < self.released {
            return false;
        }
        self.newest = self.newest.max(t);
        self.arrivals += 1;
        self.waiting.push(std::cmp::Reverse(Pending { t, arrival: self.arrivals, input }));
        true
    }

    /// The earliest message, if it is more than [`REORDER_S`] older than the newest.
    fn pop_ready(&mut self) -> Option<(f64, Input)> {
        let ready = self.waiting.peek().is_some_and(|p| p.0.t < self.newest - REORDER_S);
        if ready { self.pop() } else { None }
    }

    /// The earliest message.
    fn pop(&mut self) -> Option<(f64, Input)> {
        let std::cmp::Reverse(Pending { t, input, .. }) = self.waiting.pop()?;
        self.released = t;
        Some((t, input))
    }
}

fn session_config(cell: &Workcell, thresholds: Thresholds, bag: &Path) -> Result<SessionConfig> {
    let imported_from = Some(bag.display().to_string());
    Ok(SessionConfig { imported_from, ..crate::record::session_config(cell, thresholds)? })
}

/// The cell core and the robot's last known state, as the bag plays.
struct Run {
    /// The workcell in the base frame (its cameras place the wrist points).
    cell: Workcell,
    core: CellCore,
    q: Option<Joints>,
    qd: Joints,
    detections: Vec<DetectionReport>,
    forces: Vec<ForceSample>,
    seq: u64,
    events: usize,
}

impl Run {
    fn new(cell: &Workcell, config: ItvtConfig) -> Result<Run> {
        let cell = cell.in_base_frame();
        let mut core = CellCore::new(&cell, Some(config), WristGate::NewestDetection)
            .map_err(|e| anyhow!("the config's flow: {e}"))?;
        core.log_calls();
        Ok(Run {
            cell,
            core,
            q: None,
            qd: Joints::zeros(),
            detections: Vec::new(),
            forces: Vec::new(),
            seq: 0,
            events: 0,
        })
    }

    fn end_effector(&self) -> Option<Point3<f64>> {
        Some(self.core.kinematics(self.q.as_ref()?).tool_position())
    }

    /// One message at session time `t`.
    fn take(&mut self, t: f64, input: &Input, session: &mut SessionWriter) -> Result<()> {
        match input {
            Input::Joints(m) => {
                let (q, qd) = ur_order(m)?;
                self.q = Some(q);
                self.qd = qd.unwrap_or_else(Joints::zeros);
            }
            Input::Wrench(m) => {
                let f = m.wrench.force;
                let force_n = (f.x * f.x + f.y * f.y + f.z * f.z).sqrt();
                self.core.observe_force(t, force_n).map_err(|e| anyhow!("wrench at {t} s: {e}"))?;
                if force_n.is_finite() {
                    self.forces.push(ForceSample { t, force_n });
                }
                self.publish_events(session)?;
            }
            Input::Wrist { camera, point } => {
                let detection = self.detection(t, *camera, point);
                self.detections.push(DetectionReport::new(&self.cell.camera[*camera].name, &detection));
                self.core.add_detection(detection, t);
            }
        }
        Ok(())
    }

    /// A wrist point in the base frame, with its camera's covariance.
    fn detection(&self, t: f64, camera: usize, point: &PointStamped) -> Detection {
        wrist_detection(camera, &self.cell.camera[camera], point, t, t)
    }

    /// The 30 Hz tick: a tracking step on the fused wrist, and a frame.
    fn track(&mut self, t: f64, session: &mut SessionWriter) -> Result<()> {
        let end_effector = self.end_effector();
        let estimate = self.core.track(t, end_effector).map_err(|e| anyhow!("tracking at {t} s: {e}"))?;
        self.publish_events(session)?;
        self.flush(session)?;
        self.seq += 1;
        let plant = PlantFrame {
            t,
            wrist: estimate.map(|e| e.position),
            detections: std::mem::take(&mut self.detections),
            end_effector,
            joints: self.q,
            velocities: self.qd,
            forces: std::mem::take(&mut self.forces),
            estopped: false,
            stale: Vec::new(),
            truth: None,
            // The import's flow is the paper's (`session_config`).
            system: System::HitItvt,
        };
        let frame = StateFrame { seq: self.seq, ..StateFrame::assemble(self.core.flow(), plant) };
        session.write(&Record::Frame(Arc::new(frame)))
    }

    /// The calls logged so far, then the events they made: the order the
    /// live recorder keeps.
    fn publish_events(&mut self, session: &mut SessionWriter) -> Result<()> {
        let events = self.core.take_events();
        if events.is_empty() {
            return Ok(());
        }
        self.flush(session)?;
        for event in events {
            self.events += 1;
            session.write(&Record::Event(event))?;
        }
        Ok(())
    }

    fn flush(&mut self, session: &mut SessionWriter) -> Result<()> {
        let calls = self.core.take_calls();
        if calls.is_empty() {
            return Ok(());
        }
        session.write(&Record::FlowInputs(calls))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::UR_JOINTS;
    use crate::ros::msgs::{Header, Xyz};

    fn point(frame: &str) -> PointStamped {
        PointStamped {
            header: Header { frame_id: frame.into(), ..Default::default() },
            point: Xyz { x: 0.1, y: -0.2, z: 0.9 },
        }
    }

    #[test]
    fn wrist_points_in_a_camera_frame_are_placed_by_the_camera_pose_and_base_points_are_kept() {
        let cell = Workcell::default();
        let run = Run::new(&cell, ItvtConfig::new(cell.in_base_frame().region)).unwrap();
        let p = Point3::new(0.1, -0.2, 0.9);
        let kept = run.detection(1.0, 0, &point("base"));
        assert_eq!(kept.position, p);
        let turned = run.detection(1.0, 0, &point("base_link"));
        assert_eq!(turned.position, Point3::new(-0.1, 0.2, 0.9), "base_link is base turned about z");
        let placed = run.detection(1.0, 0, &point("camera_top_optical_frame"));
        let expected = run.cell.camera[0].pose() * p;
        assert!((placed.position - expected).norm() < 1e-12);
        assert!((placed.position - p).norm() > 0.1, "the top camera is not at the base");
        assert_eq!(placed.covariance, kept.covariance, "the camera's noise either way");
    }

    #[test]
    fn a_bag_folder_is_read_in_split_order() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["trial_10.mcap", "trial_2.mcap", "metadata.yaml", "notes.mcap", "trial_0.mcap"] {
            std::fs::write(dir.path().join(name), b"").unwrap();
        }
        let names: Vec<String> =
            bag_files(dir.path()).unwrap().iter().map(|p| p.file_name().unwrap().to_string_lossy().into()).collect();
        assert_eq!(names, ["trial_0.mcap", "trial_2.mcap", "trial_10.mcap", "notes.mcap"]);
        let one = dir.path().join("trial_2.mcap");
        assert_eq!(bag_files(&one).unwrap(), vec![one], "a file is itself");
        let empty = tempfile::tempdir().unwrap();
        assert!(bag_files(empty.path()).unwrap_err().to_string().contains("without .mcap files"));
    }

    #[test]
    fn joint_states_are_put_in_the_ur_order_by_name() {
        let mut names: Vec<String> = UR_JOINTS.iter().map(|j| j.to_string()).collect();
        names.reverse();
        let m = JointState { name: names, position: vec![6.0, 5.0, 4.0, 3.0, 2.0, 1.0], ..Default::default() };
        let (q, qd) = ur_order(&m).unwrap();
        assert_eq!(q, Joints::new(1.0, 2.0, 3.0, 4.0, 5.0, 6.0));
        assert_eq!(qd, None, "no velocities given");
        let short = JointState { name: vec!["elbow_joint".into()], position: vec![0.0], ..Default::default() };
        assert!(ur_order(&short).unwrap_err().to_string().contains("shoulder_pan_joint"));
    }
}
