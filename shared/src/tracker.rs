//! One intention tree tracked over a wrist trajectory: wrist motion, the
//! behaviour model and the HIT filter put together.
//!
//! Data flow: [`Observation`] (time, wrist, end-effector) → [`Tracker`] →
//! marginal posteriors. This is what `tandem track` runs, row by row.
//!
//! Convention: row 0 of a trajectory is the prior; each later observation is
//! one step (`T_p` = one sample) from the previous one. A dynamic goal
//! (`"end_effector"`) is the end-effector position of the *newer* sample,
//! `x^r_{t+1}`: Eq. 4 conditions the wrist at `t+1` on the robot state at
//! `t+1`, and that is the latest robot state when the step is computed.

use nalgebra::Point3;

use crate::behavior::{self, BehaviorParams};
use crate::filter::HitFilter;
use crate::motion::{MotionError, MotionStep, WristMotion};
use crate::tree::{Goal, IntentionTree};

/// One sample of the observable human and robot state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    /// Sample time (s).
    pub t: f64,
    /// Fused right-wrist position (m, robot base frame).
    pub wrist: Point3<f64>,
    /// End-effector position (m, robot base frame), when known.
    pub end_effector: Option<Point3<f64>>,
}

/// An observation the tracker cannot use.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackError {
    #[error(transparent)]
    Motion(#[from] MotionError),
    #[error("the tree has an \"end_effector\" goal but this sample has no end-effector position")]
    MissingEndEffector,
    #[error("the end-effector position is not finite")]
    EndEffectorNotFinite,
}

/// Checks that a sample carries what the tree's goals need.
pub fn check_end_effector(tree: &IntentionTree, end_effector: Option<Point3<f64>>) -> Result<(), TrackError> {
    if !tree.needs_end_effector() {
        return Ok(());
    }
    match end_effector {
        None => Err(TrackError::MissingEndEffector),
        Some(p) if !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite()) => Err(TrackError::EndEffectorNotFinite),
        Some(_) => Ok(()),
    }
}

/// Steps the filter of one tree with the behaviour model. The caller has
/// checked the end-effector with [`check_end_effector`]; a missing one here
/// falls back to the wrist (an uninformative dynamic goal), never a panic.
pub fn step_filter(
    filter: &mut HitFilter,
    params: &BehaviorParams,
    motion: &MotionStep,
    end_effector: Option<Point3<f64>>,
) {
    filter.step(|goal| {
        let goal = match goal {
            Goal::Fixed(p) => *p,
            Goal::EndEffector => end_effector.unwrap_or(motion.x_t),
        };
        behavior::log_likelihood(params, &motion.x_t, &motion.x_next, &goal, motion.v_t, motion.dt)
    });
}

/// A tree tracked over one trajectory.
#[derive(Debug, Clone)]
pub struct Tracker {
    filter: HitFilter,
    params: BehaviorParams,
    motion: WristMotion,
}

impl Tracker {
    pub fn new(tree: IntentionTree, params: BehaviorParams) -> Self {
        Tracker { filter: HitFilter::new(tree), motion: WristMotion::new(params.speed_window), params }
    }

    pub fn filter(&self) -> &HitFilter {
        &self.filter
    }

    /// Takes the next sample. The first one only primes the motion window
    /// (the posterior stays at the prior); each later one is a filter step.
    /// A rejected sample changes nothing.
    pub fn observe(&mut self, obs: &Observation) -> Result<(), TrackError> {
        check_end_effector(self.filter.tree(), obs.end_effector)?;
        if let Some(step) = self.motion.push(obs.t, obs.wrist)? {
            step_filter(&mut self.filter, &self.params, &step, obs.end_effector);
        }
        Ok(())
    }
}
