//! The tree lab's computation (the browser's `#/lab` page): one tree over
//! one trajectory, keeping every node's prediction, likelihood, conditional
//! and marginal posterior at every sample, so that the page can show any
//! sample at once. The page only draws.
//!
//! Its posteriors are `tandem track`'s, and [`LabRun::track_csv`] prints them
//! in `tandem track`'s format.

use crate::format::{SIGNIFICANT_DIGITS, significant, time};
use crate::hit::trajectory::{Needs, TrajectoryReader};
use crate::hit::tree::{IntentionTree, NodeId};
use crate::robot::controller::System;
use crate::robot::core::TRACKING_PERIOD_S;
use crate::robot::workcell::Workcell;
use crate::sim::trial::TrialSpec;
use crate::sim::world::World;
use crate::{BehaviorParams, Observation, Thresholds, Tracker};

/// What the filter held for one node after one sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NodeValues {
    /// `P̂(n | x_{1:t-1}, Pa(n))`, Eq. 6.
    pub prediction: f64,
    /// `L(n)`, Eq. 11 (the likelihood itself, not its log).
    pub likelihood: f64,
    /// `P(n | x_{1:t}, Pa(n))`, Eq. 7.
    pub conditional: f64,
    /// `P(n | x_{1:t})`, Eq. 8.
    pub marginal: f64,
}

/// A finished run.
#[derive(Debug, Clone)]
pub struct LabRun {
    pub tree: IntentionTree,
    /// The columns: every node but the root, depth-first pre-order.
    pub columns: Vec<NodeId>,
    pub times: Vec<f64>,
    /// Whether the filter stepped at each sample (the first only primes).
    pub stepped: Vec<bool>,
    /// `values[sample * columns.len() + column]`.
    values: Vec<NodeValues>,
}

impl LabRun {
    /// Runs `tree` over `samples`; an error names the sample.
    pub fn new(tree: IntentionTree, params: BehaviorParams, samples: &[Observation]) -> Result<LabRun, String> {
        let columns = tree.preorder().to_vec();
        let mut tracker = Tracker::new(tree.clone(), params);
        let mut values = Vec::with_capacity(samples.len() * columns.len());
        let mut times = Vec::with_capacity(samples.len());
        let mut stepped = Vec::with_capacity(samples.len());
        for (i, obs) in samples.iter().enumerate() {
            let step = tracker.observe(obs).map_err(|e| format!("sample {} (t = {}): {e}", i + 1, obs.t))?;
            let filter = tracker.filter();
            values.extend(columns.iter().map(|&id| NodeValues {
                prediction: filter.prediction(id),
                likelihood: libm::exp(filter.log_likelihood(id)),
                conditional: filter.conditional(id),
                marginal: filter.marginal(id),
            }));
            times.push(obs.t);
            stepped.push(step);
        }
        Ok(LabRun { tree, columns, times, stepped, values })
    }

    pub fn len(&self) -> usize {
        self.times.len()
    }

    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// Every column's values at `sample`.
    pub fn at(&self, sample: usize) -> &[NodeValues] {
        let n = self.columns.len();
        &self.values[sample * n..(sample + 1) * n]
    }

    /// Column `column`'s marginal posterior at every sample.
    pub fn marginals(&self, column: usize) -> impl Iterator<Item = f64> + '_ {
        self.values.iter().skip(column).step_by(self.columns.len()).map(|v| v.marginal)
    }

    /// The sample nearest to time `t`.
    pub fn sample_at(&self, t: f64) -> usize {
        let i = self.times.partition_point(|&s| s < t);
        match (i.checked_sub(1), self.times.get(i)) {
            (Some(before), Some(&after)) if t - self.times[before] < after - t => before,
            (Some(before), None) => before,
            _ => i,
        }
    }

    /// The posteriors exactly as `tandem track` prints them.
    pub fn track_csv(&self) -> String {
        let mut out = String::from("t");
        for &id in &self.columns {
            out.push(',');
            out.push_str(&self.tree.node(id).name);
        }
        out.push('\n');
        for (i, &t) in self.times.iter().enumerate() {
            out.push_str(&time(t));
            for v in self.at(i) {
                out.push(',');
                out.push_str(&significant(v.marginal, SIGNIFICANT_DIGITS));
            }
            out.push('\n');
        }
        out
    }
}

/// A trajectory in the `tandem track` CSV format; `name` is for errors.
pub fn parse_csv(name: &str, text: &str, tree: &IntentionTree) -> Result<Vec<Observation>, String> {
    let needs = Needs { end_effector: tree.needs_end_effector(), force: false };
    let reader = TrajectoryReader::new(name, text.as_bytes(), needs).map_err(|e| e.to_string())?;
    let mut samples = Vec::new();
    for row in reader {
        let row = row.map_err(|e| e.to_string())?;
        samples.push(Observation { t: row.t, wrist: row.wrist, end_effector: row.end_effector });
    }
    if samples.is_empty() {
        return Err(format!("{name}: no data rows after the header"));
    }
    Ok(samples)
}

/// A trajectory from the simulated human: the fused wrist and the tool at
/// 30 Hz over `seconds` of a HIT-ITVT trial with this `seed` (trials follow
/// one another, as on the live workcell).
pub fn synthesise(seed: u64, seconds: f64) -> Result<Vec<Observation>, String> {
    let cell = Workcell::default();
    let mut samples = Vec::with_capacity((seconds / TRACKING_PERIOD_S) as usize + 1);
    let (mut trial, mut offset, mut next_t) = (0, 0.0, 0.0);
    let mut world = new_world(&cell, seed, trial)?;
    while next_t <= seconds {
        world.step();
        if world.done() {
            // The next trial continues the clock.
            offset += world.t();
            trial += 1;
            world = new_world(&cell, seed, trial)?;
            continue;
        }
        let t = offset + world.t();
        if t + 1e-12 < next_t {
            continue;
        }
        if let (Some(wrist), Some(state)) = (world.fused_wrist(), world.state()) {
            samples.push(Observation { t, wrist, end_effector: Some(state.tool) });
        }
        next_t += TRACKING_PERIOD_S;
    }
    Ok(samples)
}

fn new_world(cell: &Workcell, seed: u64, index: u64) -> Result<World, String> {
    let spec = TrialSpec { system: System::HitItvt, seed, index, record: false };
    World::new(cell, &Thresholds::default(), &spec).map_err(|e| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn it_tree() -> IntentionTree {
        IntentionTree::from_json(include_str!("../../../examples/it_tree.json")).unwrap()
    }

    #[test]
    fn the_lab_computes_what_the_tracker_computes() {
        let tree = it_tree();
        let samples = synthesise(3, 20.0).unwrap();
        assert!(samples.len() > 500, "20 s at 30 Hz, less lost tracks: {}", samples.len());
        let run = LabRun::new(tree.clone(), BehaviorParams::default(), &samples).unwrap();
        let mut tracker = Tracker::new(tree, BehaviorParams::default());
        for (i, obs) in samples.iter().enumerate() {
            tracker.observe(obs).unwrap();
            for (c, &id) in run.columns.iter().enumerate() {
                assert_eq!(run.at(i)[c].marginal, tracker.filter().marginal(id));
                assert_eq!(run.at(i)[c].conditional, tracker.filter().conditional(id));
            }
        }
        assert!(!run.stepped[0] && run.stepped[1..].iter().all(|&s| s));
    }

    #[test]
    fn its_csv_is_in_the_track_format_and_parses_back() {
        let tree = it_tree();
        let csv = "t,wrist_x,wrist_y,wrist_z,ee_x,ee_y,ee_z\n0,0.3,0,0.2,0.3,0.1,0.3\n0.0333,0.31,0,0.2,0.3,0.1,0.3\n";
        let samples = parse_csv("traj.csv", csv, &tree).unwrap();
        let run = LabRun::new(tree, BehaviorParams::default(), &samples).unwrap();
        let text = run.track_csv();
        let mut lines = text.lines();
        assert_eq!(lines.next().unwrap(), "t,coexistence,0,1,2,3,prep,cooperation,failure_recovery");
        let second: Vec<&str> = lines.nth(1).unwrap().split(',').collect();
        assert_eq!(second[0], "0.0333");
        let p: f64 = second[1].parse().unwrap();
        assert!((p - run.at(1)[0].marginal).abs() < 1e-11);
    }

    #[test]
    fn bad_trajectories_are_refused_with_their_line() {
        let tree = it_tree();
        let e = parse_csv("traj.csv", "t,wrist_x,wrist_y,wrist_z\n0,0,0,0\n", &tree).unwrap_err();
        assert!(e.contains("missing column 'ee_x'"), "{e}");
        let e = parse_csv("up.csv", "t,wrist_x,wrist_y,wrist_z,ee_x,ee_y,ee_z\n0,x,0,0,0,0,0\n", &tree).unwrap_err();
        assert_eq!(e, "up.csv:2: column 'wrist_x': 'x' is not a number");
    }

    #[test]
    fn the_nearest_sample_is_found_by_time() {
        let tree = it_tree();
        let samples = synthesise(1, 2.0).unwrap();
        let run = LabRun::new(tree, BehaviorParams::default(), &samples).unwrap();
        assert_eq!(run.sample_at(-1.0), 0);
        assert_eq!(run.sample_at(1e9), run.len() - 1);
        let middle = run.len() / 2;
        assert_eq!(run.sample_at(run.times[middle] + 1e-4), middle);
    }
}
