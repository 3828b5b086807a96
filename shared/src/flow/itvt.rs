//! The ITVT decision flow (paper Sec. IV-C, Fig. 5, thresholds of Sec. V-B):
//! which tree is tracked, which mode the robot is in, and the events that
//! drive the controller.
//!
//! Data flow: wrist track + end-effector (30 Hz) and force (500 Hz) →
//! [`Itvt`] → [`Event`]s, the task queue and a [`Snapshot`] → controller,
//! recorder and clients.
//!
//! ```text
//!            P(cooperation) > coop_enter for coop_dwell_s
//! Coexistence (IT) ─────────────────────────────────────▶ Approach (VT)
//!       ▲  ▲        P(abnormal) > abnormal_enter for abnormal_dwell_s │
//!       │  └──────────────────────────────────────────────────────────┤
//!       │   force < release_force_n for release_dwell_s               │ force > contact_force_n
//!       └────────────────────────────────────────────── Guidance ◀────┘
//!                                                   (tracking paused)
//! ```
//!
//! Conventions (pinned by the tracker issue, or chosen here and marked so):
//! - An alignment is registered after `align_dwell_s` with one region above
//!   `align_enter`, and ends when that region falls below `align_exit`. Its
//!   region is queued when it ends, once per region, first come first
//!   served, unless a failure recovery re-opens it. Prep is never queued.
//! - *Chosen:* alignments are watched in both trees, since both share the
//!   task layer; one alignment at a time (there is one right hand).
//! - On a switch of trees the leaf posterior carries over; each parent's
//!   mass is the sum of its leaves.
//! - *Chosen:* contact counts only while approaching: in coexistence a force
//!   is the robot's own push meeting a part.
//! - Tracking pauses during guidance. *Chosen:* when it resumes, the wrist
//!   history restarts, so no step spans the pause.
//! - *Chosen:* the release region is the task region nearest the
//!   end-effector, horizontally, within `release_radius_m` (none beyond:
//!   the recovery push there cannot land on a part). It is re-opened (may
//!   be queued again) and a pending push there is dropped from the queue,
//!   since the recovery push does it. The controller pushes after every
//!   release, region or none, as the paper does (Sec. V-B), unless
//!   `robot.push.recover_near_regions_only` says otherwise.
//! - [`Flow`] selects the paper's system or an ablation: without the VT tree
//!   (HIT-IT) the approach lasts until contact; with task-level tracking
//!   alone (the Coexistence baseline) there is no cooperation at all.
//! - *Chosen:* force samples of a time are processed before the tracking
//!   step of that time, as the 500 Hz stream runs ahead of the 30 Hz one.
//! - Dwell comparisons allow 1 ns of rounding in sample times, so that a
//!   2 s dwell at 30 Hz fires at the 60th interval, not the 61st.

use std::collections::VecDeque;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::flow::cell::{CellError, ITVT_KAPPA, Region, build_it_tree, build_task_tree, build_vt_tree, names};
use crate::flow::thresholds::{FieldError, Thresholds};
use crate::hit::behavior::BehaviorParams;
use crate::hit::filter::HitFilter;
use crate::hit::motion::{MotionError, WristMotion};
use crate::hit::tracker::{Observation, TrackError, TreeTracker, check_end_effector};
use crate::hit::tree::NodeId;

/// Tolerance on dwell comparisons, for rounding in sample times (s).
const TIME_EPS_S: f64 = 1e-9;

/// Default of [`ItvtConfig::release_radius_m`]: a region's half diagonal
/// plus room for where a hand leaves the tool above it (m).
pub const DEFAULT_RELEASE_RADIUS_M: f64 = 0.15;

/// Which tree is tracked.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
    strum::IntoStaticStr,
    strum::EnumString,
    strum::VariantArray,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum Tree {
    It,
    Vt,
}

impl Tree {
    /// The serde tag.
    pub fn as_str(self) -> &'static str {
        self.into()
    }
}

/// What the robot does.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
    strum::IntoStaticStr,
    strum::EnumString,
    strum::VariantArray,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum Mode {
    /// Pushing queued parts, keeping away from the wrist (IT tree).
    Coexistence,
    /// Cooperation detected: approaching the wrist, being verified (VT tree).
    Approach,
    /// Hand guidance under admittance control; tracking paused.
    Guidance,
}

impl Mode {
    /// The serde tag.
    pub fn as_str(self) -> &'static str {
        self.into()
    }
}

/// A decision of the flow, with the sample time at which it was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Event {
    pub t: f64,
    #[serde(flatten)]
    pub kind: EventKind,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, strum::IntoStaticStr, schemars::JsonSchema)]
#[serde(tag = "event", rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum EventKind {
    AlignmentStarted {
        region: String,
    },
    AlignmentEnded {
        region: String,
    },
    TaskQueued {
        region: String,
    },
    /// IT → VT: the robot starts approaching.
    CooperationDetected,
    /// VT → IT: the cooperation was a false alarm.
    AbnormalDetected,
    /// Guidance starts.
    Contact {
        force_n: f64,
    },
    /// Guidance ends: the recovery push happens here.
    Release {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        region: Option<String>,
    },
}

impl EventKind {
    /// The serde tag (`"event"`).
    pub fn as_str(&self) -> &'static str {
        self.into()
    }

    /// The mode the flow is in right after this event (Fig. 5's
    /// transitions), for the events that change it. Readers of a recording
    /// derive the recorded modes from its events with this, never with a
    /// table of their own.
    pub fn mode_after(&self) -> Option<Mode> {
        match self {
            EventKind::CooperationDetected => Some(Mode::Approach),
            EventKind::Contact { .. } => Some(Mode::Guidance),
            EventKind::AbnormalDetected | EventKind::Release { .. } => Some(Mode::Coexistence),
            EventKind::AlignmentStarted { .. } | EventKind::AlignmentEnded { .. } | EventKind::TaskQueued { .. } => {
                None
            }
        }
    }

    /// The region the event is about, if it has one.
    pub fn region(&self) -> Option<&str> {
        match self {
            EventKind::AlignmentStarted { region }
            | EventKind::AlignmentEnded { region }
            | EventKind::TaskQueued { region } => Some(region),
            EventKind::Release { region } => region.as_deref(),
            _ => None,
        }
    }
}

/// Which decision flow runs: the paper's system and its ablations (Sec. VI-A).
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
    strum::IntoStaticStr,
    strum::EnumString,
    strum::VariantArray,
)]
#[serde(rename_all = "kebab-case")]
#[strum(serialize_all = "kebab-case")]
pub enum Flow {
    /// IT and VT trees: cooperation is verified until contact.
    HitItvt,
    /// The IT tree alone: a false cooperation lasts until the human makes
    /// contact and pushes the robot away.
    HitIt,
    /// Low-level tracking only (the Coexistence baseline): alignments and the
    /// queue, never cooperation.
    TaskOnly,
}

impl Flow {
    /// The serde tag.
    pub fn as_str(self) -> &'static str {
        self.into()
    }
}

/// Configuration of the flow. Serialisable, so that a recording can rebuild
/// the flow exactly (`replay.rs`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ItvtConfig {
    pub regions: Vec<Region>,
    pub thresholds: Thresholds,
    pub behavior: BehaviorParams,
    /// κ of every group of both trees.
    pub kappa: f64,
    pub flow: Flow,
    /// A release counts as a recovery at a task region only within this
    /// horizontal distance of the region's centre (m).
    pub release_radius_m: f64,
}

impl ItvtConfig {
    pub fn new(regions: Vec<Region>) -> Self {
        ItvtConfig {
            regions,
            thresholds: Thresholds::default(),
            behavior: BehaviorParams::default(),
            kappa: ITVT_KAPPA,
            flow: Flow::HitItvt,
            release_radius_m: DEFAULT_RELEASE_RADIUS_M,
        }
    }
}

/// Why the flow could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConfigError {
    #[error(transparent)]
    Cell(#[from] CellError),
    #[error(transparent)]
    Thresholds(FieldError),
    #[error("behaviour model: {0}")]
    Behavior(FieldError),
}

/// A timer for "above a threshold for at least a duration".
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Dwell {
    since: Option<f64>,
}

impl Dwell {
    /// Feeds one sample; true when `holds` has held for `dwell_s` up to `t`.
    fn update(&mut self, t: f64, holds: bool, dwell_s: f64) -> bool {
        if !holds {
            self.since = None;
            return false;
        }
        let since = *self.since.get_or_insert(t);
        t - since >= dwell_s - TIME_EPS_S
    }

    fn elapsed_s(&self, t: f64) -> f64 {
        self.since.map_or(0.0, |since| t - since)
    }
}

/// The alignment state of the task layer.
#[derive(Debug, Clone, Default, PartialEq)]
struct AlignmentMonitor {
    /// A region above `align_enter`, and since when.
    candidate: Option<(usize, Dwell)>,
    /// The registered alignment, until it falls below `align_exit`.
    active: Option<usize>,
}

/// What the alignment monitor saw in one step.
enum AlignmentChange {
    Started(usize),
    Ended(usize),
}

impl AlignmentMonitor {
    fn update(&mut self, t: f64, region_posterior: &[f64], th: &Thresholds) -> Option<AlignmentChange> {
        if let Some(r) = self.active {
            if region_posterior[r] < th.align_exit {
                self.active = None;
                return Some(AlignmentChange::Ended(r));
            }
            return None;
        }
        let best = region_posterior
            .iter()
            .enumerate()
            .filter(|&(_, &p)| p > th.align_enter)
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(r, _)| r);
        let Some(r) = best else {
            self.candidate = None;
            return None;
        };
        let dwell = match &mut self.candidate {
            Some((c, dwell)) if *c == r => dwell,
            _ => &mut self.candidate.insert((r, Dwell::default())).1,
        };
        if dwell.update(t, true, th.align_dwell_s) {
            self.candidate = None;
            self.active = Some(r);
            return Some(AlignmentChange::Started(r));
        }
        None
    }
}

/// The state of every timer, for display.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Timers {
    /// The region whose alignment timer runs, and for how long (s).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub alignment_region: Option<String>,
    pub alignment_s: f64,
    /// The registered alignment, if one is under way.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aligning: Option<String>,
    pub cooperation_s: f64,
    pub abnormal_s: f64,
    pub release_s: f64,
}

/// Everything the flow knows after its last input, for frames and clients.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Snapshot {
    pub t: f64,
    pub tree: Tree,
    pub mode: Mode,
    /// Marginal posterior of every node of the active tree but its root, in
    /// depth-first pre-order; a JSON object in that order.
    #[serde(with = "crate::ordered_map")]
    #[schemars(with = "std::collections::BTreeMap<String, f64>")]
    pub posteriors: Vec<(String, f64)>,
    pub timers: Timers,
    /// Regions waiting for a push, first in line first.
    pub queue: Vec<String>,
}

/// The HIT-ITVT flow: two trees, one wrist history, the mode and the queue.
#[derive(Debug, Clone)]
pub struct Itvt {
    regions: Vec<Region>,
    it: TreeTracker,
    vt: TreeTracker,
    /// The leaf of each region, by region index, in each tree.
    it_region_leaves: Vec<NodeId>,
    vt_region_leaves: Vec<NodeId>,
    /// `None` in the task-only flow.
    cooperation: Option<NodeId>,
    abnormal: NodeId,
    flow: Flow,
    release_radius_m: f64,
    thresholds: Thresholds,
    motion: WristMotion,
    tree: Tree,
    mode: Mode,
    alignment: AlignmentMonitor,
    cooperation_timer: Dwell,
    abnormal_timer: Dwell,
    release_timer: Dwell,
    queue: VecDeque<usize>,
    /// Regions queued once already; a failure recovery clears the flag.
    queued_once: Vec<bool>,
    last_t: Option<f64>,
    last_end_effector: Option<Point3<f64>>,
    /// Scratch for the task-layer posteriors of one step (no allocation per step).
    region_posterior: Vec<f64>,
}

impl Itvt {
    pub fn new(config: ItvtConfig) -> Result<Self, ConfigError> {
        config.thresholds.validate().map_err(ConfigError::Thresholds)?;
        config.behavior.validate().map_err(ConfigError::Behavior)?;
        let it_tree = match config.flow {
            Flow::TaskOnly => build_task_tree(&config.regions, config.kappa)?,
            Flow::HitIt | Flow::HitItvt => build_it_tree(&config.regions, config.kappa)?,
        };
        let it = TreeTracker::new(it_tree, config.behavior);
        let vt = TreeTracker::new(build_vt_tree(&config.regions, config.kappa)?, config.behavior);
        let leaves_of = |t: &TreeTracker| -> Vec<NodeId> {
            let tree = t.filter().tree();
            config.regions.iter().map(|r| tree.find(&r.name).expect("every region is a leaf")).collect()
        };
        let n = config.regions.len();
        Ok(Itvt {
            it_region_leaves: leaves_of(&it),
            vt_region_leaves: leaves_of(&vt),
            cooperation: it.filter().tree().find(names::COOPERATION),
            flow: config.flow,
            release_radius_m: config.release_radius_m,
            abnormal: vt.filter().tree().find(names::ABNORMAL).expect("VT has abnormal"),
            it,
            vt,
            regions: config.regions,
            thresholds: config.thresholds,
            motion: WristMotion::new(config.behavior.speed_window),
            tree: Tree::It,
            mode: Mode::Coexistence,
            alignment: AlignmentMonitor::default(),
            cooperation_timer: Dwell::default(),
            abnormal_timer: Dwell::default(),
            release_timer: Dwell::default(),
            queue: VecDeque::new(),
            queued_once: vec![false; n],
            last_t: None,
            last_end_effector: None,
            region_posterior: vec![0.0; n],
        })
    }

    pub fn tree(&self) -> Tree {
        self.tree
    }

    pub fn mode(&self) -> Mode {
        self.mode
    }

    pub fn thresholds(&self) -> &Thresholds {
        &self.thresholds
    }

    pub fn regions(&self) -> &[Region] {
        &self.regions
    }

    /// The filter of the active tree.
    pub fn active_filter(&self) -> &HitFilter {
        match self.tree {
            Tree::It => self.it.filter(),
            Tree::Vt => self.vt.filter(),
        }
    }

    /// Both filters, IT then VT.
    pub fn filters(&self) -> [&HitFilter; 2] {
        [self.it.filter(), self.vt.filter()]
    }

    /// Replaces the thresholds; they apply from the next input on.
    pub fn set_thresholds(&mut self, thresholds: Thresholds) -> Result<(), FieldError> {
        thresholds.validate()?;
        self.thresholds = thresholds;
        Ok(())
    }

    /// Regions waiting for a push, first in line first.
    pub fn queue(&self) -> impl Iterator<Item = &Region> {
        self.queue.iter().map(|&r| &self.regions[r])
    }

    /// The controller takes the next push. The region stays "queued once".
    pub fn pop_task(&mut self) -> Option<&Region> {
        self.queue.pop_front().map(|r| &self.regions[r])
    }

    /// A force sample (N, magnitude at the end-effector). Drives contact and
    /// release; pushes any resulting events onto `events`.
    pub fn observe_force(&mut self, t: f64, force_n: f64, events: &mut Vec<Event>) -> Result<(), TrackError> {
        if !(t.is_finite() && force_n.is_finite()) {
            return Err(MotionError::NotFinite { what: "the force sample" }.into());
        }
        match self.mode {
            Mode::Coexistence => {}
            Mode::Approach => {
                if force_n > self.thresholds.contact_force_n {
                    self.set_mode(Mode::Guidance);
                    events.push(Event { t, kind: EventKind::Contact { force_n } });
                }
            }
            Mode::Guidance => {
                let released = force_n < self.thresholds.release_force_n;
                if self.release_timer.update(t, released, self.thresholds.release_dwell_s) {
                    let region = self.nearest_task_region();
                    if let Some(r) = region {
                        self.queued_once[r] = false;
                        self.queue.retain(|&q| q != r);
                    }
                    events.push(Event {
                        t,
                        kind: EventKind::Release { region: region.map(|r| self.regions[r].name.clone()) },
                    });
                    self.switch_to(Tree::It);
                    self.set_mode(Mode::Coexistence);
                    self.motion.restart();
                    self.it.restart_horizon();
                }
            }
        }
        Ok(())
    }

    /// A tracking sample (30 Hz). Steps the active tree unless guidance has
    /// paused tracking, then applies the decision flow; pushes any resulting
    /// events onto `events`. A rejected sample changes nothing.
    pub fn track(&mut self, obs: &Observation, events: &mut Vec<Event>) -> Result<(), TrackError> {
        check_end_effector(self.it.filter().tree(), obs.end_effector)?;
        if !obs.t.is_finite() {
            return Err(MotionError::NotFinite { what: "t" }.into());
        }
        if let Some(previous) = self.last_t
            && obs.t <= previous
        {
            return Err(MotionError::TimeNotIncreasing { t: obs.t, previous }.into());
        }
        if self.mode == Mode::Guidance {
            // Validate as any sample would, but do not track.
            if !obs.wrist.iter().all(|v| v.is_finite()) {
                return Err(MotionError::NotFinite { what: "the wrist position" }.into());
            }
        } else if let Some(step) = self.motion.push(obs.t, obs.wrist)? {
            let tracker = match self.tree {
                Tree::It => &mut self.it,
                Tree::Vt => &mut self.vt,
            };
            if tracker.advance(&step, obs.end_effector) {
                self.decide(obs.t, events);
            }
        }
        self.last_t = Some(obs.t);
        self.last_end_effector = obs.end_effector;
        Ok(())
    }

    /// The flow after one tracking step of the active tree.
    fn decide(&mut self, t: f64, events: &mut Vec<Event>) {
        let (filter, leaves) = match self.tree {
            Tree::It => (self.it.filter(), &self.it_region_leaves),
            Tree::Vt => (self.vt.filter(), &self.vt_region_leaves),
        };
        for (p, &leaf) in self.region_posterior.iter_mut().zip(leaves) {
            *p = filter.marginal(leaf);
        }
        match self.alignment.update(t, &self.region_posterior, &self.thresholds) {
            Some(AlignmentChange::Started(r)) => events.push(self.region_event(t, r, true)),
            Some(AlignmentChange::Ended(r)) => {
                events.push(self.region_event(t, r, false));
                if self.regions[r].is_task() && !self.queued_once[r] {
                    self.queued_once[r] = true;
                    self.queue.push_back(r);
                    events.push(Event { t, kind: EventKind::TaskQueued { region: self.regions[r].name.clone() } });
                }
            }
            None => {}
        }
        let th = self.thresholds;
        match self.mode {
            Mode::Coexistence => {
                let Some(cooperation) = self.cooperation else { return };
                let p = self.it.filter().marginal(cooperation);
                if self.cooperation_timer.update(t, p > th.coop_enter, th.coop_dwell_s) {
                    events.push(Event { t, kind: EventKind::CooperationDetected });
                    if self.flow == Flow::HitItvt {
                        self.switch_to(Tree::Vt);
                    }
                    self.set_mode(Mode::Approach);
                }
            }
            Mode::Approach if self.flow != Flow::HitItvt => {}
            Mode::Approach => {
                let p = self.vt.filter().marginal(self.abnormal);
                if self.abnormal_timer.update(t, p > th.abnormal_enter, th.abnormal_dwell_s) {
                    events.push(Event { t, kind: EventKind::AbnormalDetected });
                    self.switch_to(Tree::It);
                    self.set_mode(Mode::Coexistence);
                }
            }
            Mode::Guidance => unreachable!("tracking is paused during guidance"),
        }
    }

    fn region_event(&self, t: f64, r: usize, started: bool) -> Event {
        let region = self.regions[r].name.clone();
        let kind = if started { EventKind::AlignmentStarted { region } } else { EventKind::AlignmentEnded { region } };
        Event { t, kind }
    }

    /// Enters a mode; every timer starts afresh, so that no dwell carries
    /// over from one mode into the next.
    fn set_mode(&mut self, mode: Mode) {
        self.mode = mode;
        self.cooperation_timer = Dwell::default();
        self.abnormal_timer = Dwell::default();
        self.release_timer = Dwell::default();
    }

    /// Switches the active tree, carrying the leaf posterior over.
    fn switch_to(&mut self, tree: Tree) {
        if tree == self.tree {
            return;
        }
        let (from, to) = match tree {
            Tree::It => (self.vt.filter(), &mut self.it),
            Tree::Vt => (self.it.filter(), &mut self.vt),
        };
        to.filter_mut().set_leaf_marginals(|name| from.tree().find(name).map_or(0.0, |id| from.marginal(id)));
        to.restart_horizon();
        self.tree = tree;
    }

    /// The task region under the end-effector, if one is within
    /// `release_radius_m` horizontally.
    fn nearest_task_region(&self) -> Option<usize> {
        let ee = self.last_end_effector?;
        let horizontal = |r: &Region| (r.center.xy() - ee.xy()).norm();
        self.regions
            .iter()
            .enumerate()
            .filter(|(_, r)| r.is_task() && horizontal(r) <= self.release_radius_m)
            .min_by(|a, b| horizontal(a.1).total_cmp(&horizontal(b.1)))
            .map(|(i, _)| i)
    }

    /// The state after the last input.
    pub fn snapshot(&self) -> Snapshot {
        let t = self.last_t.unwrap_or(0.0);
        let filter = self.active_filter();
        let tree = filter.tree();
        let (alignment_region, alignment_s) = match &self.alignment.candidate {
            Some((r, dwell)) => (Some(self.regions[*r].name.clone()), dwell.elapsed_s(t)),
            None => (None, 0.0),
        };
        Snapshot {
            t,
            tree: self.tree,
            mode: self.mode,
            posteriors: tree.preorder().iter().map(|&id| (tree.node(id).name.clone(), filter.marginal(id))).collect(),
            timers: Timers {
                alignment_region,
                alignment_s,
                aligning: self.alignment.active.map(|r| self.regions[r].name.clone()),
                cooperation_s: self.cooperation_timer.elapsed_s(t),
                abnormal_s: self.abnormal_timer.elapsed_s(t),
                release_s: self.release_timer.elapsed_s(t),
            },
            queue: self.queue().map(|r| r.name.clone()).collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_name_is_its_serde_tag_and_parses_back() {
        use strum::VariantArray;
        fn check<T: serde::Serialize + std::str::FromStr + PartialEq + std::fmt::Debug>(v: &T, name: &str) {
            assert_eq!(serde_json::to_value(v).unwrap(), name);
            assert_eq!(name.parse::<T>().ok().as_ref(), Some(v), "{name}");
        }
        Tree::VARIANTS.iter().for_each(|v| check(v, v.as_str()));
        Mode::VARIANTS.iter().for_each(|v| check(v, v.as_str()));
        Flow::VARIANTS.iter().for_each(|v| check(v, v.as_str()));
        let region = || "part_1".to_owned();
        let kinds = [
            EventKind::AlignmentStarted { region: region() },
            EventKind::AlignmentEnded { region: region() },
            EventKind::TaskQueued { region: region() },
            EventKind::CooperationDetected,
            EventKind::AbnormalDetected,
            EventKind::Contact { force_n: 25.0 },
            EventKind::Release { region: None },
        ];
        for kind in &kinds {
            // Every variant is in the list: a new one fails to compile here.
            match kind {
                EventKind::AlignmentStarted { .. }
                | EventKind::AlignmentEnded { .. }
                | EventKind::TaskQueued { .. }
                | EventKind::CooperationDetected
                | EventKind::AbnormalDetected
                | EventKind::Contact { .. }
                | EventKind::Release { .. } => {}
            }
            assert_eq!(serde_json::to_value(kind).unwrap()["event"], kind.as_str());
        }
    }
    use crate::flow::cell::default_regions;

    fn itvt() -> Itvt {
        Itvt::new(ItvtConfig::new(default_regions())).unwrap()
    }

    /// The end-effector parks away from every region.
    const EE_PARKED: Point3<f64> = Point3::new(0.25, 0.25, 0.40);

    fn obs(t: f64, wrist: Point3<f64>, ee: Point3<f64>) -> Observation {
        Observation { t, wrist, end_effector: Some(ee) }
    }

    /// Holds the wrist still at `at` from `t0` for `duration` s at 30 Hz.
    fn hold(f: &mut Itvt, t0: f64, duration: f64, at: Point3<f64>, ee: Point3<f64>, force: f64) -> (f64, Vec<Event>) {
        let mut events = Vec::new();
        let n = (duration * 30.0).round() as usize;
        let mut t = t0;
        for k in 0..n {
            t = t0 + k as f64 / 30.0;
            f.observe_force(t, force, &mut events).unwrap();
            f.track(&obs(t, at, ee), &mut events).unwrap();
        }
        (t + 1.0 / 30.0, events)
    }

    fn names_of(events: &[Event]) -> Vec<String> {
        events
            .iter()
            .map(|e| {
                let v = serde_json::to_value(e).unwrap();
                let name = v["event"].as_str().unwrap().to_owned();
                match e.kind.region() {
                    Some(r) => format!("{name}:{r}"),
                    None => name,
                }
            })
            .collect()
    }

    fn region(name: &str) -> Point3<f64> {
        default_regions().into_iter().find(|r| r.name == name).unwrap().center
    }

    #[test]
    fn dwell_fires_after_its_duration_and_resets_when_broken() {
        let mut d = Dwell::default();
        assert!(!d.update(0.0, true, 2.0));
        assert!(!d.update(1.9, true, 2.0));
        assert!(d.update(60.0 / 30.0, true, 2.0), "60 intervals at 30 Hz are 2 s");
        assert!(!d.update(2.1, false, 2.0));
        assert!(!d.update(2.2, true, 2.0));
    }

    #[test]
    fn alignment_is_registered_after_dwell_and_queued_when_it_ends() {
        let mut f = itvt();
        let (t, events) = hold(&mut f, 0.0, 4.0, region("1"), EE_PARKED, 0.0);
        assert_eq!(names_of(&events), ["alignment_started:1"]);
        let started = events[0].t;
        // The posterior must first rise above 0.8, then stay 2 s.
        assert!(started >= 2.0, "{started}");
        let (_, events) = hold(&mut f, t, 3.0, region("3"), EE_PARKED, 0.0);
        let names = names_of(&events);
        assert_eq!(names[..2], ["alignment_ended:1", "task_queued:1"]);
        assert_eq!(f.queue().map(|r| r.name.as_str()).collect::<Vec<_>>(), ["1"]);
    }

    #[test]
    fn a_longer_horizon_decides_at_the_end_of_each_horizon() {
        let config = ItvtConfig {
            behavior: BehaviorParams { horizon_samples: 3, ..BehaviorParams::default() },
            ..ItvtConfig::new(default_regions())
        };
        let mut f = Itvt::new(config).unwrap();
        let (_, events) = hold(&mut f, 0.0, 4.0, region("1"), EE_PARKED, 0.0);
        assert_eq!(names_of(&events), ["alignment_started:1"]);
        // Sample 0 primes; steps complete at samples 3, 6, 9, ...
        let k = (events[0].t * 30.0).round() as usize;
        assert_eq!(k % 3, 0, "decided at sample {k}");
    }

    #[test]
    fn a_short_visit_is_not_an_alignment() {
        let mut f = itvt();
        let (_, events) = hold(&mut f, 0.0, 1.5, region("2"), EE_PARKED, 0.0);
        assert!(events.is_empty(), "{:?}", names_of(&events));
    }

    #[test]
    fn a_region_is_queued_once_and_prep_never() {
        let mut f = itvt();
        let mut all = Vec::new();
        let mut t = 0.0;
        for r in ["0", "prep", "0", "prep"] {
            let (t2, ev) = hold(&mut f, t, 4.0, region(r), EE_PARKED, 0.0);
            t = t2;
            all.extend(ev);
        }
        let names = names_of(&all);
        assert_eq!(names.iter().filter(|n| *n == "task_queued:0").count(), 1, "{names:?}");
        assert!(!names.iter().any(|n| n == "task_queued:prep"), "{names:?}");
        assert!(names.iter().any(|n| n == "alignment_started:prep"), "{names:?}");
    }

    #[test]
    fn cooperation_then_contact_then_release_returns_to_coexistence() {
        let mut f = itvt();
        let ee = Point3::new(0.45, -0.10, 0.25); // above region 1
        // The wrist rests at the end-effector: cooperation.
        let (t, ev) = hold(&mut f, 0.0, 3.0, ee, ee, 0.0);
        assert_eq!(names_of(&ev), ["cooperation_detected"]);
        assert_eq!((f.tree(), f.mode()), (Tree::Vt, Mode::Approach));
        // Contact, guidance with a firm grip; posteriors are frozen.
        let before = f.active_filter().marginals().to_vec();
        let (t, ev) = hold(&mut f, t, 1.0, region("0"), ee, 25.0);
        assert_eq!(names_of(&ev), ["contact"]);
        assert_eq!(f.mode(), Mode::Guidance);
        assert_eq!(f.active_filter().marginals(), &before[..], "tracking pauses during guidance");
        // Let go for 1.6 s.
        let (_, ev) = hold(&mut f, t, 1.6, region("0"), ee, 0.0);
        assert_eq!(names_of(&ev), ["release:1"]);
        assert_eq!((f.tree(), f.mode()), (Tree::It, Mode::Coexistence));
    }

    #[test]
    fn heading_for_a_region_while_approaching_is_abnormal() {
        let mut f = itvt();
        let ee = Point3::new(0.30, 0.10, 0.25);
        let (t, ev) = hold(&mut f, 0.0, 3.0, ee, ee, 0.0);
        assert_eq!(names_of(&ev), ["cooperation_detected"]);
        let (_, ev) = hold(&mut f, t, 3.0, region("prep"), ee, 0.0);
        assert!(names_of(&ev).contains(&"abnormal_detected".to_owned()), "{:?}", names_of(&ev));
        assert_eq!((f.tree(), f.mode()), (Tree::It, Mode::Coexistence));
    }

    #[test]
    fn switching_trees_carries_the_leaf_posterior() {
        let mut f = itvt();
        hold(&mut f, 0.0, 1.0, region("2"), EE_PARKED, 0.0);
        let it = f.it.filter();
        let it_leaves: Vec<(String, f64)> =
            it.tree().leaves().map(|l| (it.tree().node(l).name.clone(), it.marginal(l))).collect();
        f.switch_to(Tree::Vt);
        let vt = f.vt.filter();
        let mut abnormal_mass = 0.0;
        for (name, p) in &it_leaves {
            let in_vt = vt.marginal(vt.tree().find(name).unwrap());
            assert!((in_vt - p).abs() < 1e-15, "{name}: {in_vt} vs {p}");
            if name != "failure_recovery" {
                abnormal_mass += p;
            }
        }
        let abnormal = vt.marginal(vt.tree().find("abnormal").unwrap());
        assert!((abnormal - abnormal_mass).abs() < 1e-15, "a parent's mass is the sum of its leaves");
        let normal = vt.marginal(vt.tree().find("normal").unwrap());
        assert!((normal + abnormal - 1.0).abs() < 1e-15);
    }

    fn with_flow(flow: Flow) -> Itvt {
        Itvt::new(ItvtConfig { flow, ..ItvtConfig::new(default_regions()) }).unwrap()
    }

    #[test]
    fn without_verification_the_approach_lasts_until_contact() {
        let mut f = with_flow(Flow::HitIt);
        let ee = Point3::new(0.30, 0.10, 0.25);
        let (t, ev) = hold(&mut f, 0.0, 3.0, ee, ee, 0.0);
        assert_eq!(names_of(&ev), ["cooperation_detected"]);
        assert_eq!((f.tree(), f.mode()), (Tree::It, Mode::Approach));
        let (_, ev) = hold(&mut f, t, 4.0, region("prep"), ee, 0.0);
        assert!(!names_of(&ev).contains(&"abnormal_detected".to_owned()), "{:?}", names_of(&ev));
        assert_eq!(f.mode(), Mode::Approach);
    }

    #[test]
    fn no_dwell_carries_over_into_the_next_mode() {
        // Without VT the tree never switches; the cooperation timer must
        // still start afresh after a release.
        let mut f = with_flow(Flow::HitIt);
        let ee = Point3::new(0.30, 0.10, 0.25);
        let (t, _) = hold(&mut f, 0.0, 3.0, ee, ee, 0.0);
        let (t, _) = hold(&mut f, t, 0.5, ee, ee, 30.0);
        let (t, ev) = hold(&mut f, t, 1.6, ee, ee, 0.0);
        assert_eq!(names_of(&ev), ["release"]);
        let released = ev[0].t;
        let (_, ev) = hold(&mut f, t, 2.0, ee, ee, 0.0);
        let again = ev.iter().find(|e| e.kind == EventKind::CooperationDetected).expect("the hand is still there");
        assert!(again.t - released >= 0.5 - 1e-9, "a fresh 0.5 s dwell: {} after {released}", again.t);
    }

    #[test]
    fn task_only_tracking_never_detects_cooperation() {
        let mut f = with_flow(Flow::TaskOnly);
        let ee = Point3::new(0.30, 0.10, 0.25);
        // A hand resting at the robot has no leaf of its own here, so the
        // nearest region takes it; what matters is that nothing cooperates.
        let (t, ev) = hold(&mut f, 0.0, 3.0, ee, ee, 0.0);
        assert!(!names_of(&ev).iter().any(|e| e.starts_with("cooperation")), "{:?}", names_of(&ev));
        assert_eq!(f.mode(), Mode::Coexistence);
        let (_, ev) = hold(&mut f, t, 4.0, region("2"), ee, 0.0);
        assert!(names_of(&ev).contains(&"alignment_started:2".to_owned()), "{:?}", names_of(&ev));
        assert_eq!(f.mode(), Mode::Coexistence);
        assert_eq!(f.active_filter().tree().root().name, "task");
    }

    #[test]
    fn a_release_away_from_every_region_names_none() {
        let mut f = itvt();
        let ee = Point3::new(0.25, 0.45, 0.30); // far from every task region
        let (t, _) = hold(&mut f, 0.0, 3.0, ee, ee, 0.0);
        let (t, _) = hold(&mut f, t, 0.5, ee, ee, 30.0);
        let (_, ev) = hold(&mut f, t, 2.0, ee, ee, 0.0);
        assert_eq!(names_of(&ev), ["release"]);
        assert_eq!(ev[0].kind.region(), None);
    }

    #[test]
    fn contact_in_coexistence_is_the_robots_own_push() {
        let mut f = itvt();
        let mut events = Vec::new();
        f.observe_force(0.0, 50.0, &mut events).unwrap();
        assert!(events.is_empty());
        assert_eq!(f.mode(), Mode::Coexistence);
    }

    #[test]
    fn rejected_samples_change_nothing() {
        let mut f = itvt();
        let mut events = Vec::new();
        f.track(&obs(1.0, EE_PARKED, EE_PARKED), &mut events).unwrap();
        assert!(f.track(&obs(1.0, EE_PARKED, EE_PARKED), &mut events).is_err());
        let no_ee = Observation { t: 2.0, wrist: EE_PARKED, end_effector: None };
        assert_eq!(f.track(&no_ee, &mut events).unwrap_err(), TrackError::MissingEndEffector);
        assert!(f.observe_force(2.0, f64::NAN, &mut events).is_err());
        f.track(&obs(2.0, EE_PARKED, EE_PARKED), &mut events).unwrap();
    }

    #[test]
    fn events_serialize_with_t_event_and_region() {
        let e = Event { t: 1.5, kind: EventKind::TaskQueued { region: "2".into() } };
        assert_eq!(serde_json::to_string(&e).unwrap(), r#"{"t":1.5,"event":"task_queued","region":"2"}"#);
        let back: Event = serde_json::from_str(r#"{"t":1.5,"event":"task_queued","region":"2"}"#).unwrap();
        assert_eq!(back, e);
        let e = Event { t: 3.0, kind: EventKind::CooperationDetected };
        assert_eq!(serde_json::to_string(&e).unwrap(), r#"{"t":3.0,"event":"cooperation_detected"}"#);
    }
}
