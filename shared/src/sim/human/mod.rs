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
//!   it above the part, and lets go. It waits for the robot's push with its
//!   hand back at rest, out of the way; if the robot then does not push, the
//!   human pushes down through it.
//! - An aligned part that an idle robot leaves alone for `expect_push_s` is
//!   pushed the same way: the human fetches the robot.
//! - It gives up on a part when the robot does not respond within
//!   `patience_s`.
//! - Sometimes it fools a tracker: a reach passes by the tool on its way
//!   somewhere else, a request for help is abandoned halfway to fix an
//!   alignment first (Fig. 8e-f), or a good push is taken for a failed one
//!   and the request is withdrawn once the human looks again (Fig. 6a).
//! - It counteracts a robot only when the robot intrudes: when the tool
//!   comes within grabbing reach of a hand working at a location, or a
//!   collision is imminent. It responds after a human reaction time: it
//!   grabs the tool, guides it out of its way, lets go once the tool is at
//!   rest, and carries on. A robot that merely approaches a hand on its way
//!   elsewhere is left behind: the human keeps to its step, and a hand
//!   lingering by the tool withdraws (Sec. IV-C, Fig. 6).
//! - It lets go of a tool it guides only once the tool is at rest where it
//!   wants it, as a person putting an object down does.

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
    /// The goal of the reach under way (a reach is labelled by its
    /// destination from its first sample).
    pub intent: Intent,
    /// What the human does, as the paper's Fig. 8 labels frames.
    pub doing: Doing,
}

/// What the human does, in the labels of the paper's Fig. 8 (caption):
/// the task label is the region while dwelling or working there, failure
/// recovery while asking for help, guiding or pressing, and prep otherwise
/// (moving between locations, picking, resting).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Doing {
    /// Dwelling or working at a region (index into the regions).
    At(usize),
    /// Asking the robot for help, guiding it, or pressing through it.
    Recovering,
    /// Anything else: labelled prep.
    Moving,
}

/// How the human responds to an intruding robot.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Response {
    /// Grab it and guide it out of the way; the step under way resumes.
    Counteract(Intent),
    /// Take the hand away (a linger by the tool ends).
    Withdraw,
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
    /// A step interrupted to push an intruding robot away.
    interrupted: Option<Active>,
    /// When the human will respond to the intrusion under way (its
    /// reaction time after the intrusion began).
    react_at: Option<f64>,
    /// The tool came within reach of the hand on its own (it closed in),
    /// rather than the hand coming to it or putting it there.
    tool_came: bool,
    /// What the human last saw of each part, and when it will notice a change.
    seen: Vec<PartState>,
    noticing: Vec<Option<f64>>,
    /// Failed parts the human has noticed and will fix when free.
    to_fix: Vec<bool>,
    /// When the human will (wrongly) take a good push for a failed one.
    misjudging: Vec<Option<f64>>,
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
    /// Whether this robot yields to a hand that takes it while it stands
    /// still, learnt the same way (from a grab it resisted).
    robot_yields: Option<bool>,
    /// Since when the tool has stood still.
    tool_still_since: Option<f64>,
    /// Where the robot waited when the human first saw it: where an
    /// intruding robot is put back, out of the human's way.
    robot_home: Option<Point3<f64>>,
}
/// Distance from the tool at which the hand can grab it (m).
const REACH_M: f64 = 0.10;
/// Where the hand holds itself next to the tool when asking for help (m).
const STANDOFF_M: f64 = 0.07;
/// Height of the wrist above a part while aligning it (m).
const WRIST_ABOVE_PART_M: f64 = 0.04;
/// How close to its target the human places the tool before letting go or
/// pressing: well inside a push's tolerance (m).
const PLACED_M: f64 = 0.004;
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
/// A tool that has come this far towards the waiting hand has answered
/// its request (m): a visible move, unlike an idle robot's stillness.
const ANSWERED_M: f64 = 0.005;
/// A tool slower than this is still (m/s).
const TOOL_STILL_MPS: f64 = 0.02;
/// A held tool slower than this is at rest in the hand: the human lets go
/// only then, so that the tool stays where it was put (m/s). Below it the
/// admittance's coasting after the hand lets go (velocity × M/D = 0.9 s)
/// is under 3 mm.
const TOOL_AT_REST_MPS: f64 = 0.003;
/// A hand this far from the tool it guides has lost it (m).
const LAGGING_M: f64 = 0.15;
/// A guide that lags, or is resisted, for longer than this after it
/// started lets go (s).
const LET_GO_AFTER_S: f64 = 1.0;
/// A pull this hard is the hand meeting a robot that does not yield: an
/// admittance moves at a few newtons (N).
const HARD_PULL_N: f64 = 20.0;
/// How much of the tool's error the hand corrects each period, and the
/// largest correction it makes (m): a person nudges, never yanks.
const NUDGE_GAIN: f64 = 0.002;
const NUDGE_MAX_M: f64 = 0.05;
/// A tool faster than this is the robot doing something (m/s), which earns
/// it this much more time before the human presses by hand (s).
const ROBOT_BUSY_MPS: f64 = 0.01;
const ROBOT_BUSY_GRACE_S: f64 = 0.5;
/// A guided tool this far below the still hand, and going down, is the
/// robot pushing on its own (m).
const PULLED_DOWN_M: f64 = 0.02;
/// A press by hand goes this far below the part's top (m), in this long (s).
const PRESS_DEPTH_M: f64 = 0.03;
const PRESS_DURATION_S: f64 = 1.5;

/// A tool closing on the hand faster than this is coming at it (m/s).
const CLOSING_MPS: f64 = 0.05;
/// A collision is imminent when a closing tool would touch the hand within
/// this time: the gap (distance less the hand's radius) over the closing
/// speed (s, m).
const IMMINENT_S: f64 = 0.5;
const HAND_RADIUS_M: f64 = 0.04;
/// How far the hand steps back from a tool about to push when it expects
/// to press itself, and when it takes back a request for help (m).
const STEP_BACK_M: f64 = 0.3;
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
            react_at: None,
            tool_came: false,
            seen: vec![PartState::Unaligned; regions.len()],
            noticing: vec![None; regions.len()],
            to_fix: vec![false; regions.len()],
            misjudging: vec![None; regions.len()],
            expect_push: vec![None; regions.len()],
            help_since: vec![None; regions.len()],
            sway_phase: [rng.random::<f64>() * 6.3, rng.random::<f64>() * 6.3, rng.random::<f64>() * 6.3],
            regions,
            rng,
            done_at: None,
            robot_pushes: None,
            robot_yields: None,
            tool_still_since: None,
            robot_home: None,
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
            Step::Dwell { intent: Intent::Region(r), .. } if *r != self.prep => format!("looking at {}", name(r)),
            Step::Dwell { .. } => "picking a part".into(),
            Step::AskHelp { part, .. } => format!("asking help with {}", name(part)),
            Step::Guide { part } => format!("guiding the robot to {}", name(part)),
            Step::WaitPush { part } => format!("waiting for a push at {}", name(part)),
            Step::PressDown { part } => format!("pushing {} through the robot", name(part)),
            Step::PushAway { .. } => "pushing the robot out of the way".into(),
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
        self.robot_home.get_or_insert(robot.tool);
        if robot.tool_velocity.norm() < TOOL_STILL_MPS {
            self.tool_still_since.get_or_insert(t);
        } else {
            self.tool_still_since = None;
        }
        self.watch_parts(t, robot, parts);
        if self.active.is_none() {
            self.start_next(t, robot, parts);
        }
        self.respond_to_intrusion(t, robot);
        let before = self.hand;
        let (intent, hand_force) = self.act(t, robot, parts);
        let doing = self.doing(t, intent);
        if let Some(last) = self.last_t
            && t > last
        {
            self.hand_velocity = (self.hand - before) / (t - last);
        }
        self.last_t = Some(t);
        let sway = Vector3::from(std::array::from_fn(|i| {
            SWAY_M * libm::sin(t * (0.7 + 0.2 * i as f64) * std::f64::consts::TAU + self.sway_phase[i])
        }));
        HumanSample { wrist: self.hand + sway, hand_force, intent, doing }
    }

    /// What the human does, as the paper's Fig. 8 labels it.
    fn doing(&self, t: f64, intent: Intent) -> Doing {
        let Some(active) = &self.active else { return Doing::Moving };
        let arrived = active.path.is_none_or(|p| p.done(t));
        match active.step {
            Step::AskHelp { .. } | Step::Guide { .. } | Step::PressDown { .. } => Doing::Recovering,
            Step::Dwell { intent: Intent::Region(r), .. } if arrived => Doing::At(r),
            _ if intent == Intent::Help => Doing::Recovering,
            _ => Doing::Moving,
        }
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
                    if part == PartState::Assembled
                        && self.seen[r] == PartState::Aligned
                        && self.rng.random::<f64>() < self.params.misjudge_prob
                    {
                        self.misjudging[r] = Some(t + self.uniform(self.params.inspect_s));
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
            if let Some(at) = self.misjudging[r]
                && t >= at
            {
                self.misjudging[r] = None;
                self.plan_mistaken_request(r);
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

    /// Responds to an intruding robot, a reaction time after the intrusion
    /// began (if it still intrudes then).
    fn respond_to_intrusion(&mut self, t: f64, robot: &RobotView) {
        let to_hand = self.hand - robot.tool;
        let welcome = self.active.as_ref().is_none_or(|a| {
            matches!(a.step, Step::AskHelp { .. } | Step::Guide { .. } | Step::PressDown { .. } | Step::PushAway { .. })
        });
        if to_hand.norm() >= REACH_M || welcome {
            self.tool_came = false;
        } else if self.closing_speed(robot) > CLOSING_MPS {
            self.tool_came = true;
        }
        let Some(response) = self.intrusion(t, robot) else {
            self.react_at = None;
            return;
        };
        let at = match self.react_at {
            Some(at) => at,
            None => {
                let at = t + self.uniform(self.params.reaction_s);
                *self.react_at.insert(at)
            }
        };
        if t < at {
            return;
        }
        self.react_at = None;
        match response {
            Response::Counteract(intent) => {
                self.interrupted = self.active.take();
                self.begin(t, Step::PushAway { intent }, robot);
            }
            Response::Withdraw => {
                if let Some(active) = &mut self.active {
                    active.deadline = t; // a linger ends now
                }
            }
        }
    }

    /// Whether the robot intrudes on what the human does, and how the human
    /// will respond. The human's own steps only: when it asks for the robot
    /// or holds it, the robot is welcome.
    fn intrusion(&self, t: f64, robot: &RobotView) -> Option<Response> {
        let active = self.active.as_ref()?;
        let to_hand = self.hand - robot.tool;
        let distance = to_hand.norm();
        if distance >= REACH_M {
            return None;
        }
        let closing_speed = self.closing_speed(robot);
        let closing = closing_speed > CLOSING_MPS;
        let imminent = closing && (distance - HAND_RADIUS_M).max(0.0) < closing_speed * IMMINENT_S;
        let arrived = active.path.is_none_or(|p| p.done(t));
        match active.step {
            // Working at a location: a tool that came within reach is in
            // the way (one the hand put there itself is not).
            Step::Dwell { intent, .. } if arrived && self.tool_came => Some(Response::Counteract(intent)),
            // Lingering by the tool on the way elsewhere: the hand withdraws.
            Step::PassTool { .. } if closing && arrived => Some(Response::Withdraw),
            Step::MoveTo { intent, .. } | Step::Dwell { intent, .. } | Step::PassTool { intent } if imminent => {
                Some(Response::Counteract(intent))
            }
            Step::WaitPush { part } if imminent => Some(Response::Counteract(Intent::Region(part))),
            Step::Rest if imminent => Some(Response::Counteract(Intent::Region(self.prep))),
            _ => None,
        }
    }

    /// How fast the tool closes in on the hand (m/s; negative: moving apart).
    fn closing_speed(&self, robot: &RobotView) -> f64 {
        let to_hand = self.hand - robot.tool;
        (robot.tool_velocity - self.hand_velocity).dot(&to_hand) / to_hand.norm().max(1e-6)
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

    /// Steps a human with the parked robot until it works at a part, then
    /// brings the tool at its hand at `speed` (m/s) from 0.2 m away.
    /// Returns when the tool entered reach, and when the hand gripped it.
    fn tool_comes_at_a_working_hand(seed: u64, speed: f64) -> (f64, Option<f64>) {
        let regions = default_regions();
        let mut parts = vec![PartState::Unaligned; regions.len()];
        let mut human = Human::new(HumanParams::default(), regions, ChaCha8Rng::seed_from_u64(seed));
        let mut k = 0;
        let mut t = 0.0;
        while !human.activity().starts_with("aligning")
            || human.active.as_ref().unwrap().path.is_some_and(|p| !p.done(t))
        {
            t = k as f64 / 500.0;
            human.step(t, &PARKED, &mut parts);
            k += 1;
        }
        let hand = human.hand;
        let start = hand + Vector3::new(-0.2, 0.0, 0.05);
        let (mut entered, mut gripped) = (None, None);
        let mut tool = start;
        for _ in 0..1500 {
            t = k as f64 / 500.0;
            let to_hand = hand - tool;
            let velocity = if to_hand.norm() > 0.05 { to_hand.normalize() * speed } else { Vector3::zeros() };
            let sample = human.step(t, &RobotView { tool, tool_velocity: velocity }, &mut parts);
            if entered.is_none() && (sample.wrist - tool).norm() < REACH_M {
                entered = Some(t);
            }
            if gripped.is_none() && sample.hand_force.norm() > 0.0 {
                gripped = Some(t);
            }
            tool += velocity / 500.0;
            k += 1;
        }
        (entered.expect("the tool reached the hand"), gripped)
    }

    #[test]
    fn a_robot_coming_at_a_working_hand_is_pushed_off_after_a_reaction_time() {
        for seed in 0..6 {
            let (entered, gripped) = tool_comes_at_a_working_hand(seed, 0.15);
            let gripped = gripped.expect("an intruding robot is counteracted");
            let reaction = gripped - entered;
            // The sway moves the wrist by millimetres, so entering reach is
            // known to a period or two.
            assert!((0.29..=0.52).contains(&reaction), "seed {seed}: reacted after {reaction:.3} s");
        }
    }

    #[test]
    fn a_robot_waiting_by_the_hand_is_not_pushed_off() {
        // A tool the hand finds standing by its work never came at it.
        let regions = default_regions();
        let part = regions[0].center + Vector3::new(0.0, 0.0, WRIST_ABOVE_PART_M);
        let beside = RobotView { tool: part + Vector3::new(-0.06, 0.0, 0.02), tool_velocity: Vector3::zeros() };
        let mut parts = vec![PartState::Unaligned; regions.len()];
        let mut human = Human::new(HumanParams::default(), regions, ChaCha8Rng::seed_from_u64(2));
        let mut aligned_at_0 = false;
        for k in 0..(200.0 * 500.0) as usize {
            let sample = human.step(k as f64 / 500.0, &beside, &mut parts);
            aligned_at_0 |= human.activity() == "aligning 0";
            if human.activity() == "aligning 0" {
                assert_eq!(sample.hand_force, Vector3::zeros(), "the hand works beside the still tool");
            }
        }
        assert!(aligned_at_0, "the human worked at part 0, next to the tool");
    }

    #[test]
    fn a_mistaken_request_for_help_is_withdrawn_before_the_tool_is_taken() {
        // Fig. 6a: the part is assembled; the human asks for help anyway,
        // then looks again, and never takes the tool, although it stands
        // still by the hand (a firm request would take it).
        let regions = default_regions();
        let mut parts = vec![PartState::Assembled; regions.len()];
        let mut human = Human::new(HumanParams::default(), regions, ChaCha8Rng::seed_from_u64(4));
        human.agenda.clear();
        human.plan_mistaken_request(1);
        let (mut asked, mut looked) = (false, false);
        for k in 0..(15.0 * 500.0) as usize {
            let sample = human.step(k as f64 / 500.0, &PARKED, &mut parts);
            assert_eq!(sample.hand_force, Vector3::zeros(), "the tool is never taken");
            asked |= sample.intent == Intent::Help && (sample.wrist - PARKED.tool).norm() < REACH_M;
            looked |= asked && human.activity() == "looking at 1";
        }
        assert!(asked, "the hand reached the tool, asking for help");
        assert!(looked, "then withdrew to look at the part again");
        assert_eq!(parts[1], PartState::Assembled);
    }

    #[test]
    fn a_hand_waiting_for_the_robots_push_rests_unless_it_expects_to_press() {
        // Just released above part 1 after guiding the tool there.
        for (robot_pushes, rests) in [(None, true), (Some(true), true), (Some(false), false)] {
            let regions = default_regions();
            let mut parts = vec![PartState::Aligned; regions.len()];
            let mut human = Human::new(HumanParams::default(), regions, ChaCha8Rng::seed_from_u64(3));
            human.agenda.clear();
            human.robot_pushes = robot_pushes;
            let released_at = human.part_point(1) + Vector3::new(0.0, 0.0, GUIDE_HEIGHT_M);
            human.hand = released_at;
            human.job = VecDeque::from([Step::WaitPush { part: 1 }]);
            let mut wrist_at = |until_s: f64| {
                let mut wrist = human.hand;
                for k in 0..(until_s * 500.0) as usize {
                    wrist = human.step(k as f64 / 500.0, &PARKED, &mut parts).wrist;
                }
                assert!(human.activity().starts_with("waiting for a push"), "{}", human.activity());
                wrist
            };
            let rest = HumanParams::default().rest;
            if rests {
                let wrist = wrist_at(2.0);
                assert!((wrist - rest).norm() < 0.01, "{robot_pushes:?}: waits at {wrist}, not at rest");
            } else {
                let wrist = wrist_at(0.95);
                let stepped = (wrist - released_at).norm();
                assert!((stepped - STEP_BACK_M).abs() < 0.01, "{robot_pushes:?}: stepped back {stepped} m");
                assert!((wrist - rest).norm() > 0.1, "{robot_pushes:?}: went to rest");
            }
        }
    }

    #[test]
    fn the_hand_moves_smoothly() {
        let (_, _, samples) = run(1, PARKED, 20.0);
        let fastest = samples.windows(2).map(|w| (w[1].wrist - w[0].wrist).norm() * 500.0).fold(0.0, f64::max);
        assert!(fastest < 1.2, "peak hand speed {fastest} m/s");
    }
}
