//! One intention tree tracked over a wrist trajectory: wrist motion, the
//! behaviour model and the HIT filter put together.
//!
//! Data flow: [`Observation`] (time, wrist, end-effector) → [`Tracker`] →
//! marginal posteriors. This is what `tandem track` runs, row by row.
//!
//! Conventions:
//! - Row 0 of a trajectory is the prior; each later observation advances the
//!   behaviour model one sample, and every `T_p` samples (`horizon_samples`,
//!   1 by default) the filter takes a step.
//! - *Chosen:* a dynamic goal (`"end_effector"`) is the end-effector position
//!   of the *newer* sample, `x^r_{t+1}`: Eq. 4 conditions the wrist at `t+1`
//!   on the robot state at `t+1`, and that is the latest robot state when the
//!   step is computed.
//! - *Chosen:* over a horizon `v_t` is the speed at its start, the last
//!   measurement the prediction is made from.

use nalgebra::Point3;

use crate::hit::behavior::{BehaviorParams, Prediction, log_density};
use crate::hit::filter::HitFilter;
use crate::hit::motion::{MotionError, MotionStep, WristMotion};
use crate::hit::tree::{Goal, IntentionTree};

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

/// The behaviour model and the filter of one tree: per leaf, the predictive
/// distribution over the current horizon and the log-likelihood of the
/// samples in it so far.
#[derive(Debug, Clone)]
pub struct TreeTracker {
    filter: HitFilter,
    params: BehaviorParams,
    /// By `NodeId`; only the leaves' entries are used.
    predictions: Vec<Prediction>,
    log_likelihoods: Vec<f64>,
    /// Samples into the current horizon (0: none yet).
    tau: usize,
    /// `v_t` at the horizon's start.
    v_start: f64,
}

impl TreeTracker {
    pub fn new(tree: IntentionTree, params: BehaviorParams) -> Self {
        let n = tree.len();
        let origin = Prediction::at_measurement(&params, &Point3::origin());
        TreeTracker {
            filter: HitFilter::new(tree),
            params,
            predictions: vec![origin; n],
            log_likelihoods: vec![0.0; n],
            tau: 0,
            v_start: 0.0,
        }
    }

    pub fn filter(&self) -> &HitFilter {
        &self.filter
    }

    pub fn filter_mut(&mut self) -> &mut HitFilter {
        &mut self.filter
    }

    /// Drops a horizon under way, e.g. after a pause or a switch of trees.
    pub fn restart_horizon(&mut self) {
        self.tau = 0;
    }

    /// Advances every leaf's prediction by one sample and adds that sample's
    /// log-density. Returns true when the horizon completed and the filter
    /// stepped. The caller has checked the end-effector with
    /// [`check_end_effector`]; a missing one here stands at the wrist, never
    /// a panic.
    pub fn advance(&mut self, motion: &MotionStep, end_effector: Option<Point3<f64>>) -> bool {
        if self.tau == 0 {
            let start = Prediction::at_measurement(&self.params, &motion.x_t);
            for &leaf in self.filter.leaves() {
                self.predictions[leaf.0] = start;
                self.log_likelihoods[leaf.0] = 0.0;
            }
            self.v_start = motion.v_t;
        }
        for &leaf in self.filter.leaves() {
            let goal = match self.filter.tree().node(leaf).goal {
                Some(Goal::Fixed(p)) => p,
                _ => end_effector.unwrap_or(motion.x_t),
            };
            let next = self.predictions[leaf.0].advance(&self.params, &goal, self.v_start, motion.dt);
            self.log_likelihoods[leaf.0] += log_density(&next, &motion.x_next);
            self.predictions[leaf.0] = next;
        }
        self.tau += 1;
        if self.tau < self.params.horizon_samples {
            return false;
        }
        self.tau = 0;
        let log_likelihoods = &self.log_likelihoods;
        self.filter.step(|leaf, _| log_likelihoods[leaf.0]);
        true
    }
}

/// A tree tracked over one trajectory.
#[derive(Debug, Clone)]
pub struct Tracker {
    tree: TreeTracker,
    motion: WristMotion,
}

impl Tracker {
    pub fn new(tree: IntentionTree, params: BehaviorParams) -> Self {
        Tracker { tree: TreeTracker::new(tree, params), motion: WristMotion::new(params.speed_window) }
    }

    pub fn filter(&self) -> &HitFilter {
        self.tree.filter()
    }

    /// Takes the next sample. The first one only primes the motion window
    /// (the posterior stays at the prior); each later one advances the
    /// behaviour model, and completes a filter step every `T_p` samples.
    /// Returns whether the filter stepped. A rejected sample changes nothing.
    pub fn observe(&mut self, obs: &Observation) -> Result<bool, TrackError> {
        check_end_effector(self.filter().tree(), obs.end_effector)?;
        Ok(match self.motion.push(obs.t, obs.wrist)? {
            Some(step) => self.tree.advance(&step, obs.end_effector),
            None => false,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hit::behavior::log_likelihood;
    use crate::hit::tree::NodeSpec;

    fn two_goals() -> IntentionTree {
        IntentionTree::from_spec(&NodeSpec::group(
            "r",
            vec![
                NodeSpec::leaf("a", Goal::Fixed(Point3::new(0.5, 0.0, 0.0))),
                NodeSpec::leaf("robot", Goal::EndEffector),
            ],
        ))
        .unwrap()
    }

    fn obs(k: usize) -> Observation {
        let s = k as f64;
        Observation {
            t: s / 30.0,
            wrist: Point3::new(0.01 * s, 0.002 * s * s, 0.1),
            end_effector: Some(Point3::new(0.3, 0.1 * s.sin(), 0.3)),
        }
    }

    #[test]
    fn one_sample_horizon_is_the_one_step_model() {
        let params = BehaviorParams::default();
        let mut tracker = Tracker::new(two_goals(), params);
        let mut motion = WristMotion::new(5);
        let mut expected = HitFilter::new(two_goals());
        for k in 0..40 {
            let o = obs(k);
            tracker.observe(&o).unwrap();
            if let Some(step) = motion.push(o.t, o.wrist).unwrap() {
                expected.step(|_, goal| {
                    let g = match goal {
                        Goal::Fixed(p) => *p,
                        Goal::EndEffector => o.end_effector.unwrap(),
                    };
                    log_likelihood(&params, &step.x_t, &step.x_next, &g, step.v_t, step.dt)
                });
            }
            assert_eq!(tracker.filter().marginals(), expected.marginals(), "bit for bit at sample {k}");
        }
    }

    #[test]
    fn longer_horizon_steps_every_tp_samples_with_the_product_of_likelihoods() {
        let params = BehaviorParams { horizon_samples: 3, ..BehaviorParams::default() };
        let mut tracker = Tracker::new(two_goals(), params);
        let mut stepped = Vec::new();
        for k in 0..10 {
            stepped.push(tracker.observe(&obs(k)).unwrap());
        }
        // Sample 0 primes; samples 1..=3 are the first horizon, and so on.
        assert_eq!(stepped, [false, false, false, true, false, false, true, false, false, true]);

        // The first step's leaf likelihood is the sum of three log-densities
        // of the iterated prediction from sample 0, with v_t of sample 0.
        let a = tracker.filter().tree().find("a").unwrap();
        let goal = Point3::new(0.5, 0.0, 0.0);
        let mut prediction = Prediction::at_measurement(&params, &obs(0).wrist);
        let mut expected = 0.0;
        for k in 1..=3 {
            prediction = prediction.advance(&params, &goal, 0.0, 1.0 / 30.0);
            expected += log_density(&prediction, &obs(k).wrist);
        }
        let mut fresh = Tracker::new(two_goals(), params);
        for k in 0..=3 {
            fresh.observe(&obs(k)).unwrap();
        }
        assert!((fresh.filter().log_likelihood(a) - expected).abs() < 1e-12);
    }

    #[test]
    fn a_rejected_sample_changes_nothing() {
        let mut tracker = Tracker::new(two_goals(), BehaviorParams::default());
        tracker.observe(&obs(0)).unwrap();
        tracker.observe(&obs(1)).unwrap();
        let before = tracker.filter().marginals().to_vec();
        let no_ee = Observation { end_effector: None, ..obs(2) };
        assert_eq!(tracker.observe(&no_ee).unwrap_err(), TrackError::MissingEndEffector);
        assert!(tracker.observe(&obs(1)).is_err(), "time going backwards");
        assert_eq!(tracker.filter().marginals(), &before[..]);
        assert!(tracker.observe(&obs(2)).unwrap());
    }
}
