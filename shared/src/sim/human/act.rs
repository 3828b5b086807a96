//! Carrying out the step under way, one 2 ms period at a time: the hand's
//! position, the intention it expresses and its force on the tool.

use nalgebra::{Point3, Vector3};

use super::plan::{Active, Ask, DwellDone, Path, Step};
use super::{
    ANSWERED_M, FOLLOW_GAIN, GRAB_PULL_S, GUIDE_HEIGHT_M, HARD_PULL_N, Human, Intent, LAGGING_M, LET_GO_AFTER_S,
    NUDGE_GAIN, NUDGE_MAX_M, PLACED_M, PRESS_DEPTH_M, PRESS_DURATION_S, PULLED_DOWN_M, PartState, REACH_M,
    ROBOT_BUSY_GRACE_S, ROBOT_BUSY_MPS, RobotView, TOOL_AT_REST_MPS, TOOL_COMING_MPS, TOOL_STILL_MPS, TOOL_WAITING_S,
    WORKING_HEIGHT_M,
};

/// What one period of a step did.
pub(super) struct Acted {
    pub(super) intent: Intent,
    /// The step is over (the next one starts in the next period).
    pub(super) finished: bool,
    /// The hand's force on the tool (N).
    pub(super) force: Vector3<f64>,
}

impl Acted {
    /// The step is over, the hand lets go.
    pub(super) fn done(intent: Intent) -> Self {
        Acted { intent, finished: true, force: Vector3::zeros() }
    }

    /// The step goes on, the hand exerts no force.
    pub(super) fn going(intent: Intent) -> Self {
        Acted { intent, finished: false, force: Vector3::zeros() }
    }
}

impl Human {
    /// Carries out the active step; returns the intention and the hand force.
    pub(super) fn act(&mut self, t: f64, robot: &RobotView, parts: &mut [PartState]) -> (Intent, Vector3<f64>) {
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
            Step::PushAway { intent } => self.push_away(t, intent, arrived, &mut active, robot),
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
    pub(super) fn aligned(&mut self, t: f64, r: usize, parts: &mut [PartState]) {
        if matches!(parts[r], PartState::Unaligned | PartState::Failed | PartState::Aligned) {
            parts[r] = PartState::Aligned;
            self.seen[r] = PartState::Aligned;
            let give_up = t + 2.0 * self.params.patience_s;
            self.expect_push[r] = Some((t + self.expect_push_s(), give_up));
        }
    }

    /// Asking for help with `part`: beside the tool until it comes to the
    /// hand (then guide it), a change of mind, or patience runs out.
    pub(super) fn ask_help(
        &mut self,
        t: f64,
        part: usize,
        arrived: bool,
        active: &mut Active,
        robot: &RobotView,
        parts: &mut [PartState],
    ) -> Acted {
        let finished = Acted::done(Intent::Help);
        let Step::AskHelp { ask, .. } = active.step else { unreachable!("asking for help") };
        if ask == Ask::Mistaken {
            // Looking again: the part is assembled after all (the job's
            // next steps go and look).
            if t >= active.deadline {
                return finished;
            }
        } else {
            let asked_at = *self.help_since[part].get_or_insert(active.since);
            // Help is for an aligned part; a failed one is re-aligned first.
            if parts[part] != PartState::Aligned {
                self.help_since[part] = None;
                return finished;
            }
            if t >= active.deadline {
                // A change of mind: fix the alignment first, then ask again,
                // afresh: the human withdrew this request itself.
                self.help_since[part] = None;
                for step in self.fix_steps(part, Ask::Firm).into_iter().rev() {
                    self.then_do(step);
                }
                return finished;
            }
            if t - asked_at > self.params.patience_s * f64::from(self.params.requests) {
                parts[part] = PartState::Abandoned;
                self.help_since[part] = None;
                return finished;
            }
            if t - active.since > self.params.patience_s {
                // No answer: take the hand back and reach out again.
                let back = self.stepped_back();
                self.then_do(Step::AskHelp { part, ask: Ask::Firm });
                self.then_do(Step::MoveTo { target: back, intent: Intent::Help });
                return finished;
            }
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
            // How far the tool has come to the hand since it arrived.
            let dt = t - self.last_t.unwrap_or(t);
            active.tool_came_m += robot.tool_velocity.dot(&to_hand).max(0.0) / to_hand.norm().max(1e-6) * dt;
            let ready = match self.robot_yields {
                // A robot that once resisted the hand is taken only once it
                // has answered: come to the hand, and stopped there.
                Some(false) => waiting && active.tool_came_m > ANSWERED_M,
                _ => coming || waiting,
            };
            // A mistaken request is withdrawn before the tool is taken.
            if to_hand.norm() < REACH_M && ready && ask != Ask::Mistaken {
                self.then_do(Step::Guide { part });
                return finished;
            }
        }
        Acted { finished: false, ..finished }
    }

    /// Guiding the tool to above `part`: let go when the robot does not
    /// follow, wait for its push once the tool is placed.
    pub(super) fn guide(
        &mut self,
        t: f64,
        part: usize,
        arrived: bool,
        active: &mut Active,
        robot: &RobotView,
    ) -> Acted {
        let target = active.path.expect("a guide has a path").to;
        if arrived {
            // Watch the tool, not the hand: nudge it the last bit.
            self.nudge(active, target, robot);
        }
        let force = self.grip_force(t, active, robot, arrived);
        let placed = (robot.tool - target).norm() < PLACED_M && robot.tool_velocity.norm() < TOOL_AT_REST_MPS;
        // The robot pushes on its own (it took the hand's stillness for a
        // release): the tool pulls down away from the still hand, which
        // lets go and watches.
        let pushing = arrived
            && robot.tool.z < self.hand.z - PULLED_DOWN_M
            && robot.tool_velocity.z < -ROBOT_BUSY_MPS
            && self.hand_velocity.norm() < TOOL_STILL_MPS;
        let finished = Acted::done(Intent::Help);
        if self.lets_go(t, active, robot, &force) {
            // The robot does not follow: let go and wait for it again.
            self.then_do(Step::AskHelp { part, ask: Ask::Firm });
            return finished;
        }
        if arrived && (placed || pushing) {
            self.then_do(Step::WaitPush { part });
            return finished;
        }
        Acted { intent: Intent::Help, finished: false, force }
    }

    /// Guiding an intruding tool out of the way, and letting go once it is at
    /// rest there; the interrupted step then resumes.
    pub(super) fn push_away(
        &mut self,
        t: f64,
        intent: Intent,
        arrived: bool,
        active: &mut Active,
        robot: &RobotView,
    ) -> Acted {
        let at_rest = robot.tool_velocity.norm() < TOOL_AT_REST_MPS;
        let force = self.grip_force(t, active, robot, false);
        if (arrived && at_rest) || self.lets_go(t, active, robot, &force) {
            return Acted::done(intent);
        }
        Acted { force, ..Acted::going(intent) }
    }

    /// True when the hand gives up holding the tool: the robot does not
    /// follow (the hand has left it behind), or it resists a hard pull for
    /// a while after the grab began. A robot that resisted is remembered:
    /// the human no longer takes it while it merely stands still.
    fn lets_go(&mut self, t: f64, active: &mut Active, robot: &RobotView, force: &Vector3<f64>) -> bool {
        let settled_grip = t - active.since > LET_GO_AFTER_S;
        if t - active.since > GRAB_PULL_S && force.norm() > HARD_PULL_N {
            active.resisted_since.get_or_insert(t);
        } else {
            active.resisted_since = None;
        }
        let resisted = active.resisted_since.is_some_and(|since| t - since > LET_GO_AFTER_S);
        if resisted {
            self.robot_yields = Some(false);
        }
        resisted || ((self.hand - robot.tool).norm() > LAGGING_M && settled_grip)
    }

    /// Moves the hand's correction toward putting the tool at `target`,
    /// slowly, and never far from the path's end (or hand and robot chase
    /// each other).
    pub(super) fn nudge(&mut self, active: &mut Active, target: Point3<f64>, robot: &RobotView) {
        let offset = active.offset + (target - robot.tool) * NUDGE_GAIN;
        active.offset = offset * (NUDGE_MAX_M / offset.norm().max(NUDGE_MAX_M));
        self.hand = target + active.offset;
    }

    /// Waiting for the robot's push on `part`; pressing it down by hand
    /// when the robot does nothing.
    pub(super) fn wait_push(
        &mut self,
        t: f64,
        part: usize,
        active: &mut Active,
        robot: &RobotView,
        parts: &[PartState],
    ) -> Acted {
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
    pub(super) fn press_down(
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
        let force = self.grip_force(t, active, robot, arrived && !pressing);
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
    /// While `precise` (placing the tool the last bit) the arm stiffens, with
    /// its damping scaled to keep the same damping ratio.
    pub(super) fn grip_force(&self, t: f64, active: &Active, robot: &RobotView, precise: bool) -> Vector3<f64> {
        let (stiffness, damping) = if precise {
            let k = self.params.precision_stiffness_n_m;
            (k, self.params.grip_damping_ns_m * (k / self.params.grip_stiffness_n_m).sqrt())
        } else {
            (self.params.grip_stiffness_n_m, self.params.grip_damping_ns_m)
        };
        let mut force = (self.hand - robot.tool) * stiffness + (self.hand_velocity - robot.tool_velocity) * damping;
        if active.grabbed_at.is_some_and(|at| t - at < GRAB_PULL_S) {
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
