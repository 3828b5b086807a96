//! The human's agenda: jobs made of steps (place a part, fix a failed one,
//! fetch the robot), and how each step begins (its path and deadline).

use nalgebra::{Point3, Vector3};
use rand::Rng;

use super::{
    CHANGE_MIND_S, GUIDE_HEIGHT_M, Human, Intent, MIN_JERK_PEAK_TO_MEAN, MIN_REACH_S, PartState, RobotView, STANDOFF_M,
    STEP_BACK_M,
};
use crate::sim::noise::gauss;

/// A minimum-jerk path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Path {
    pub(super) from: Point3<f64>,
    pub(super) to: Point3<f64>,
    pub(super) t0: f64,
    pub(super) duration: f64,
}

impl Path {
    pub(super) fn at(&self, t: f64) -> Point3<f64> {
        let s = ((t - self.t0) / self.duration).clamp(0.0, 1.0);
        let blend = s * s * s * (10.0 - 15.0 * s + 6.0 * s * s);
        self.from + (self.to - self.from) * blend
    }

    pub(super) fn done(&self, t: f64) -> bool {
        t >= self.t0 + self.duration
    }
}

/// What to do next, one step of a job.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Step {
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
        ask: Ask,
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

/// How firmly the human asks for help.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Ask {
    /// Until the robot comes, or patience runs out.
    Firm,
    /// May be abandoned halfway, to fix the alignment first (Fig. 8e-f).
    MayChangeMind,
    /// The part is in fact assembled: the request is withdrawn once the
    /// human looks again (Fig. 6a).
    Mistaken,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum DwellDone {
    Nothing,
    Aligned(usize),
}

/// The step under way, with its timing.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Active {
    pub(super) step: Step,
    pub(super) since: f64,
    pub(super) path: Option<Path>,
    /// When a dwell or wait ends, or a change of mind happens.
    pub(super) deadline: f64,
    /// For a grip: when the grab started.
    pub(super) grabbed_at: Option<f64>,
    /// For a grip: since when the robot has resisted a hard pull.
    pub(super) resisted_since: Option<f64>,
    /// For a request for help: how far the tool has come towards the hand
    /// since the hand arrived beside it (m).
    pub(super) tool_came_m: f64,
    /// Where the hand is relative to its path (the human's corrections).
    pub(super) offset: Vector3<f64>,
}

impl Human {
    pub(super) fn plan_place(&mut self, r: usize) {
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

    pub(super) fn fix_steps(&self, r: usize, ask: Ask) -> [Step; 3] {
        [
            Step::MoveTo { target: self.part_point(r), intent: Intent::Region(r) },
            Step::Dwell {
                at: self.part_point(r),
                range: self.params.realign_s,
                intent: Intent::Region(r),
                then: DwellDone::Aligned(r),
            },
            Step::AskHelp { part: r, ask },
        ]
    }

    /// Re-align a part, then ask for help with it: the next job.
    pub(super) fn plan_fix(&mut self, r: usize) {
        let job = self.fix_steps(r, Ask::MayChangeMind).to_vec();
        self.agenda.push_front(job);
    }

    /// Ask for help with a part wrongly believed failed, then look at it
    /// again (and find it assembled): the next job.
    pub(super) fn plan_mistaken_request(&mut self, r: usize) {
        let at = self.part_point(r);
        self.agenda.push_front(vec![
            Step::AskHelp { part: r, ask: Ask::Mistaken },
            Step::MoveTo { target: at, intent: Intent::Region(r) },
            Step::Dwell { at, range: self.params.inspect_s, intent: Intent::Region(r), then: DwellDone::Nothing },
        ]);
    }

    /// Fetch the robot to push a part it left alone: the next job.
    pub(super) fn plan_fetch_robot(&mut self, r: usize) {
        self.agenda.push_front(vec![Step::AskHelp { part: r, ask: Ask::Firm }]);
    }

    /// What the job under way does next (before its remaining steps).
    pub(super) fn then_do(&mut self, step: Step) {
        self.job.push_front(step);
    }

    pub(super) fn start_next(&mut self, t: f64, robot: &RobotView, parts: &[PartState]) {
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

    pub(super) fn path_to(&self, t: f64, target: Point3<f64>, speed: f64) -> Path {
        let d = (target - self.hand).norm();
        Path { from: self.hand, to: target, t0: t, duration: (MIN_JERK_PEAK_TO_MEAN * d / speed).max(MIN_REACH_S) }
    }

    pub(super) fn begin(&mut self, t: f64, step: Step, robot: &RobotView) {
        let mut active = Active {
            step: step.clone(),
            since: t,
            path: None,
            deadline: f64::INFINITY,
            grabbed_at: None,
            resisted_since: None,
            tool_came_m: 0.0,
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
            Step::AskHelp { ask, .. } => {
                active.path = Some(self.path_to(t, self.beside_tool(robot), self.params.peak_speed_mps));
                let withdraws = match ask {
                    Ask::Firm => false,
                    Ask::MayChangeMind => self.rng.random::<f64>() < self.params.change_mind_prob,
                    Ask::Mistaken => true,
                };
                if withdraws {
                    let reach = active.path.unwrap().duration;
                    active.deadline = t + reach + self.uniform(CHANGE_MIND_S);
                }
            }
            Step::Guide { part } => {
                let sigma = self.params.placement_error_m;
                let above = self.regions[part].center
                    + Vector3::new(gauss(&mut self.rng, sigma), gauss(&mut self.rng, sigma), GUIDE_HEIGHT_M);
                active.path = Some(self.path_to(t, above, self.params.guide_speed_mps));
                active.grabbed_at = Some(t);
            }
            Step::WaitPush { .. } => {
                // Take the hand out of the way of a tool about to push, and
                // watch. A robot expected to push takes several seconds (the
                // release takes 1.5 s to register, the push a few more), so
                // the hand goes back to where it rests: people do not hold an
                // arm out unsupported for nothing, since a static shoulder
                // load is tiring (Chaffin, "Localized muscle fatigue", J.
                // Occup. Med. 15(4), 1973), and people working beside a robot
                // are taught to keep their hands clear of it while it works.
                // A human who has seen that this robot leaves the push to it
                // only steps back, to press soon.
                let (back, deadline) = match self.robot_pushes {
                    Some(false) => (self.stepped_back(), t + 1.0),
                    _ => (self.params.rest, t + 1.5 + self.params.expect_push_s + 3.0),
                };
                active.path = Some(self.path_to(t, back, self.params.peak_speed_mps));
                active.deadline = deadline;
            }
            Step::PressDown { part } => {
                // First line the tool up over the part; pressing comes after.
                let above = self.regions[part].center + Vector3::new(0.0, 0.0, GUIDE_HEIGHT_M);
                active.path = Some(self.path_to(t, above, self.params.guide_speed_mps));
                active.grabbed_at = Some(t);
            }
            Step::PushAway { .. } => {
                // Grab the tool and move it out of the way: back to where
                // the robot waited. Nothing needs placing precisely, so the
                // hand moves at the speed of its own reaches, not the slow
                // speed of guiding to a part (speed falls with the accuracy
                // a movement needs: Fitts, J. Exp. Psychol. 47(6), 1954).
                let out_of_the_way = self.robot_home.unwrap_or(robot.tool);
                active.path = Some(self.path_to(t, out_of_the_way, self.params.peak_speed_mps));
                active.grabbed_at = Some(t);
            }
            Step::Rest => {
                active.path = Some(self.path_to(t, self.params.rest, self.params.peak_speed_mps));
                active.deadline = t + 0.5;
            }
        }
        self.active = Some(active);
    }

    /// Where the hand steps back to from where it is: `STEP_BACK_M` toward
    /// its rest.
    pub(super) fn stepped_back(&self) -> Point3<f64> {
        self.hand + (self.params.rest - self.hand).normalize() * STEP_BACK_M
    }

    /// A point next to the tool, on the side of the hand.
    pub(super) fn beside_tool(&self, robot: &RobotView) -> Point3<f64> {
        let away = self.hand - robot.tool;
        let dir = if away.norm() > 1e-6 { away.normalize() } else { Vector3::x() };
        robot.tool + dir * STANDOFF_M
    }
}
