//! `tandem sessions import`: a rosbag2 recording (MCAP, CDR-encoded ROS 2
//! messages) of a real workcell turned into a Tandem session, which then
//! replays, and re-runs with other thresholds, like any recorded one.
//!
//! Data flow, in the bag's stamp order: joint states → forward kinematics
//! (the end-effector); wrench → force magnitude → the flow's force input;
//! each camera's wrist point → the same fusion filter as the live system →
//! at 30 Hz a tracking step. Every call into the flow is logged
//! (`/tandem/flow_inputs`), and a state frame is written at each tracking
//! tick, through the recorder's own writer.
//!
//! Conventions:
//! - Time is each message's header stamp, from the earliest stamp in the
//!   bag (a session starts at 0).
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
use std::path::Path;
use std::sync::Arc;

use anyhow::{Context, Result, anyhow, bail};
use nalgebra::Point3;
use tandem_shared::Thresholds;
use tandem_shared::flow::itvt::{Flow, ItvtConfig};
use tandem_shared::protocol::{DetectionReport, ForceSample, PlantFrame, StateFrame};
use tandem_shared::robot::core::{CellCore, WristGate};
use tandem_shared::robot::fusion::Detection;
use tandem_shared::robot::ur5e::Joints;
use tandem_shared::robot::workcell::Workcell;

use crate::record::{OnCollision, Record, SessionWriter, create_new};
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
}

/// One bag message Tandem reads, decoded.
enum Input {
    Joints(JointState),
    Wrench(WrenchStamped),
    Wrist { camera: usize, point: PointStamped },
}

/// Reads `bag` and writes the session `out`.
pub fn import(
    bag: &Path,
    out: &Path,
    on_collision: OnCollision,
    cell: &Workcell,
    topics: &Topics,
    thresholds: Thresholds,
) -> Result<Imported> {
    let inputs = read_bag(bag, cell, topics)?;
    let Some(t0) = inputs.iter().map(|(t, _)| *t).reduce(f64::min) else {
        bail!(
            "{}: none of the topics Tandem reads ({}, {}, {}) has a message",
            bag.display(),
            topics.joint_states,
            topics.wrench,
            topics.wrist
        );
    };
    let base = cell.in_base_frame();
    let config = ItvtConfig { thresholds, flow: Flow::HitItvt, ..ItvtConfig::new(base.region.clone()) };
    let mut run = Run::new(cell, config)?;
    let started_ms = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH)?.as_millis() as u64;
    let (file, path) = create_new(out, on_collision)?;
    let mut session = SessionWriter::new(file, &path, started_ms)?;
    session.write_config(&session_config(cell, thresholds, bag)?)?;
    for (stamp, input) in &inputs {
        let t = stamp - t0;
        while let Some(tick) = run.core.next_tick_until(t) {
            run.track(tick, &mut session)?;
        }
        run.take(t, input, &mut session)?;
    }
    // One last tick, so that the samples after the last one are in a frame.
    let tick = run.core.next_tick_until(f64::INFINITY).expect("the next tick");
    run.track(tick, &mut session)?;
    session.finish()?;
    Ok(Imported {
        path,
        messages: inputs.len() as u64,
        frames: run.seq,
        events: run.events,
        duration_s: inputs.last().map_or(0.0, |(t, _)| t - t0),
    })
}

/// The bag's messages on Tandem's topics, decoded, in stamp order.
fn read_bag(bag: &Path, cell: &Workcell, topics: &Topics) -> Result<Vec<(f64, Input)>> {
    let bytes = std::fs::read(bag).with_context(|| format!("cannot read {}", bag.display()))?;
    let wrist_topics: BTreeMap<String, usize> =
        cell.camera.iter().enumerate().map(|(i, c)| (topics.wrist_of(&c.name), i)).collect();
    let mut inputs = Vec::new();
    for message in mcap::MessageStream::new(&bytes).with_context(|| format!("{}: not an MCAP file", bag.display()))? {
        let message = message.with_context(|| format!("{}: damaged", bag.display()))?;
        let topic = message.channel.topic.as_str();
        let wanted = topic == topics.joint_states || topic == topics.wrench || wrist_topics.contains_key(topic);
        if !wanted {
            continue;
        }
        if message.channel.message_encoding != "cdr" {
            bail!(
                "{}: {topic} is {:?}-encoded; a rosbag2 file holds CDR",
                bag.display(),
                message.channel.message_encoding
            );
        }
        let at = |e| anyhow!("{}: a {topic} message at {} ns: {e}", bag.display(), message.log_time);
        let input = if topic == topics.joint_states {
            Input::Joints(from_cdr(&message.data).map_err(at)?)
        } else if topic == topics.wrench {
            Input::Wrench(from_cdr(&message.data).map_err(at)?)
        } else {
            Input::Wrist { camera: wrist_topics[topic], point: from_cdr(&message.data).map_err(at)? }
        };
        let stamp = match &input {
            Input::Joints(m) => m.header.stamp,
            Input::Wrench(m) => m.header.stamp,
            Input::Wrist { point, .. } => point.header.stamp,
        };
        inputs.push((stamp.seconds(), input));
    }
    inputs.sort_by(|a, b| a.0.total_cmp(&b.0));
    Ok(inputs)
}

fn session_config(cell: &Workcell, thresholds: Thresholds, bag: &Path) -> Result<serde_json::Value> {
    let (layout, trees) = crate::serve::describe(cell)?;
    Ok(serde_json::json!({
        "version": env!("CARGO_PKG_VERSION"),
        "simulated": false,
        "system": "hit-itvt",
        "imported_from": bag.display().to_string(),
        "workcell": cell,
        "layout": layout,
        "trees": trees,
        "thresholds": thresholds,
    }))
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
