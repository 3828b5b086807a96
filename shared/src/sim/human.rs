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

use std::collections::VecDeque;

use nalgebra::{Point3, Vector3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::flow::cell::Region;
use crate::robot::workcell::HumanParams;
use crate::sim::noise::gauss;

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

/// A minimum-jerk path.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Path {
    from: Point3<f64>,
    to: Point3<f64>,
    t0: f64,
    duration: f64,
}

impl Path {
    fn at(&self, t: f64) -> Point3<f64> {
        let s = ((t - self.t0) / self.duration).clamp(0.0, 1.0);
        let blend = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
        self.from + (self.to - self.from) * blend
    }

    fn done(&self, t: f64) -> bool {
        t >= self.t0 + self.duration
    }
}

/// What to do next, one step of a job.
#[derive(Debug, Clone, PartialEq)]
enum Step {
    MoveTo {
        target: Point3<f64>,
        intent: Intent,
    },
    /// Pass by the tool and linger a moment (then carry on to the intent).
    PassTool {
        intent: Intent,
    },
    /// Stay at `at` (returning there first if the hand was taken away).
    Dwell {
        at: Point3<f64>,
        range: [f64; 2],
        intent: Intent,
        then: DwellDone,
    },
    AskHelp {
        part: usize,
        may_change_mind: bool,
    },
    Guide {
        part: usize,
    },
    WaitPush {
        part: usize,
    },
    PressDown {
        part: usize,
    },
    /// Shove an unwanted robot away, then carry on with what was interrupted.
    PushAway {
        intent: Intent,
    },
    Rest,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum DwellDone {
    Nothing,
    Aligned(usize),
}

/// The step under way, with its timing.
#[derive(Debug, Clone, PartialEq)]
struct Active {
    step: Step,
    since: f64,
    path: Option<Path>,
    /// When a dwell or wait ends, or a change of mind happens.
    deadline: f64,
    /// For a grip: when the grab started.
    grabbed_at: Option<f64>,
    /// Where the hand is relative to its path (the human's corrections).
    offset: Vector3<f64>,
}

/// What one period of a step did.
struct Acted {
    intent: Intent,
    /// The step is over (the next one starts in the next period).
    finished: bool,
    /// The hand's force on the tool (N).
    force: Vector3<f64>,
}

impl Acted {
    /// The step is over, the hand lets go.
    fn done(intent: Intent) -> Self {
        Acted { intent, finished: true, force: Vector3::zeros() }
    }

    /// The step goes on, the hand exerts no force.
    fn going(intent: Intent) -> Self {
        Acted { intent, finished: false, force: Vector3::zeros() }
    }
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

    fn plan_place(&mut self, r: usize) {
        let prep = self.part_point(self.prep);
        let at_part = self.part_point(r);
        let pick = Intent::Region(self.prep);
        let mut job = vec![
            Step::MoveTo { target: prep, intent: pick },
            Step::Dwell { at: prep, range: self.params.pick_s, intent: pick, then: DwellDone::Nothing },
        ];
        if self.rng.random::<f64>() < self.params.pass_near_prob {
            job.push(Step::PassTool { intent: Intent::Region(r) });
        }
        job.extend([
            Step::MoveTo { target: at_part, intent: Intent::Region(r) },
            Step::Dwell {
                at: at_part,
                range: self.params.align_s,
                intent: Intent::Region(r),
                then: DwellDone::Aligned(r),
            },
        ]);
        self.agenda.push_back(job);
    }

    fn fix_steps(&self, r: usize, may_change_mind: bool) -> [Step; 3] {
        [
            Step::MoveTo { target: self.part_point(r), intent: Intent::Region(r) },
            Step::Dwell {
                at: self.part_point(r),
                range: self.params.realign_s,
                intent: Intent::Region(r),
                then: DwellDone::Aligned(r),
            },
            Step::AskHelp { part: r, may_change_mind },
        ]
    }

    /// Re-align a part, then ask for help with it: the next job.
    fn plan_fix(&mut self, r: usize) {
        let job = self.fix_steps(r, true).to_vec();
        self.agenda.push_front(job);
    }

    /// Fetch the robot to push a part it left alone: the next job.
    fn plan_fetch_robot(&mut self, r: usize) {
        self.agenda.push_front(vec![Step::AskHelp { part: r, may_change_mind: false }]);
    }

    /// What the job under way does next (before its remaining steps).
    fn then_do(&mut self, step: Step) {
        self.job.push_front(step);
    }

    /// Advances the human to `t`. `parts` is the world's truth; the human
    /// changes it only by aligning and by giving up.
    pub fn step(&mut self, t: f64, robot: &RobotView, parts: &mut [PartState]) -> HumanSample {
        if robot.tool_velocity.norm() < 0.02 {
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
            0.003 * libm::sin(t * (0.7 + 0.2 * i as f64) * std::f64::consts::TAU + self.sway_phase[i])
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
                let idle = robot.tool_velocity.norm() < 0.02;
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
        (distance < 0.12 && closing_speed > 0.05).then_some(intent)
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

    fn start_next(&mut self, t: f64, robot: &RobotView, parts: &[PartState]) {
        if self.job.is_empty()
            && let Some(next) = self.agenda.pop_front()
        {
            self.job = next.into();
        }
        let step = match self.job.pop_front() {
            Some(step) => step,
            None if parts.iter().zip(&self.regions).all(|(p, r)| !r.is_task() || p.settled()) => {
                self.done_at.get_or_insert(t);
                Step::Rest
            }
            None => Step::Rest,
        };
        self.begin(t, step, robot);
    }

    fn path_to(&self, t: f64, target: Point3<f64>, speed: f64) -> Path {
        let d = (target - self.hand).norm();
        Path { from: self.hand, to: target, t0: t, duration: (1.875 * d / speed).max(0.3) }
    }

    fn begin(&mut self, t: f64, step: Step, robot: &RobotView) {
        let mut active = Active {
            step: step.clone(),
            since: t,
            path: None,
            deadline: f64::INFINITY,
            grabbed_at: None,
            offset: Vector3::zeros(),
        };
        match step {
            Step::MoveTo { target, .. } => active.path = Some(self.path_to(t, target, self.params.peak_speed_mps)),
            Step::PassTool { .. } => {
                let near = self.beside_tool(robot);
                active.path = Some(self.path_to(t, near, self.params.peak_speed_mps));
                active.deadline = active.path.unwrap().t0 + active.path.unwrap().duration;
                active.deadline += self.uniform(self.params.linger_s);
            }
            Step::Dwell { at, range, .. } => {
                if (at - self.hand).norm() > 0.01 {
                    active.path = Some(self.path_to(t, at, self.params.peak_speed_mps));
                }
                let arrive = active.path.map_or(t, |p| p.t0 + p.duration);
                active.deadline = arrive + self.uniform(range);
            }
            Step::AskHelp { may_change_mind, .. } => {
                active.path = Some(self.path_to(t, self.beside_tool(robot), self.params.peak_speed_mps));
                if may_change_mind && self.rng.random::<f64>() < self.params.change_mind_prob {
                    let reach = active.path.unwrap().duration;
                    active.deadline = t + reach + self.uniform([0.6, 1.2]);
                }
            }
            Step::Guide { part } => {
                let sigma = self.params.placement_error_m;
                let above = self.regions[part].center
                    + Vector3::new(gauss(&mut self.rng, sigma), gauss(&mut self.rng, sigma), GUIDE_HEIGHT_M);
                active.path = Some(self.path_to(t, above, self.params.guide_speed_mps));
                active.grabbed_at = Some(t);
            }
            Step::WaitPush { part } => {
                // Step back from a tool that is about to move, and watch.
                let back = self.hand + (self.params.rest - self.hand).normalize() * 0.3;
                active.path = Some(self.path_to(t, back, self.params.peak_speed_mps));
                // The release takes 1.5 s to register, the push a few more.
                let _ = part;
                active.deadline = match self.robot_pushes {
                    Some(false) => t + 1.0,
                    _ => t + 1.5 + self.params.expect_push_s + 3.0,
                };
            }
            Step::PressDown { part } => {
                // First line the tool up over the part; pressing comes after.
                let above = self.regions[part].center + Vector3::new(0.0, 0.0, GUIDE_HEIGHT_M);
                active.path = Some(self.path_to(t, above, self.params.guide_speed_mps));
                active.grabbed_at = Some(t);
            }
            Step::PushAway { .. } => {
                // Back towards where the robot stands (its base), level.
                let back = Vector3::new(-robot.tool.x, -robot.tool.y, 0.0);
                let dir = if back.norm() > 1e-6 { back.normalize() } else { -Vector3::x() };
                active.path = Some(self.path_to(t, robot.tool + dir * 0.2, self.params.guide_speed_mps * 2.0));
                active.grabbed_at = Some(t);
            }
            Step::Rest => {
                active.path = Some(self.path_to(t, self.params.rest, self.params.peak_speed_mps));
                active.deadline = t + 0.5;
            }
        }
        self.active = Some(active);
    }

    /// A point next to the tool, on the side of the hand.
    fn beside_tool(&self, robot: &RobotView) -> Point3<f64> {
        let away = self.hand - robot.tool;
        let dir = if away.norm() > 1e-6 { away.normalize() } else { Vector3::x() };
        robot.tool + dir * STANDOFF_M
    }

    /// Carries out the active step; returns the intention and the hand force.
    fn act(&mut self, t: f64, robot: &RobotView, parts: &mut [PartState]) -> (Intent, Vector3<f64>) {
        let mut active = self.active.take().expect("start_next ran");
        if let Some(path) = &active.path {
            self.hand = path.at(t) + active.offset;
        }
        let arrived = active.path.is_none_or(|p| p.done(t));
        let (done, going) = (Acted::done, Acted::going);
        let acted = match active.step.clone() {
            Step::MoveTo { intent, .. } => Acted { finished: arrived, ..going(intent) },
            Step::PassTool { intent } => Acted { finished: t >= active.deadline, ..going(intent) },
            Step::Dwell { intent, then, .. } => {
                if t < active.deadline {
                    going(intent)
                } else {
                    if let DwellDone::Aligned(r) = then {
                        self.aligned(t, r, parts);
                    }
                    done(intent)
                }
            }
            Step::AskHelp { part, .. } => self.ask_help(t, part, arrived, &mut active, robot, parts),
            Step::Guide { part } => self.guide(t, part, arrived, &mut active, robot),
            Step::WaitPush { part } => self.wait_push(t, part, &mut active, robot, parts),
            Step::PressDown { part } => self.press_down(t, part, arrived, &mut active, robot, parts),
            Step::PushAway { intent } if arrived => done(intent),
            Step::PushAway { intent } => Acted { force: self.grip_force(t, &active, robot), ..going(intent) },
            Step::Rest => Acted { finished: arrived && t >= active.deadline, ..going(Intent::Region(self.prep)) },
        };
        if !acted.finished {
            self.active = Some(active);
        } else if let Some(interrupted) = self.interrupted.take() {
            // Start the interrupted step again from where the hand is now.
            self.begin(t, interrupted.step, robot);
        }
        (acted.intent, acted.force)
    }

    /// A dwell over part `r` ends: the part is aligned (unless someone
    /// else settled it meanwhile), and the human expects the robot's push.
    fn aligned(&mut self, t: f64, r: usize, parts: &mut [PartState]) {
        if matches!(parts[r], PartState::Unaligned | PartState::Failed | PartState::Aligned) {
            parts[r] = PartState::Aligned;
            self.seen[r] = PartState::Aligned;
            let give_up = t + 2.0 * self.params.patience_s;
            self.expect_push[r] = Some((t + self.expect_push_s(), give_up));
        }
    }

    /// Asking for help with `part`: beside the tool until it comes to the
    /// hand (then guide it), a change of mind, or patience runs out.
    fn ask_help(
        &mut self,
        t: f64,
        part: usize,
        arrived: bool,
        active: &mut Active,
        robot: &RobotView,
        parts: &mut [PartState],
    ) -> Acted {
        let asked_at = *self.help_since[part].get_or_insert(active.since);
        let finished = Acted::done(Intent::Help);
        // Help is for an aligned part; a failed one is re-aligned first.
        if parts[part] != PartState::Aligned {
            self.help_since[part] = None;
            return finished;
        }
        if t >= active.deadline {
            // A change of mind: fix the alignment first, then ask again.
            for step in self.fix_steps(part, false).into_iter().rev() {
                self.then_do(step);
            }
            return finished;
        }
        if t - asked_at > self.params.patience_s {
            parts[part] = PartState::Abandoned;
            self.help_since[part] = None;
            return finished;
        }
        if arrived {
            // Stay beside the tool as it moves.
            self.hand += (self.beside_tool(robot) - self.hand) * FOLLOW_GAIN;
            active.path = None;
            let to_hand = self.hand - robot.tool;
            // Ready to be taken: coming to the hand (not descending onto a
            // part), or standing still for a moment (not just pausing at the
            // bottom of a push).
            let coming =
                robot.tool_velocity.dot(&to_hand) > TOOL_COMING_MPS * to_hand.norm() && robot.tool.z > WORKING_HEIGHT_M;
            let waiting = self.tool_still_since.is_some_and(|since| t - since > TOOL_WAITING_S);
            if to_hand.norm() < REACH_M && (coming || waiting) {
                self.then_do(Step::Guide { part });
                return finished;
            }
        }
        Acted { finished: false, ..finished }
    }

    /// Guiding the tool to above `part`: let go when the robot does not
    /// follow, wait for its push once the tool is placed.
    fn guide(&mut self, t: f64, part: usize, arrived: bool, active: &mut Active, robot: &RobotView) -> Acted {
        let target = active.path.expect("a guide has a path").to;
        if arrived {
            // Watch the tool, not the hand: nudge it the last bit.
            self.nudge(active, target, robot);
        }
        let force = self.grip_force(t, active, robot);
        let lagging = (self.hand - robot.tool).norm() > LAGGING_M;
        let placed = (robot.tool - target).norm() < PLACED_M && robot.tool_velocity.norm() < TOOL_STILL_MPS;
        let finished = Acted::done(Intent::Help);
        if lagging && t - active.since > LET_GO_AFTER_S {
            // The robot does not follow: let go and wait for it again.
            self.then_do(Step::AskHelp { part, may_change_mind: false });
            return finished;
        }
        if arrived && placed {
            self.then_do(Step::WaitPush { part });
            return finished;
        }
        Acted { intent: Intent::Help, finished: false, force }
    }

    /// Moves the hand's correction toward putting the tool at `target`,
    /// slowly, and never far from the path's end (or hand and robot chase
    /// each other).
    fn nudge(&mut self, active: &mut Active, target: Point3<f64>, robot: &RobotView) {
        let offset = active.offset + (target - robot.tool) * NUDGE_GAIN;
        active.offset = offset * (NUDGE_MAX_M / offset.norm().max(NUDGE_MAX_M));
        self.hand = target + active.offset;
    }

    /// Waiting for the robot's push on `part`; pressing it down by hand
    /// when the robot does nothing.
    fn wait_push(&mut self, t: f64, part: usize, active: &mut Active, robot: &RobotView, parts: &[PartState]) -> Acted {
        // The robot responded: a later request starts a new patience.
        self.help_since[part] = None;
        let mut finished = false;
        if parts[part].settled() || parts[part] == PartState::Failed {
            finished = true;
        } else if robot.tool_velocity.norm() > ROBOT_BUSY_MPS && self.robot_pushes != Some(false) {
            // The robot is doing something: give it time.
            active.deadline = active.deadline.max(t + ROBOT_BUSY_GRACE_S);
        } else if t >= active.deadline {
            self.robot_pushes = Some(false);
            self.then_do(Step::PressDown { part });
            finished = true;
        }
        Acted { intent: Intent::Region(part), finished, force: Vector3::zeros() }
    }

    /// Pressing `part` down with the tool in hand: bring it above the part,
    /// then press, until the part settles or patience runs out.
    fn press_down(
        &mut self,
        t: f64,
        part: usize,
        arrived: bool,
        active: &mut Active,
        robot: &RobotView,
        parts: &mut [PartState],
    ) -> Acted {
        let centre = self.regions[part].center;
        let pressing = active.deadline.is_finite();
        if arrived && !pressing {
            let target = centre + Vector3::new(0.0, 0.0, GUIDE_HEIGHT_M);
            self.nudge(active, target, robot);
            if (robot.tool.xy() - centre.xy()).norm() < PLACED_M && robot.tool_velocity.norm() < TOOL_STILL_MPS {
                let below = Point3::new(self.hand.x, self.hand.y, centre.z - PRESS_DEPTH_M);
                active.path = Some(Path { from: self.hand, to: below, t0: t, duration: PRESS_DURATION_S });
                active.offset = Vector3::zeros();
                active.deadline = t;
            }
        }
        let force = self.grip_force(t, active, robot);
        if parts[part] != PartState::Aligned || t - active.since > self.params.patience_s {
            if parts[part] == PartState::Aligned {
                parts[part] = PartState::Abandoned;
            }
            return Acted::done(Intent::Help);
        }
        Acted { intent: Intent::Help, finished: false, force }
    }

    /// The hand's pull on a gripped tool: the arm's impedance (a spring and a
    /// damper to where the hand is), plus the firm pull that starts a grab.
    fn grip_force(&self, t: f64, active: &Active, robot: &RobotView) -> Vector3<f64> {
        let mut force = (self.hand - robot.tool) * self.params.grip_stiffness_n_m
            + (self.hand_velocity - robot.tool_velocity) * self.params.grip_damping_ns_m;
        if active.grabbed_at.is_some_and(|at| t - at < 0.4) {
            let toward = active.path.map_or(Vector3::zeros(), |p| p.to - robot.tool);
            if toward.norm() > 1e-6 {
                force += toward.normalize() * self.params.grab_force_n;
            }
        }
        let magnitude = force.norm();
        if magnitude > self.params.max_force_n {
            force *= self.params.max_force_n / magnitude;
        }
        force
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
