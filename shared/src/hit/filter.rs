//! The Hierarchical Intention Tracking filter (paper Sec. III-C, Algorithm 1).
//!
//! Data flow: leaf log-likelihoods (from [`crate::hit::behavior`]) →
//! [`HitFilter::step`] → the marginal posterior of every node.
//!
//! One step, for every internal node and its group of children:
//!
//! 1. **Conditional prediction** (Eq. 6 with the transition model of Eq. 9):
//!    `P̂(c | pa) = κ P(c | pa) + (1 - κ)/(m - 1) (1 - P(c | pa))`, and 1 for a
//!    group of one (`m = 1`). Transitions never cross parents (Eq. 9, third case).
//! 2. **Leaf likelihoods** from the behaviour model (Eq. 13-15, 17).
//! 3. **Upward measurement propagation** (Eq. 11), leaves to root:
//!    `L(pa) = Σ_c L(c) P̂(c | pa)`.
//! 4. **Conditional posterior** (Eq. 7): `P(c | pa) = L(c) P̂(c | pa) / L(pa)`.
//!    The normaliser of Eq. 7 *is* the sum of Eq. 11, so steps 3 and 4 are
//!    one pass.
//! 5. **Downward posterior propagation** (Eq. 8), root to leaves:
//!    `P(c) = P(c | pa) P(pa)`.
//!
//! Likelihoods are kept as natural logarithms and summed with a max shift,
//! so far goals or long runs never reach 0/0. The state between steps is the
//! conditional posterior of every node, which is normalised inside every
//! group and so cannot drift.
//!
//! The arrays are indexed by [`NodeId`], the tree's breadth-first order:
//! a reverse sweep visits children before parents (upward), a forward sweep
//! parents before children (downward).

use crate::hit::tree::{Goal, IntentionTree, NodeId};

/// The filter's state and the intermediate values of its last step.
///
/// The intermediate values (prediction, likelihood, conditional posterior)
/// are kept so that a debugger, such as the UI's tree lab, can show the
/// upward and downward propagation at work.
#[derive(Debug, Clone)]
pub struct HitFilter {
    tree: IntentionTree,
    /// `P(n | Pa(n))` after the last step; 1 for the root.
    conditional: Vec<f64>,
    /// `P̂(n | Pa(n))` of the last step (Eq. 6); 1 for the root.
    prediction: Vec<f64>,
    /// `ln L(n)` of the last step: leaves from the model, others by Eq. 11.
    log_likelihood: Vec<f64>,
    /// `P(n)` after the last step (Eq. 8); 1 for the root.
    marginal: Vec<f64>,
    /// Leaf ids, so the leaf pass does not scan internal nodes.
    leaves: Vec<NodeId>,
}

impl HitFilter {
    /// A filter at the prior: uniform inside every group of siblings
    /// (Algorithm 1, line 1).
    pub fn new(tree: IntentionTree) -> Self {
        let n = tree.len();
        let leaves = tree.leaves().collect();
        let mut filter = HitFilter {
            tree,
            conditional: vec![1.0; n],
            prediction: vec![1.0; n],
            log_likelihood: vec![0.0; n],
            marginal: vec![1.0; n],
            leaves,
        };
        filter.reset();
        filter
    }

    /// Back to the prior.
    pub fn reset(&mut self) {
        for node in self.tree.nodes() {
            let m = node.children.len() as f64;
            for child in node.children.clone() {
                self.conditional[child] = 1.0 / m;
            }
        }
        self.prediction.copy_from_slice(&self.conditional);
        self.log_likelihood.fill(0.0);
        self.propagate_down();
    }

    pub fn tree(&self) -> &IntentionTree {
        &self.tree
    }

    /// The leaves, in breadth-first order.
    pub fn leaves(&self) -> &[NodeId] {
        &self.leaves
    }

    /// One tracking step. `leaf_log_likelihood(leaf, goal)` gives
    /// `ln p(x_{t+1:t+T_p} | x_{1:t}, g)` for a leaf; it is called once per leaf.
    pub fn step(&mut self, mut leaf_log_likelihood: impl FnMut(NodeId, &Goal) -> f64) {
        self.predict();
        for &leaf in &self.leaves {
            let goal = self.tree.node(leaf).goal.as_ref().expect("leaves have goals");
            self.log_likelihood[leaf.0] = leaf_log_likelihood(leaf, goal);
        }
        self.propagate_up();
        self.propagate_down();
    }

    /// Eq. 6 with Eq. 9, for every group.
    fn predict(&mut self) {
        for node in self.tree.nodes() {
            let group = node.children.clone();
            let m = group.len();
            if m == 0 {
                continue;
            }
            if m == 1 {
                self.prediction[group.start] = 1.0;
                continue;
            }
            let stay = node.kappa;
            let switch = (1.0 - node.kappa) / (m - 1) as f64;
            for c in group {
                let p = self.conditional[c];
                self.prediction[c] = stay * p + switch * (1.0 - p);
            }
        }
    }

    /// Eq. 11 and Eq. 7 together, from the deepest groups up.
    fn propagate_up(&mut self) {
        for parent in (0..self.tree.len()).rev() {
            let group = self.tree.nodes()[parent].children.clone();
            if group.is_empty() {
                continue;
            }
            // The max over children that can still be predicted: its term is
            // pred * exp(0), so the sum below is > 0 and the division is safe.
            let shift = group
                .clone()
                .filter(|&c| self.prediction[c] > 0.0)
                .map(|c| self.log_likelihood[c])
                .fold(f64::NEG_INFINITY, f64::max);
            if !shift.is_finite() {
                // No child carries any information (all likelihoods -inf):
                // the update keeps the prediction.
                for c in group {
                    self.conditional[c] = self.prediction[c];
                }
                self.log_likelihood[parent] = shift;
                continue;
            }
            let mut sum = 0.0;
            for c in group.clone() {
                // A child that cannot be predicted has weight 0, however
                // likely: its exp() may overflow, and 0 · inf is NaN.
                let pred = self.prediction[c];
                let weight = if pred > 0.0 { pred * libm::exp(self.log_likelihood[c] - shift) } else { 0.0 };
                self.conditional[c] = weight;
                sum += weight;
            }
            for c in group {
                self.conditional[c] /= sum;
            }
            self.log_likelihood[parent] = shift + libm::log(sum);
        }
    }

    /// Eq. 8, from the root down.
    fn propagate_down(&mut self) {
        self.marginal[0] = 1.0;
        for parent in 0..self.tree.len() {
            let mass = self.marginal[parent];
            for c in self.tree.nodes()[parent].children.clone() {
                self.marginal[c] = self.conditional[c] * mass;
            }
        }
    }

    /// `P(n | x_{1:t})`, the marginal posterior (Eq. 8).
    pub fn marginal(&self, id: NodeId) -> f64 {
        self.marginal[id.0]
    }

    /// Every node's marginal posterior, by [`NodeId`].
    pub fn marginals(&self) -> &[f64] {
        &self.marginal
    }

    /// `P(n | x_{1:t}, Pa(n))`, the conditional posterior (Eq. 7).
    pub fn conditional(&self, id: NodeId) -> f64 {
        self.conditional[id.0]
    }

    /// `P̂(n | x_{1:t-1}, Pa(n))` of the last step, the conditional prediction (Eq. 6).
    pub fn prediction(&self, id: NodeId) -> f64 {
        self.prediction[id.0]
    }

    /// `ln L(n)` of the last step: the measurement likelihood (Eq. 11).
    pub fn log_likelihood(&self, id: NodeId) -> f64 {
        self.log_likelihood[id.0]
    }

    /// Replaces the posterior with one given by leaf marginals, e.g. when the
    /// ITVT flow switches trees. Each parent's mass is the sum of its leaves;
    /// a group with no mass gets a uniform conditional. `leaf_mass` returns the
    /// mass for a leaf (by name); the masses are renormalised to sum to 1, and
    /// if they sum to 0 the filter returns to its prior.
    pub fn set_leaf_marginals(&mut self, mut leaf_mass: impl FnMut(&str) -> f64) {
        let mut mass = vec![0.0; self.tree.len()];
        for &leaf in &self.leaves {
            let m = leaf_mass(&self.tree.node(leaf).name);
            mass[leaf.0] = if m.is_finite() && m > 0.0 { m } else { 0.0 };
        }
        for id in (1..self.tree.len()).rev() {
            let parent = self.tree.nodes()[id].parent.expect("only the root has no parent");
            mass[parent.0] += mass[id];
        }
        if mass[0] <= 0.0 {
            self.reset();
            return;
        }
        for (parent, node) in self.tree.nodes().iter().enumerate() {
            let m = node.children.len() as f64;
            for c in node.children.clone() {
                self.conditional[c] = if mass[parent] > 0.0 { mass[c] / mass[parent] } else { 1.0 / m };
            }
        }
        self.propagate_down();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hit::tree::NodeSpec;
    use nalgebra::Point3;

    fn leaf(name: &str, x: f64) -> NodeSpec {
        NodeSpec::leaf(name, Goal::Fixed(Point3::new(x, 0.0, 0.0)))
    }

    fn goal_x(goal: &Goal) -> f64 {
        match goal {
            Goal::Fixed(p) => p.x,
            Goal::EndEffector => unreachable!(),
        }
    }

    #[test]
    fn prior_is_uniform_inside_every_group() {
        let tree = IntentionTree::from_spec(&NodeSpec::group(
            "r",
            vec![NodeSpec::group("a", vec![leaf("a1", 0.0), leaf("a2", 1.0), leaf("a3", 2.0)]), leaf("b", 3.0)],
        ))
        .unwrap();
        let f = HitFilter::new(tree);
        let t = f.tree();
        assert_eq!(f.conditional(t.find("a").unwrap()), 0.5);
        assert!((f.conditional(t.find("a2").unwrap()) - 1.0 / 3.0).abs() < 1e-15);
        assert!((f.marginal(t.find("a2").unwrap()) - 1.0 / 6.0).abs() < 1e-15);
        assert_eq!(f.marginal(t.find("b").unwrap()), 0.5);
    }

    /// A two-leaf case worked by hand: κ = 0.9, prior (0.5, 0.5),
    /// likelihoods L = (0.2, 0.6).
    ///
    /// Prediction: 0.9·0.5 + 0.1·0.5 = 0.5 each. Posterior ∝ (0.1, 0.3), so
    /// (0.25, 0.75). Second step with the same likelihoods: prediction
    /// (0.9·0.25 + 0.1·0.75, 0.9·0.75 + 0.1·0.25) = (0.3, 0.7); posterior
    /// ∝ (0.06, 0.42) = (1/8, 7/8).
    #[test]
    fn two_leaf_case_by_hand() {
        let tree =
            IntentionTree::from_spec(&NodeSpec::group("r", vec![leaf("a", 0.0), leaf("b", 1.0)]).with_kappa(0.9))
                .unwrap();
        let mut f = HitFilter::new(tree);
        let likelihood = |g: &Goal| if goal_x(g) == 0.0 { 0.2_f64.ln() } else { 0.6_f64.ln() };
        let (a, b) = (f.tree().find("a").unwrap(), f.tree().find("b").unwrap());
        f.step(|_, g| likelihood(g));
        assert!((f.prediction(a) - 0.5).abs() < 1e-15);
        assert!((f.marginal(a) - 0.25).abs() < 1e-15);
        assert!((f.marginal(b) - 0.75).abs() < 1e-15);
        // ln L(root) = ln(0.2·0.5 + 0.6·0.5) = ln 0.4 (Eq. 11).
        assert!((f.log_likelihood(NodeId::ROOT) - 0.4_f64.ln()).abs() < 1e-15);
        f.step(|_, g| likelihood(g));
        assert!((f.prediction(a) - 0.3).abs() < 1e-15);
        assert!((f.marginal(a) - 0.125).abs() < 1e-15);
        assert!((f.marginal(b) - 0.875).abs() < 1e-15);
    }

    /// Upward propagation weights by the *prediction*, and the downward pass
    /// multiplies the conditionals: checked on a two-level tree by hand.
    #[test]
    fn two_level_propagation_by_hand() {
        // r (κ=0.8) → {A (κ=0.6) → {a1, a2}, b}
        let tree = IntentionTree::from_spec(
            &NodeSpec::group(
                "r",
                vec![NodeSpec::group("A", vec![leaf("a1", 0.0), leaf("a2", 1.0)]).with_kappa(0.6), leaf("b", 2.0)],
            )
            .with_kappa(0.8),
        )
        .unwrap();
        let mut f = HitFilter::new(tree);
        let lik = [0.1_f64, 0.5, 0.3];
        f.step(|_, g| lik[goal_x(g) as usize].ln());
        let t = f.tree();
        let id = |n| t.find(n).unwrap();
        // Predictions from a uniform prior are uniform: 0.5 in each group.
        // L(A) = 0.5·0.1 + 0.5·0.5 = 0.3 ; P(a1|A) = 0.05/0.3 = 1/6.
        assert!((f.log_likelihood(id("A")) - 0.3_f64.ln()).abs() < 1e-14);
        assert!((f.conditional(id("a1")) - 1.0 / 6.0).abs() < 1e-14);
        // L(r) = 0.5·0.3 + 0.5·0.3: P(A) = 0.5, P(b) = 0.5.
        assert!((f.marginal(id("A")) - 0.5).abs() < 1e-14);
        assert!((f.marginal(id("a2")) - 0.5 * 5.0 / 6.0).abs() < 1e-14);
    }

    #[test]
    fn a_group_of_one_keeps_its_intention() {
        let tree = IntentionTree::from_spec(&NodeSpec::group(
            "r",
            vec![NodeSpec::group("only", vec![leaf("x", 0.0)]).with_kappa(0.0), leaf("y", 1.0)],
        ))
        .unwrap();
        let mut f = HitFilter::new(tree);
        f.step(|_, g| if goal_x(g) == 0.0 { -1.0 } else { -2.0 });
        let x = f.tree().find("x").unwrap();
        assert_eq!(f.prediction(x), 1.0);
        assert_eq!(f.conditional(x), 1.0);
    }

    #[test]
    fn hopeless_likelihoods_do_not_produce_nan() {
        // Both leaves ~ -1e6 in log space: exp() of either underflows.
        let tree = IntentionTree::from_spec(&NodeSpec::group("r", vec![leaf("a", 0.0), leaf("b", 1.0)])).unwrap();
        let mut f = HitFilter::new(tree);
        for _ in 0..1000 {
            f.step(|_, g| if goal_x(g) == 0.0 { -1e6 } else { -1e6 - 3.0 });
        }
        let a = f.tree().find("a").unwrap();
        assert!(f.marginal(a).is_finite() && f.marginal(a) > 0.9);
    }

    #[test]
    fn kappa_one_can_reach_exact_zero_without_nan() {
        let tree =
            IntentionTree::from_spec(&NodeSpec::group("r", vec![leaf("a", 0.0), leaf("b", 1.0)]).with_kappa(1.0))
                .unwrap();
        let mut f = HitFilter::new(tree);
        for _ in 0..100 {
            f.step(|_, g| if goal_x(g) == 0.0 { 0.0 } else { -100.0 });
        }
        let b = f.tree().find("b").unwrap();
        assert_eq!(f.marginal(b), 0.0);
        // Now b is overwhelmingly likely, but a κ of 1 forbids any switch.
        f.step(|_, g| if goal_x(g) == 0.0 { -1e4 } else { 0.0 });
        assert_eq!(f.marginal(b), 0.0);
        assert!(f.marginals().iter().all(|p| p.is_finite()));
    }

    #[test]
    fn leaf_marginals_carry_over_to_parents() {
        let tree = IntentionTree::from_spec(&NodeSpec::group(
            "r",
            vec![
                NodeSpec::group("A", vec![leaf("a1", 0.0), leaf("a2", 1.0)]),
                NodeSpec::group("B", vec![leaf("b1", 2.0), leaf("b2", 3.0)]),
            ],
        ))
        .unwrap();
        let mut f = HitFilter::new(tree);
        let masses = [("a1", 0.1), ("a2", 0.3), ("b1", 0.6), ("b2", 0.0)];
        f.set_leaf_marginals(|name| masses.iter().find(|(n, _)| *n == name).unwrap().1);
        let t = f.tree();
        let id = |n| t.find(n).unwrap();
        assert!((f.marginal(id("A")) - 0.4).abs() < 1e-15);
        assert!((f.marginal(id("B")) - 0.6).abs() < 1e-15);
        assert!((f.conditional(id("a1")) - 0.25).abs() < 1e-15);
        assert!((f.marginal(id("b1")) - 0.6).abs() < 1e-15);
        assert_eq!(f.marginal(id("b2")), 0.0);
    }

    #[test]
    fn zero_carried_mass_returns_to_the_prior() {
        let tree = IntentionTree::from_spec(&NodeSpec::group("r", vec![leaf("a", 0.0), leaf("b", 1.0)])).unwrap();
        let mut f = HitFilter::new(tree);
        f.set_leaf_marginals(|_| 0.0);
        assert_eq!(f.marginal(f.tree().find("a").unwrap()), 0.5);
    }
}
