//! The simulated human: a seeded, stochastic co-worker with a ground-truth
//! intention at every sample.
//!
//! Data flow: what the robot visibly does ([`RobotView`]) and the parts →
//! [`Human::step`] (500 Hz) → the true wrist, the hand's force on the tool,
//! and the true intention → cameras, force sensor, metrics.
//!
//! The human assembles the four pairs: picks a male part at prep, aligns it
//! at a region (in an order of its own), and moves on while the robot
//! pushes. It reacts only to what it can see, never to which system drives
//! the robot, so its behaviour is the same whoever it works with:
//! - A failed push is noticed after a moment; the human re-aligns the part
//!   and reaches for the robot to ask for help.
//! - It grabs the tool once the tool is within reach and either comes to
//!   the hand or stands still (a robot that moves away is not ready), guides
//!   it above the part, and lets go. If the robot then does not push, the
//!   human pushes down through it.
//! - An aligned part that an idle robot leaves alone for `expect_push_s` is
//!   pushed the same way: the human fetches the robot.
//! - It gives up on a part when the robot does not respond within
//!   `patience_s`.
//! - Sometimes it fools a tracker: a reach passes by the tool on its way
//!   somewhere else, or a request for help is abandoned halfway to fix an
//!   alignment first. A robot that comes at the hand when not asked to is
//!   pushed away.

//!
//! [`plan`] holds the human's agenda (jobs as steps) and how each step
//! begins; [`act`] carries out the step under way, one 2 ms period at a
//! time. The numbers that shape the behaviour are named below, with their
//! meaning; the per-person ones are in [`HumanParams`].

mod act;
mod plan;

use std::collections::VecDeque;

use nalgebra::{Point3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use self::plan::{Active, DwellDone, Step};
use crate::flow::cell::Region;
use crate::robot::workcell::HumanParams;

/// What the human truly intends (the ground truth of the task layer).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Intent {
    /// Reaching for, or working at, a region (index into the regions).
    Region(usize),
    /// Asking the robot for help, or guiding it: *failure recovery*.
    Help,
}

/// The true state of one part (one per task region).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PartState {
    Unaligned,
    Aligned,
    Assembled,
    /// Pushed off its alignment: it must be aligned again.
    Failed,
    /// The human gave up on it.
    Abandoned,
}

impl PartState {
    pub fn settled(self) -> bool {
        matches!(self, PartState::Assembled | PartState::Abandoned)
    }
}

/// What the human can see of the robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotView {
    pub tool: Point3<f64>,
    pub tool_velocity: Vector3<f64>,
}

/// One sample of the human.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HumanSample {
    pub wrist: Point3<f64>,
    /// Force of the hand on the tool (N, base frame); zero unless gripping.
    pub hand_force: Vector3<f64>,
    pub intent: Intent,
}

/// The simulated human.
#[derive(Debug, Clone)]
pub struct Human {
    params: HumanParams,
    regions: Vec<Region>,
    prep: usize,
    rng: ChaCha8Rng,
    hand: Point3<f64>,
    hand_velocity: Vector3<f64>,
    last_t: Option<f64>,
    /// The steps left of the job under way; a job runs to its end before the
    /// next one starts.
    job: VecDeque<Step>,
    /// Jobs to do, first first.
    agenda: VecDeque<Vec<Step>>,
    active: Option<Active>,
    /// A step interrupted to push an unwanted robot away.
    interrupted: Option<Active>,
    /// What the human last saw of each part, and when it will notice a change.
    seen: Vec<PartState>,
    noticing: Vec<Option<f64>>,
    /// Failed parts the human has noticed and will fix when free.
    to_fix: Vec<bool>,
    /// When an aligned part should have been pushed by an idle robot, and
    /// when the human stops waiting for a busy one.
    expect_push: Vec<Option<(f64, f64)>>,
    /// When the human first asked for help with a part: patience runs from
    /// there, across every retry.
    help_since: Vec<Option<f64>>,
    sway_phase: [f64; 3],
    done_at: Option<f64>,
    /// What the human has learnt of this robot: whether it pushes aligned
    /// parts on its own. Unknown at first; it is learnt from what the robot
    /// did, never from what system it runs.
    robot_pushes: Option<bool>,
    /// Since when the tool has stood still.
    tool_still_since: Option<f64>,
}
/// Distance from the tool at which the hand can grab it (m).
const REACH_M: f64 = 0.10;
/// Where the hand holds itself next to the tool when asking for help (m).
const STANDOFF_M: f64 = 0.07;
/// Height of the wrist above a part while aligning it (m).
const WRIST_ABOVE_PART_M: f64 = 0.04;
/// How close to its target the human places the tool before letting go or
/// pressing: well inside a push's tolerance (m).
const PLACED_M: f64 = 0.006;
/// A tool moving below this height is working on a part, not coming to a hand (m).
const WORKING_HEIGHT_M: f64 = 0.12;
/// Height above a part where the human leaves the tool for a push (m).
const GUIDE_HEIGHT_M: f64 = 0.10;
/// How much of the way to its place beside the moving tool the waiting
/// hand covers each 2 ms period (a first-order lag of about 0.1 s).
const FOLLOW_GAIN: f64 = 0.02;
/// A tool coming toward the hand faster than this is coming to be taken (m/s).
const TOOL_COMING_MPS: f64 = 0.03;
/// A tool still for this long beside the hand is there to be taken (s).
const TOOL_WAITING_S: f64 = 0.5;
/// A tool slower than this is still (m/s).
const TOOL_STILL_MPS: f64 = 0.02;
/// A hand this far from the tool it guides has lost it (m).
const LAGGING_M: f64 = 0.15;
/// A guide that lags for longer than this after it started lets go (s).
const LET_GO_AFTER_S: f64 = 1.0;
/// How much of the tool's error the hand corrects each period, and the
/// largest correction it makes (m): a person nudges, never yanks.
const NUDGE_GAIN: f64 = 0.002;
const NUDGE_MAX_M: f64 = 0.05;
/// A tool faster than this is the robot doing something (m/s), which earns
/// it this much more time before the human presses by hand (s).
const ROBOT_BUSY_MPS: f64 = 0.01;
const ROBOT_BUSY_GRACE_S: f64 = 0.5;
/// A press by hand goes this far below the part's top (m), in this long (s).
const PRESS_DEPTH_M: f64 = 0.03;
const PRESS_DURATION_S: f64 = 1.5;

/// A tool this close to the hand and closing faster than this, when the
/// human has not asked for it, is coming at the hand (m, m/s).
const UNWANTED_NEAR_M: f64 = 0.12;
const UNWANTED_CLOSING_MPS: f64 = 0.05;
/// How far the hand steps back from a tool about to push (m), and how far
/// it shoves an unwanted one away (m).
const STEP_BACK_M: f64 = 0.3;
const SHOVE_M: f64 = 0.2;
/// The firm pull that starts a grab lasts this long (s).
const GRAB_PULL_S: f64 = 0.4;
/// A request for help that the human abandons is abandoned this long after
/// the hand arrives beside the tool (s, drawn uniformly).
const CHANGE_MIND_S: [f64; 2] = [0.6, 1.2];
/// Amplitude of the hand's slow sway about its path (m, per axis).
const SWAY_M: f64 = 0.003;
/// Minimum-jerk motion: the peak speed is 1.875 times the mean speed, and
/// no reach is shorter than `MIN_REACH_S`.
const MIN_JERK_PEAK_TO_MEAN: f64 = 1.875;
const MIN_REACH_S: f64 = 0.3;

impl Human {
    /// `regions` in the base frame; parts sit at the task regions.
    pub fn new(params: HumanParams, regions: Vec<Region>, rng: ChaCha8Rng) -> Self {
        let mut rng = rng;
        let prep = regions.iter().position(|r| !r.is_task()).unwrap_or(0);
        let mut tasks: Vec<usize> = (0..regions.len()).filter(|&i| regions[i].is_task()).collect();
        // The human's own order: a random permutation.
        for i in (1..tasks.len()).rev() {
            tasks.swap(i, rng.random_range(0..=i));
        }
        let mut human = Human {
            hand: params.rest,
            hand_velocity: Vector3::zeros(),
            last_t: None,
            params,
            prep,
            job: VecDeque::new(),
            agenda: VecDeque::new(),
            active: None,
            interrupted: None,
            seen: vec![PartState::Unaligned; regions.len()],
            noticing: vec![None; regions.len()],
            to_fix: vec![false; regions.len()],
            expect_push: vec![None; regions.len()],
            help_since: vec![None; regions.len()],
            sway_phase: [rng.random::<f64>() * 6.3, rng.random::<f64>() * 6.3, rng.random::<f64>() * 6.3],
            regions,
            rng,
            done_at: None,
            robot_pushes: None,
            tool_still_since: None,
        };
        for r in tasks {
            human.plan_place(r);
        }
        human
    }

    /// When the human finished: every part assembled or given up.
    pub fn done_at(&self) -> Option<f64> {
        self.done_at
    }

    /// What the human is doing, in a few words (for displays and logs).
    pub fn activity(&self) -> String {
        let Some(active) = &self.active else { return "idle".into() };
        let name = |r: &usize| self.regions[*r].name.clone();
        match &active.step {
            Step::MoveTo { intent: Intent::Region(r), .. } => format!("reaching {}", name(r)),
            Step::MoveTo { .. } => "reaching".into(),
            Step::PassTool { .. } => "passing the robot".into(),
            Step::Dwell { then: DwellDone::Aligned(r), .. } => format!("aligning {}", name(r)),
            Step::Dwell { .. } => "picking a part".into(),
            Step::AskHelp { part, .. } => format!("asking help with {}", name(part)),
            Step::Guide { part } => format!("guiding the robot to {}", name(part)),
            Step::WaitPush { part } => format!("waiting for a push at {}", name(part)),
            Step::PressDown { part } => format!("pushing {} through the robot", name(part)),
            Step::PushAway { .. } => "pushing the robot away".into(),
            Step::Rest => "resting".into(),
        }
    }

    fn uniform(&mut self, [lo, hi]: [f64; 2]) -> f64 {
        if hi > lo { self.rng.random_range(lo..hi) } else { lo }
    }

    fn part_point(&self, r: usize) -> Point3<f64> {
        self.regions[r].center + Vector3::new(0.0, 0.0, WRIST_ABOVE_PART_M)
    }

    /// Advances the human to `t`. `parts` is the world's truth; the human
    /// changes it only by aligning and by giving up.
    pub fn step(&mut self, t: f64, robot: &RobotView, parts: &mut [PartState]) -> HumanSample {
        if robot.tool_velocity.norm() < TOOL_STILL_MPS {
            self.tool_still_since.get_or_insert(t);
        } else {
            self.tool_still_since = None;
        }
        self.watch_parts(t, robot, parts);
        if self.active.is_none() {
            self.start_next(t, robot, parts);
        }
        if let Some(intent) = self.unwanted_approach(robot) {
            self.interrupted = self.active.take();
            self.begin(t, Step::PushAway { intent }, robot);
        }
        let before = self.hand;
        let (intent, hand_force) = self.act(t, robot, parts);
        if let Some(last) = self.last_t
            && t > last
        {
            self.hand_velocity = (self.hand - before) / (t - last);
        }
        self.last_t = Some(t);
        let sway = Vector3::from(std::array::from_fn(|i| {
            SWAY_M * libm::sin(t * (0.7 + 0.2 * i as f64) * std::f64::consts::TAU + self.sway_phase[i])
        }));
        HumanSample { wrist: self.hand + sway, hand_force, intent }
    }

    /// Notices failed pushes and parts an idle robot leaves alone.
    fn watch_parts(&mut self, t: f64, robot: &RobotView, parts: &[PartState]) {
        for (r, &part) in parts.iter().enumerate() {
            if part != self.seen[r] {
                if part == PartState::Failed && self.noticing[r].is_none() {
                    self.noticing[r] = Some(t + self.uniform(self.params.inspect_s));
                }
                if part != PartState::Aligned {
                    // A push the human did not make: the robot pushes on its own.
                    if self.seen[r] == PartState::Aligned && !self.pressing(r) {
                        self.robot_pushes = Some(true);
                    }
                    self.expect_push[r] = None;
                }
                if part != PartState::Failed {
                    self.seen[r] = part;
                }
            }
            if let Some(at) = self.noticing[r]
                && t >= at
            {
                self.noticing[r] = None;
                self.seen[r] = PartState::Failed;
                self.to_fix[r] = true;
            }
            if self.to_fix[r] && !self.busy_with(r) {
                self.to_fix[r] = false;
                if part == PartState::Failed {
                    self.plan_fix(r);
                }
            }
            if let Some((at, give_up)) = self.expect_push[r]
                && t >= at
            {
                let idle = robot.tool_velocity.norm() < TOOL_STILL_MPS;
                if part == PartState::Aligned && (idle || t >= give_up) && !self.busy_with(r) {
                    self.expect_push[r] = None;
                    if idle {
                        self.robot_pushes.get_or_insert(false);
                    }
                    self.plan_fetch_robot(r);
                } else {
                    self.expect_push[r] = Some((t + 1.0, give_up));
                }
            }
        }
    }

    /// A tool coming at the hand when the human has not asked for it: the
    /// intention of the step it interrupts.
    fn unwanted_approach(&self, robot: &RobotView) -> Option<Intent> {
        let active = self.active.as_ref()?;
        // Passing by the tool is the human's own doing; other steps are not.
        let intent = match active.step {
            Step::MoveTo { intent, .. } | Step::Dwell { intent, .. } => intent,
            _ => return None,
        };
        let to_hand = self.hand - robot.tool;
        let distance = to_hand.norm();
        let closing_speed = robot.tool_velocity.dot(&to_hand) / distance.max(1e-6);
        (distance < UNWANTED_NEAR_M && closing_speed > UNWANTED_CLOSING_MPS).then_some(intent)
    }

    /// True when the human itself is pressing part `r` through the robot.
    fn pressing(&self, r: usize) -> bool {
        self.active.as_ref().is_some_and(|a| a.step == Step::PressDown { part: r })
    }

    /// How long to give the robot to push on its own: less once the human
    /// has seen that it does not.
    fn expect_push_s(&self) -> f64 {
        match self.robot_pushes {
            Some(false) => 0.5,
            _ => self.params.expect_push_s,
        }
    }

    /// True when the current step or the agenda already deals with part `r`.
    fn busy_with(&self, r: usize) -> bool {
        let about = |s: &Step| match s {
            Step::AskHelp { part, .. } | Step::Guide { part } | Step::WaitPush { part } | Step::PressDown { part } => {
                *part == r
            }
            _ => false,
        };
        self.active.iter().chain(self.interrupted.iter()).any(|a| about(&a.step))
            || self.job.iter().any(about)
            || self.agenda.iter().flatten().any(about)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::cell::default_regions;
    use rand::SeedableRng;

    fn run(seed: u64, robot: RobotView, seconds: f64) -> (Human, Vec<PartState>, Vec<HumanSample>) {
        let regions = default_regions();
        let mut parts = vec![PartState::Unaligned; regions.len()];
        let mut human = Human::new(HumanParams::default(), regions, ChaCha8Rng::seed_from_u64(seed));
        let mut samples = Vec::new();
        for k in 0..(seconds * 500.0) as usize {
            samples.push(human.step(k as f64 / 500.0, &robot, &mut parts));
        }
        (human, parts, samples)
    }

    const PARKED: RobotView =
        RobotView { tool: Point3::new(0.30, 0.05, 0.30), tool_velocity: Vector3::new(0.0, 0.0, 0.0) };

    #[test]
    fn aligns_every_part_in_an_order_of_its_own() {
        let (_, parts, samples) = run(3, PARKED, 90.0);
        // The parked robot never pushes: every part ends aligned, or the human
        // is fetching the robot for it.
        assert!(parts.iter().take(4).all(|p| *p != PartState::Unaligned), "{parts:?}");
        let first_region = |seed| {
            let (_, _, s) = run(seed, PARKED, 6.0);
            s.iter().find_map(|s| match s.intent {
                Intent::Region(r) if r != 4 => Some(r),
                _ => None,
            })
        };
        let firsts: std::collections::BTreeSet<_> = (0..12).map(first_region).collect();
        assert!(firsts.len() > 1, "different seeds, different orders: {firsts:?}");
        assert!(samples.iter().any(|s| s.intent == Intent::Help), "an idle robot gets fetched");
    }

    #[test]
    fn the_same_seed_gives_the_same_human() {
        let (_, _, a) = run(9, PARKED, 10.0);
        let (_, _, b) = run(9, PARKED, 10.0);
        assert_eq!(a, b);
    }

    #[test]
    fn an_unresponsive_robot_is_given_up_on() {
        // The tool keeps running away from the hand: never ready to be grabbed.
        let fleeing = RobotView { tool_velocity: Vector3::new(-0.1, 0.0, 0.0), ..PARKED };
        let (human, parts, _) = run(5, fleeing, 150.0);
        assert!(parts.iter().take(4).all(|p| *p == PartState::Abandoned), "{parts:?}");
        assert!(human.done_at().is_some());
    }

    #[test]
    fn the_hand_moves_smoothly() {
        let (_, _, samples) = run(1, PARKED, 20.0);
        let fastest = samples.windows(2).map(|w| (w[1].wrist - w[0].wrist).norm() * 500.0).fold(0.0, f64::max);
        assert!(fastest < 1.2, "peak hand speed {fastest} m/s");
    }
}
