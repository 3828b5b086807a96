//! Table I's per-trial metrics from a recording: what a lab computes from
//! its sessions, live or simulated, and the browser from the same files.
//! The definitions are [`crate::robot::measure`]'s, which the simulator's
//! own figures (`tandem eval`) use too; this module says which recorded
//! stream feeds each.
//!
//! A trial is the span from its start mark to its end mark
//! ([`crate::protocol::trial::marked_trials`]); a message belongs to the
//! trial open when it was written (files are read in the order written,
//! and the recorder writes in the control loop's order). Not by log time:
//! a trial's end, the next one's start and its first frame share one
//! time. Per trial:
//! - **completion time**: end mark less start mark (s).
//! - **robot path**: the tool point, by the UR5e's kinematics with the
//!   recorded workcell's tool offset, of each `/tandem/joint_states`
//!   sample (one a frame, 30 Hz).
//! - **human path**: the fused wrist, `/tandem/wrist` (only while its track
//!   is fresh; a gap is bridged).
//! - **human force and energy**: each `/tandem/wrench` sample (500 Hz)
//!   while the hand is on the tool
//!   ([`crate::robot::measure::hand_on_tool`], the mode from the flow's
//!   events), for its sample period; the tool's speed is the robot path's
//!   between the joint samples around it (a sample at a joint sample's
//!   time takes the interval that ends there). A sample's session time is
//!   its message's plus its own time less the message's first sample's,
//!   `s + (t − t₀)`.
//! - **failures**: the trial's failure marks.
//! - **frame-wise accuracies** (simulated sessions from 0.2): each
//!   `/tandem/state` frame while its trial is open and its human works
//!   (`truth.finished` false), the flow's prediction from the frame's tree,
//!   mode and posteriors against the frame's `truth.labels`
//!   ([`crate::sim::score`]).
//! - **failure recoveries and abnormal events**: from the flow's events.
//!   A recovery is a guidance (a contact and its release) the human asked
//!   for; an abnormal event is an approach that did not end in guidance
//!   the human asked for: an `abnormal_detected` while the human did not
//!   ask, a contact while the human did not ask, or an approach still under
//!   way at the end towards a hand that did not ask. Whether the human
//!   asked is the simulated human's truth in the state frames. A real
//!   recording holds no truth: every guidance there counts as a recovery
//!   and only the `abnormal_detected` events as abnormal (the flow cannot
//!   tell an unwanted contact from a wanted one; the paper's counts were
//!   kept by hand), and [`RecordedMetrics::truth`] says so.
//!
//! **Against `tandem eval`**, for a simulated trial recorded through
//! `tandem serve` (the same participant's seed and person and the same
//! index, so the same world; `tests/cli/study.rs` checks every figure), the
//! figures differ only by what the recording sees of the 500 Hz world, and
//! these are the tolerances, measured on 8 trials of the four systems:
//! - completion: the end mark comes with the first frame after the work is
//!   done, and a frame comes every 16 or 17 control periods: 0 to 0.036 s
//!   late (measured 0.004 to 0.034 s);
//! - robot path: chords between 30 Hz joint samples against 500 Hz steps,
//!   within 0.5 % (measured up to 0.07 % shorter);
//! - human path: the same fused wrists, to 1e-9 m (measured: equal);
//! - force and energy: the same sensed force, at each sample's own period,
//!   with the tool's speed from 30 Hz chords against its 500 Hz velocity,
//!   within 1 % (measured up to 0.1 % and 0.7 %);
//! - failures, recoveries and abnormal events: equal (the truth a frame
//!   carries could, in principle, come a frame after its event);
//! - the frame-wise accuracies, within 0.02 (measured: 0 to 0.0085 lower,
//!   on 8 trials): each state frame while the trial is open and the human
//!   works, scored by `crate::sim::score` as the simulator scores its
//!   ticks, against the labels the frame's `truth` carries. The frames
//!   are not the ticks: a frame is published at the first 2 ms period
//!   after each 1/30 s and a tick comes on the core's own 30 Hz schedule,
//!   so the labels (which change at a period) and the posteriors are a
//!   period apart around a change, and the first and last frames of a
//!   trial are not its first and last ticks.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::flow::itvt::{Event, EventKind, Mode, Tree};
use crate::hit::tree::{IntentionTree, NodeId};
use crate::protocol::ForceSample;
use crate::protocol::trial::{Mark, MarkedTrial, TrialMark};
use crate::robot::controller::System;
use crate::robot::core::CONTROL_PERIOD_S;
use crate::robot::measure::{Effort, PathLength, hand_on_tool};
use crate::robot::ur5e::{Joints, Ur5e};
use crate::session::index::SessionPart;
use crate::session::replay::MessageError;
use crate::session::topics::{self, JointStates, SessionConfig, TimedPoint, Wrench};
use crate::sim::score::{Labels, Tallies, Tally, predict};

/// One trial's Table I figures, from its recording.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct RecordedMetrics {
    pub completion_s: f64,
    pub robot_path_m: f64,
    pub human_path_m: f64,
    pub human_force_n: f64,
    pub human_energy_j: f64,
    /// The trial's failure marks.
    pub failures: u32,
    /// HIT systems only.
    pub failure_recoveries: Option<u32>,
    /// HIT systems only.
    pub abnormal: Option<u32>,
    /// HIT-ITVT only: every `abnormal_detected`.
    pub abnormal_detected: Option<u32>,
    /// Whether the recovery and abnormal counts knew what the human wanted
    /// (the simulated human's truth); see the module doc.
    pub truth: bool,
    /// The frame-wise accuracies (`crate::sim::score`), where the frames
    /// carry the simulated human's labels: task (Fig. 8's labels) and task
    /// by reach for the systems with a flow, interaction for the HIT
    /// systems, verification for HIT-ITVT.
    #[serde(default)]
    pub task_accuracy: Option<f64>,
    #[serde(default)]
    pub task_accuracy_reach: Option<f64>,
    #[serde(default)]
    pub interaction_accuracy: Option<f64>,
    #[serde(default)]
    pub verification_accuracy: Option<f64>,
}

/// A state frame's simulated truth, and what the flow predicted then, as
/// far as the counts and the accuracies need them.
#[derive(Debug, Deserialize)]
struct FrameTruth {
    #[serde(default)]
    truth: Option<AskedTruth>,
    tree: Tree,
    mode: Mode,
    #[serde(default, with = "crate::ordered_map")]
    posteriors: Vec<(String, f64)>,
    #[serde(default)]
    trial_open: bool,
}

#[derive(Debug, Deserialize)]
struct AskedTruth {
    cooperation: bool,
    #[serde(default)]
    finished: bool,
    #[serde(default)]
    labels: Option<Labels>,
}

/// What one trial's span gathered.
#[derive(Debug, Default, Clone)]
struct Gathered {
    /// (session s, tool point).
    tool: Vec<(f64, Point3<f64>)>,
    wrist: Vec<Point3<f64>>,
    /// (session s, sample).
    forces: Vec<(f64, ForceSample)>,
    events: Vec<(f64, Event)>,
    /// (session s, whether the human asks for help), simulated sessions only.
    asking: Vec<(f64, bool)>,
    /// The frame-wise accuracies, simulated sessions from 0.2 only.
    accuracy: Tallies,
    /// Whether a frame had the labels to score.
    labelled: bool,
}

impl Gathered {
    fn is_empty(&self) -> bool {
        self.tool.is_empty()
            && self.wrist.is_empty()
            && self.forces.is_empty()
            && self.events.is_empty()
            && self.asking.is_empty()
            && !self.labelled
    }

    /// What a later part gathered of the same trial, after this.
    fn append(&mut self, mut later: Gathered) {
        self.tool.append(&mut later.tool);
        self.wrist.append(&mut later.wrist);
        self.forces.append(&mut later.forces);
        self.events.append(&mut later.events);
        self.asking.append(&mut later.asking);
        self.accuracy.absorb(&later.accuracy);
        self.labelled |= later.labelled;
    }
}

/// Where a session stands at the beginning of one of its parts: how many
/// trials began before it, and the one open then (if any).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PartStart {
    pub starts: usize,
    pub open: Option<usize>,
}

impl PartStart {
    /// Where each part begins, from each part's marks (its index's) in
    /// order, by the rules [`SessionMeter::add`] follows.
    pub fn of_parts<'a>(marks: impl IntoIterator<Item = &'a [crate::protocol::trial::LoggedMark]>) -> Vec<PartStart> {
        let mut at = PartStart::default();
        marks
            .into_iter()
            .map(|part| {
                let start = at;
                for logged in part {
                    match logged.mark.mark {
                        Mark::Start { .. } => {
                            at.open = Some(at.starts);
                            at.starts += 1;
                        }
                        Mark::End { .. } => at.open = None,
                        Mark::Failure { .. } => {}
                    }
                }
                start
            })
            .collect()
    }
}

/// A trial's span being read, or its metrics once its end mark was.
#[derive(Debug, Clone)]
enum Metering {
    Gathering(Gathered),
    Measured(RecordedMetrics),
}

/// Reads a session's messages (every part's, in the order written) into
/// each marked trial's metrics.
///
/// A trial whose start recorded its system is measured at its end mark,
/// and what its span gathered is dropped then: a meter holds one open
/// trial's samples, however long the session. It can be fed a session's
/// parts as they are finished ([`SessionMeter::know`], then the new part's
/// messages), so that a live study's tables read each part once; and its
/// parts can be read each on its own, on threads of their own
/// ([`SessionMeter::for_part`]), and joined in order
/// ([`SessionMeter::absorb`]): the figures are the same, to the bit, as
/// those of one meter fed every part in turn.
#[derive(Debug, Clone)]
pub struct SessionMeter {
    trials: Vec<MarkedTrial>,
    metering: Vec<Metering>,
    arm: Ur5e,
    /// The IT and VT trees, from the config: the frames' predictions.
    trees: Option<(IntentionTree, IntentionTree)>,
    tcp_offset_m: Option<f64>,
    origin_ns: Option<u64>,
    simulated: bool,
    /// The trial open now, and the starts read so far.
    open: Option<usize>,
    starts: usize,
    /// A part's meter: the trial open at the part's beginning, which it
    /// gathers a piece of and never measures.
    carried: Option<usize>,
    /// A part's meter: the trials whose end it read and did not measure.
    ended: Vec<usize>,
}

impl SessionMeter {
    /// A meter for `trials`, a session's marked trials in order.
    pub fn new(trials: Vec<MarkedTrial>) -> Self {
        let mut meter = SessionMeter {
            trials: Vec::new(),
            metering: Vec::new(),
            arm: Ur5e::default(),
            trees: None,
            tcp_offset_m: None,
            origin_ns: None,
            simulated: false,
            open: None,
            starts: 0,
            carried: None,
            ended: Vec::new(),
        };
        meter.know(trials);
        meter
    }

    /// A meter of one part of the session, read on its own: `trials` are
    /// the session's, and `at` where the session stands at the part's
    /// beginning ([`PartStart::of_parts`]).
    pub fn for_part(trials: Vec<MarkedTrial>, at: PartStart) -> Self {
        let mut meter = SessionMeter::new(trials);
        meter.starts = at.starts;
        meter.open = at.open;
        meter.carried = at.open;
        meter
    }

    /// Joins what `part`'s meter read (the part after those this meter
    /// read) onto this meter, as if this one had read it.
    pub fn absorb(&mut self, part: SessionMeter) {
        self.metering
            .resize_with(part.metering.len().max(self.metering.len()), || Metering::Gathering(Gathered::default()));
        for (slot, piece) in self.metering.iter_mut().zip(part.metering) {
            match (slot, piece) {
                (slot, Metering::Measured(metrics)) => *slot = Metering::Measured(metrics),
                (Metering::Gathering(mine), Metering::Gathering(theirs)) if !theirs.is_empty() => mine.append(theirs),
                _ => {}
            }
        }
        self.simulated |= part.simulated;
        self.tcp_offset_m = part.tcp_offset_m.or(self.tcp_offset_m);
        self.origin_ns = self.origin_ns.or(part.origin_ns);
        self.open = part.open;
        self.starts = part.starts;
        for i in part.ended {
            self.measure_at_end(i);
        }
    }

    /// The session's marked trials, as its files read so far and the one
    /// about to be fed say: those the meter knew, each perhaps ended since,
    /// and any begun since.
    pub fn know(&mut self, trials: Vec<MarkedTrial>) {
        self.metering.resize_with(trials.len().max(self.metering.len()), || Metering::Gathering(Gathered::default()));
        self.trials = trials;
    }

    /// Takes the next message written, at its MCAP log time. Each part's
    /// config comes first in its file: it sets the session clock and the
    /// kinematics. The marks open and close the trials as
    /// [`crate::protocol::trial::marked_trials`] pairs them.
    pub fn add(&mut self, topic: &str, log_time_ns: u64, data: &[u8]) -> Result<(), MessageError> {
        if topic == topics::TRIALS {
            let mark: TrialMark = serde_json::from_slice(data)?;
            match mark.mark {
                Mark::Start { .. } => {
                    self.open = Some(self.starts);
                    self.starts += 1;
                }
                Mark::End { .. } => {
                    if let Some(i) = self.open.take() {
                        self.measure_at_end(i);
                    }
                }
                Mark::Failure { .. } => {}
            }
            return Ok(());
        }
        if topic == topics::CONFIG {
            let config: SessionConfig = serde_json::from_slice(data)?;
            if self.origin_ns.is_none() {
                self.origin_ns = Some(SessionPart::of_config(data)?.map_or(log_time_ns, |p| p.origin_unix_ns));
            }
            self.tcp_offset_m = Some(config.workcell.robot.motion.tcp_offset_m);
            self.simulated |= config.simulated;
            self.trees =
                IntentionTree::from_spec(&config.trees.it).ok().zip(IntentionTree::from_spec(&config.trees.vt).ok());
            return Ok(());
        }
        let Some(origin) = self.origin_ns else { return Ok(()) };
        let s = topics::session_s(log_time_ns, origin);
        let Some(Metering::Gathering(gathered)) = self.open.and_then(|i| self.metering.get_mut(i)) else {
            return Ok(());
        };
        match topic {
            topics::JOINT_STATES => {
                let joints: JointStates = serde_json::from_slice(data)?;
                let q = Joints::from_row_slice(&joints.position);
                let tool = self.arm.forward_tcp(&q, self.tcp_offset_m.unwrap_or_default()).tool_position();
                gathered.tool.push((s, tool));
            }
            topics::WRIST => gathered.wrist.push(serde_json::from_slice::<TimedPoint>(data)?.position),
            topics::WRENCH => {
                let samples = Wrench::samples_of(data)?;
                let first_t = samples.first().map_or(0.0, |f| f.t);
                gathered.forces.extend(samples.into_iter().map(|f| (s + (f.t - first_t), f)));
            }
            topics::EVENTS => gathered.events.push((s, serde_json::from_slice(data)?)),
            topics::STATE if self.simulated => {
                let frame: FrameTruth = serde_json::from_slice(data)?;
                let Some(truth) = frame.truth else { return Ok(()) };
                gathered.asking.push((s, truth.cooperation));
                // Scored as the simulator scores its ticks: while the
                // human works, with a flow (`crate::sim::score`).
                let active = self.trees.as_ref().map(|(it, vt)| if frame.tree == Tree::It { it } else { vt });
                if let (Some(labels), Some(tree), true, false, false) =
                    (truth.labels, active, frame.trial_open, truth.finished, frame.posteriors.is_empty())
                {
                    let of = |id: NodeId| {
                        let name = &tree.node(id).name;
                        frame.posteriors.iter().find(|(n, _)| n == name).map_or(0.0, |(_, p)| *p)
                    };
                    gathered.accuracy.add(&predict(tree, of, frame.tree, frame.mode), &labels);
                    gathered.labelled = true;
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// Measures trial `i` at its end mark, if its start recorded its system.
    fn measure_at_end(&mut self, i: usize) {
        if self.carried == Some(i) {
            self.ended.push(i);
            return;
        }
        let (Some(trial), Some(slot)) = (self.trials.get(i), self.metering.get_mut(i)) else { return };
        let (Some(end_s), Some(system), Metering::Gathering(gathered)) = (trial.end_s, trial.system, &mut *slot) else {
            return;
        };
        let metrics = measure(trial, end_s, system, self.simulated, gathered);
        *slot = Metering::Measured(metrics);
    }

    /// Each marked trial with its metrics (`None` for a trial without an
    /// end), each measured as run with `system_of` it: its start's system,
    /// or what the caller knows of an older recording's.
    pub fn metrics(&self, system_of: impl Fn(&MarkedTrial) -> System) -> Vec<(MarkedTrial, Option<RecordedMetrics>)> {
        self.trials
            .iter()
            .zip(&self.metering)
            .map(|(trial, metering)| {
                let metrics = match metering {
                    Metering::Measured(metrics) => Some(metrics.clone()),
                    Metering::Gathering(gathered) => trial
                        .end_s
                        .map(|end_s| measure(trial, end_s, system_of(trial), self.simulated, &mut gathered.clone())),
                };
                (trial.clone(), metrics)
            })
            .collect()
    }
}

/// The metrics of one trial from what its span gathered.
fn measure(trial: &MarkedTrial, end_s: f64, system: System, simulated: bool, g: &mut Gathered) -> RecordedMetrics {
    let by_time = |a: &f64, b: &f64| a.total_cmp(b);
    g.tool.sort_by(|a, b| by_time(&a.0, &b.0));
    g.forces.sort_by(|a, b| by_time(&a.0, &b.0));
    g.events.sort_by(|a, b| by_time(&a.0, &b.0));
    g.asking.sort_by(|a, b| by_time(&a.0, &b.0));
    let completion_s = end_s - trial.start_s;
    let mut robot_path = PathLength::default();
    for (_, p) in &g.tool {
        robot_path.add(*p);
    }
    let mut human_path = PathLength::default();
    for p in &g.wrist {
        human_path.add(*p);
    }
    // The mode at each force sample, from the events; the tool's speed
    // from the joint samples around it.
    let mut effort = Effort::default();
    let mut mode = Mode::Coexistence;
    let mut next_event = 0;
    let mut previous_t: Option<f64> = None;
    for (s, sample) in &g.forces {
        while let Some((_, event)) = g.events.get(next_event).filter(|(at, _)| at <= s) {
            mode = event.kind.mode_after().unwrap_or(mode);
            next_event += 1;
        }
        let dt_s = previous_t.map_or(0.0, |p| sample.t - p);
        previous_t = Some(sample.t);
        if hand_on_tool(system, mode) {
            let force_n = sample.force_n.abs();
            effort.add(force_n, force_n * tool_speed(&g.tool, *s), dt_s);
        }
    }
    let counts = Counts::of(&g.events, &g.asking, simulated);
    let hit = system.is_hit();
    let scored = |tally: Tally, has: bool| if g.labelled && has { tally.ratio() } else { None };
    let tracks = system.flow().is_some();
    RecordedMetrics {
        completion_s,
        robot_path_m: robot_path.length_m(),
        human_path_m: human_path.length_m(),
        human_force_n: effort.mean_force_n(completion_s, CONTROL_PERIOD_S),
        human_energy_j: effort.energy_j(),
        failures: trial.failures.len() as u32,
        failure_recoveries: hit.then_some(counts.recoveries),
        abnormal: hit.then_some(counts.abnormal),
        abnormal_detected: (system == System::HitItvt).then_some(counts.abnormal_detected),
        truth: counts.truth,
        task_accuracy: scored(g.accuracy.task, tracks),
        task_accuracy_reach: scored(g.accuracy.task_reach, tracks),
        interaction_accuracy: scored(g.accuracy.interaction, hit),
        verification_accuracy: scored(g.accuracy.verification, system == System::HitItvt),
    }
}

/// The tool's speed at session time `s` (m/s): the straight path between
/// the joint samples on either side, over their interval.
fn tool_speed(tool: &[(f64, Point3<f64>)], s: f64) -> f64 {
    let after = tool.partition_point(|(t, _)| *t < s).min(tool.len().saturating_sub(1));
    match (after.checked_sub(1).and_then(|i| tool.get(i)), tool.get(after)) {
        (Some((t0, p0)), Some((t1, p1))) if t1 > t0 => (p1 - p0).norm() / (t1 - t0),
        _ => 0.0,
    }
}

/// A trial's recoveries and abnormal events (see the module doc).
#[derive(Debug, Default, PartialEq)]
struct Counts {
    recoveries: u32,
    abnormal: u32,
    abnormal_detected: u32,
    truth: bool,
}

impl Counts {
    fn of(events: &[(f64, Event)], asking: &[(f64, bool)], simulated: bool) -> Counts {
        let truth = simulated && !asking.is_empty();
        // Whether the human asked at `s`: the first frame's truth at or after it.
        let asked = |s: f64| {
            let i = asking.partition_point(|(t, _)| *t < s).min(asking.len().saturating_sub(1));
            asking.get(i).is_none_or(|(_, a)| *a)
        };
        let mut counts = Counts { truth, ..Counts::default() };
        let mut guided = false;
        let mut mode = Mode::Coexistence;
        for (s, event) in events {
            match &event.kind {
                EventKind::AbnormalDetected => {
                    counts.abnormal_detected += 1;
                    counts.abnormal += u32::from(!truth || !asked(*s));
                }
                EventKind::Contact { .. } => {
                    guided = !truth || asked(*s);
                    counts.abnormal += u32::from(!guided);
                }
                EventKind::Release { .. } => counts.recoveries += u32::from(std::mem::take(&mut guided)),
                _ => {}
            }
            mode = event.kind.mode_after().unwrap_or(mode);
        }
        let last = asking.last().is_some_and(|(_, a)| !a);
        counts.abnormal += u32::from(truth && mode == Mode::Approach && last);
        counts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn event(t: f64, kind: EventKind) -> (f64, Event) {
        (t, Event { t, kind })
    }

    #[test]
    fn counts_follow_the_truth_when_recorded_and_the_events_when_not() {
        let events = [
            event(1.0, EventKind::CooperationDetected),
            event(2.0, EventKind::Contact { force_n: 20.0 }),
            event(4.0, EventKind::Release { region: Some("part_1".into()) }),
            event(5.0, EventKind::CooperationDetected),
            event(6.0, EventKind::AbnormalDetected),
            event(7.0, EventKind::CooperationDetected),
            event(8.0, EventKind::Contact { force_n: 20.0 }),
            event(9.0, EventKind::Release { region: None }),
            event(10.0, EventKind::CooperationDetected),
        ];
        // Asked for help from 1.5 s to 4.5 s, and not after.
        let asking: Vec<(f64, bool)> =
            (0..40).map(|i| (f64::from(i) * 0.3, (1.5..4.5).contains(&(f64::from(i) * 0.3)))).collect();
        let with = Counts::of(&events, &asking, true);
        assert_eq!(
            with,
            Counts { recoveries: 1, abnormal: 3, abnormal_detected: 1, truth: true },
            "a detected false alarm, an unwanted contact, an approach left open"
        );
        let without = Counts::of(&events, &[], false);
        assert_eq!(without, Counts { recoveries: 2, abnormal: 1, abnormal_detected: 1, truth: false });
    }

    #[test]
    fn the_tool_speed_is_the_chord_around_a_sample() {
        let tool = [(0.0, Point3::origin()), (1.0, Point3::new(2.0, 0.0, 0.0)), (2.0, Point3::new(2.0, 1.0, 0.0))];
        assert_eq!(tool_speed(&tool, 0.5), 2.0);
        assert_eq!(tool_speed(&tool, 1.0), 2.0, "a sample at a joint sample takes the interval ending there");
        assert_eq!(tool_speed(&tool, 1.5), 1.0);
        assert_eq!(tool_speed(&tool, 3.0), 1.0, "after the last: the last interval");
        assert_eq!(tool_speed(&tool[..1], 0.5), 0.0);
        assert_eq!(tool_speed(&[], 0.5), 0.0);
    }
}
