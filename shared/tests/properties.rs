//! Property tests of the HIT filter on random trees and trajectories.
//!
//! Invariants: inside every group the conditional posteriors sum to 1; the
//! marginals of a group sum to their parent's marginal; every number stays
//! finite and in [0, 1], for trees up to depth 6 and 500 leaves, far goals
//! and long runs included. A one-level tree is the single-layer filter of
//! Eq. 1-2.

use nalgebra::Point3;
use proptest::prelude::*;
use tandem_shared::hit::behavior::{self, BehaviorParams};
use tandem_shared::hit::tree::{Goal, IntentionTree, NodeSpec};
use tandem_shared::{HitFilter, Observation, Tracker};

/// A small deterministic generator (SplitMix64), so that one proptest seed
/// describes a whole tree of up to 500 leaves.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A random subtree with exactly `leaves` leaves and at most `depth` levels
/// below it. With `reach_depth` its first child goes all the way down, so
/// that the tree is as deep as asked; other branches may stop early, which
/// puts leaves at different depths. κ is anywhere in [0, 1], ends included.
fn random_subtree(rng: &mut Rng, leaves: usize, depth: usize, reach_depth: bool, counter: &mut usize) -> NodeSpec {
    *counter += 1;
    let name = format!("n{counter}");
    let stop_early = !reach_depth && leaves == 1 && rng.below(3) == 0;
    if depth == 0 || stop_early {
        let goal = if rng.below(10) == 0 {
            Goal::EndEffector
        } else {
            Goal::Fixed(Point3::new(rng.unit() * 6.0 - 3.0, rng.unit() * 6.0 - 3.0, rng.unit() * 2.0))
        };
        return NodeSpec::leaf(name, goal);
    }
    let groups = if depth == 1 { leaves } else { 1 + rng.below(leaves.min(8)) };
    // Split `leaves` into `groups` positive parts.
    let mut parts = vec![1; groups];
    for _ in groups..leaves {
        parts[rng.below(groups)] += 1;
    }
    let kappa = match rng.below(10) {
        0 => 0.0,
        1 => 1.0,
        _ => rng.unit(),
    };
    let children = parts
        .iter()
        .enumerate()
        .map(|(i, &n)| random_subtree(rng, n, depth - 1, reach_depth && i == 0, counter))
        .collect();
    NodeSpec::group(name, children).with_kappa(kappa)
}

/// Trees of depth 1..=6 and 1..=500 leaves.
fn random_tree() -> impl Strategy<Value = IntentionTree> {
    (1usize..=6, 1usize..=500, any::<u64>()).prop_map(|(depth, leaves, seed)| {
        let spec = random_subtree(&mut Rng(seed), leaves, depth, true, &mut 0);
        let tree = IntentionTree::from_spec(&spec).expect("generated trees are valid");
        assert_eq!(tree.leaves().count(), leaves);
        assert_eq!(tree.nodes().iter().map(|n| n.depth).max(), Some(depth));
        tree
    })
}

/// Random wrist and end-effector samples: small steps mostly, with the odd
/// jump far away (tens of metres) to push likelihoods towards underflow.
fn trajectory() -> impl Strategy<Value = Vec<(f64, [f64; 3], [f64; 3])>> {
    let step = (
        0.001..0.2f64,
        prop_oneof![
            8 => prop::array::uniform3(-0.05..0.05f64),
            1 => prop::array::uniform3(-50.0..50.0f64),
        ],
        prop::array::uniform3(-1.0..1.0f64),
    );
    prop::collection::vec(step, 1..60)
}

fn run(tree: IntentionTree, steps: &[(f64, [f64; 3], [f64; 3])]) -> Vec<Tracker> {
    let mut tracker = Tracker::new(tree, BehaviorParams::default());
    let mut states = Vec::with_capacity(steps.len());
    let (mut t, mut x) = (0.0, Point3::new(0.5, 0.0, 0.1));
    for &(dt, dx, ee) in steps {
        t += dt;
        x += nalgebra::Vector3::from(dx);
        let obs = Observation { t, wrist: x, end_effector: Some(Point3::from(ee)) };
        tracker.observe(&obs).expect("valid samples");
        states.push(tracker.clone());
    }
    states
}

fn check_invariants(filter: &HitFilter) -> Result<(), TestCaseError> {
    let tree = filter.tree();
    for node in tree.nodes() {
        if node.is_leaf() {
            continue;
        }
        let mut conditional_sum = 0.0;
        let mut marginal_sum = 0.0;
        for c in node.child_ids() {
            let (p, m) = (filter.conditional(c), filter.marginal(c));
            prop_assert!(p.is_finite() && (0.0..=1.0 + 1e-12).contains(&p), "conditional {p} at {}", tree.node(c).name);
            prop_assert!(m.is_finite() && (0.0..=1.0 + 1e-12).contains(&m), "marginal {m}");
            prop_assert!(filter.log_likelihood(c).is_finite() || filter.log_likelihood(c) == f64::NEG_INFINITY);
            conditional_sum += p;
            marginal_sum += m;
        }
        prop_assert!((conditional_sum - 1.0).abs() < 1e-9, "group {} sums to {conditional_sum}", node.name);
        let parent_mass = filter.marginal(tree.find(&node.name).unwrap());
        prop_assert!((marginal_sum - parent_mass).abs() < 1e-9, "group {} marginals", node.name);
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn posteriors_sum_to_one_in_every_group_and_stay_finite(tree in random_tree(), steps in trajectory()) {
        for state in run(tree, &steps) {
            check_invariants(state.filter())?;
        }
    }

    #[test]
    fn one_level_tree_is_the_single_layer_filter(
        goals in prop::collection::vec(prop::array::uniform3(-2.0..2.0f64), 2..8),
        kappa in 0.0..=1.0f64,
        steps in trajectory(),
    ) {
        let spec = NodeSpec::group(
            "root",
            goals.iter().enumerate().map(|(i, g)| NodeSpec::leaf(format!("g{i}"), Goal::Fixed(Point3::from(*g)))).collect(),
        ).with_kappa(kappa);
        let tree = IntentionTree::from_spec(&spec).unwrap();
        let ids: Vec<_> = (0..goals.len()).map(|i| tree.find(&format!("g{i}")).unwrap()).collect();
        let states = run(tree, &steps);

        // Eq. 1-2 written out directly: dense transition matrix, posterior
        // normalised by its sum, in log space with a plain max shift.
        let m = goals.len();
        let params = BehaviorParams::default();
        let mut posterior = vec![1.0 / m as f64; m];
        let mut motion = tandem_shared::hit::motion::WristMotion::new(params.speed_window);
        let (mut t, mut x) = (0.0, Point3::new(0.5, 0.0, 0.1));
        for (k, &(dt, dx, _)) in steps.iter().enumerate() {
            t += dt;
            x += nalgebra::Vector3::from(dx);
            if let Some(step) = motion.push(t, x).unwrap() {
                let transition = |to: usize, from: usize| if to == from { kappa } else { (1.0 - kappa) / (m - 1) as f64 };
                let predicted: Vec<f64> = (0..m).map(|j| (0..m).map(|i| transition(j, i) * posterior[i]).sum()).collect();
                let log_lik: Vec<f64> = goals.iter().map(|g| {
                    behavior::log_likelihood(&params, &step.x_t, &step.x_next, &Point3::from(*g), step.v_t, step.dt)
                }).collect();
                let shift = (0..m).filter(|&j| predicted[j] > 0.0).map(|j| log_lik[j]).fold(f64::NEG_INFINITY, f64::max);
                let unnorm: Vec<f64> = (0..m).map(|j| if predicted[j] > 0.0 { predicted[j] * (log_lik[j] - shift).exp() } else { 0.0 }).collect();
                let z: f64 = unnorm.iter().sum();
                posterior = unnorm.iter().map(|u| u / z).collect();
            }
            for (j, &id) in ids.iter().enumerate() {
                let hit = states[k].filter().marginal(id);
                prop_assert!((hit - posterior[j]).abs() < 1e-9, "step {k} goal {j}: HIT {hit} vs Eq. 1-2 {}", posterior[j]);
            }
        }
    }

    #[test]
    fn leaf_carry_over_preserves_leaf_mass(tree in random_tree(), steps in trajectory()) {
        let states = run(tree.clone(), &steps);
        let source = states.last().unwrap().filter();
        let mut target = HitFilter::new(tree);
        target.set_leaf_marginals(|name| source.marginal(source.tree().find(name).unwrap()));
        for leaf in source.tree().leaves() {
            prop_assert!((target.marginal(leaf) - source.marginal(leaf)).abs() < 1e-9);
        }
        check_invariants(&target)?;
    }
}

#[test]
fn densities_that_underflow_over_a_long_run_never_reach_zero_over_zero() {
    // The wrist leaps 200 m between samples, so for both goals the density
    // of every sample is below f64's smallest positive number.
    let spec = NodeSpec::group(
        "root",
        vec![
            NodeSpec::leaf("left", Goal::Fixed(Point3::new(-1.0, 0.0, 0.0))),
            NodeSpec::leaf("right", Goal::Fixed(Point3::new(1.2, 0.0, 0.0))),
        ],
    );
    let wrist = |k: usize| Point3::new(if k.is_multiple_of(2) { 100.0 } else { -100.0 }, 0.0, 0.0);
    let params = BehaviorParams::default();
    let ll = behavior::log_likelihood(&params, &wrist(1), &wrist(2), &Point3::new(1.2, 0.0, 0.0), 6000.0, 1.0 / 30.0);
    assert_eq!(ll.exp(), 0.0, "the test needs densities that underflow (ln p = {ll})");

    let mut tracker = Tracker::new(IntentionTree::from_spec(&spec).unwrap(), params);
    for k in 0..108_000 {
        let obs = Observation { t: k as f64 / 30.0, wrist: wrist(k), end_effector: None };
        tracker.observe(&obs).unwrap();
    }
    let f = tracker.filter();
    let (left, right) = (f.marginal(f.tree().find("left").unwrap()), f.marginal(f.tree().find("right").unwrap()));
    assert!(left.is_finite() && right.is_finite(), "{left} {right}");
    assert!((left + right - 1.0).abs() < 1e-12);
}

mod workcell_files {
    //! Any numbers in a workcell file: `validate` refuses what the code
    //! cannot run, and what it accepts runs without a panic.

    use proptest::prelude::*;
    use tandem_shared::Thresholds;
    use tandem_shared::robot::controller::System;
    use tandem_shared::robot::workcell::Workcell;
    use tandem_shared::sim::trial::TrialSpec;
    use tandem_shared::sim::world::World;

    /// Numbers a hand-edited file might hold: NaN, infinities, huge, tiny,
    /// negative, zero, and ordinary ones.
    fn any_number() -> impl Strategy<Value = f64> {
        // Weighted toward ordinary values, so that many cells pass the
        // check and run.
        prop_oneof![
            1 => Just(f64::NAN),
            1 => Just(f64::INFINITY),
            1 => Just(f64::NEG_INFINITY),
            1 => Just(1e13),
            1 => Just(-1e13),
            1 => Just(0.0),
            1 => Just(1e-300),
            4 => -10.0..10.0f64,
            16 => 0.0..2.0f64,
        ]
    }

    /// Sets field `which` (of the many the cell has) to `value`.
    fn set(cell: &mut Workcell, which: usize, value: f64) {
        let r = &mut cell.robot;
        let h = &mut cell.human;
        let f = &mut cell.fusion;
        let c = &mut cell.camera[0];
        let fields: [&mut f64; 40] = [
            &mut r.base.position.x,
            &mut r.base.yaw_deg,
            &mut r.limit.speed_fraction,
            &mut r.admittance.mass_kg,
            &mut r.admittance.damping_ns_m,
            &mut r.admittance.dead_band_n,
            &mut r.admittance.max_speed_mps,
            &mut r.push.error_m,
            &mut r.push.tolerance_m,
            &mut r.push.complete_force_n,
            &mut r.push.contact_stiffness_n_m,
            &mut r.push.approach_height_m,
            &mut r.push.descend_speed_mps,
            &mut r.motion.home.z,
            &mut r.motion.servo_gain_per_s,
            &mut r.motion.max_speed_mps,
            &mut r.motion.repulsion_range_m,
            &mut r.motion.repulsion_gain,
            &mut r.motion.attraction_gain_per_s,
            &mut r.motion.attraction_max_speed_mps,
            &mut r.motion.attraction_standoff_m,
            &mut r.motion.smoothing_window_s,
            &mut r.motion.tcp_offset_m,
            &mut r.force_noise_n,
            &mut h.rest.y,
            &mut h.peak_speed_mps,
            &mut h.guide_speed_mps,
            &mut h.align_s[1],
            &mut h.pass_near_prob,
            &mut h.patience_s,
            &mut h.grip_stiffness_n_m,
            &mut h.max_force_n,
            &mut f.accel_noise_mps2,
            &mut f.gate_chi2,
            &mut f.lost_after_s,
            &mut c.position.z,
            &mut c.rate_hz,
            &mut c.latency_s,
            &mut c.noise_m.x,
            &mut cell.max_trial_s,
        ];
        let n = fields.len();
        *fields.into_iter().nth(which % n).unwrap() = value;
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

        #[test]
        fn a_validated_cell_runs_without_a_panic(
            changes in proptest::collection::vec((0usize..40, any_number()), 1..4),
        ) {
            let mut cell = Workcell::default();
            for (which, value) in changes {
                set(&mut cell, which, value);
            }
            if cell.validate().is_err() {
                return Ok(());
            }
            let spec = TrialSpec { system: System::HitItvt, seed: 1, index: 0, record: false };
            // A cell the arm cannot serve (a home out of reach) is an error
            // that says so, not a panic.
            let Ok(mut world) = World::new(&cell, &Thresholds::default(), &spec) else { return Ok(()) };
            // Two simulated seconds: every part of the loop runs.
            for _ in 0..1000 {
                world.step();
            }
        }
    }
}
