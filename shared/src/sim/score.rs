//! The frame-wise intention accuracies (paper Fig. 8), defined once: what
//! one 30 Hz tick of the flow predicts ([`predict`]), against what the
//! simulated human intends ([`Labels`]), tallied per trial ([`Tallies`]).
//! `World` scores its own ticks with it (`tandem eval`), and
//! `session::metrics` the state frames of a recording, whose `truth`
//! carries the same labels.
//!
//! - **task**: the most probable leaf of the active tree (the last of
//!   equals, in the tree's storage order), against Fig. 8's label: the
//!   region the hand is at, `failure_recovery` while it asks for help or
//!   is released after guidance, the preparation region while it moves;
//!   **task (by reach)**: against the region the hand is headed for.
//! - **interaction**: cooperation predicted (Guidance; on the IT tree
//!   `cooperation` above `coexistence`; on the VT tree `normal` above
//!   `abnormal`) against the human asking for help, or being released
//!   after guidance.
//! - **verification**: on the VT tree while approaching, `normal` above
//!   `abnormal`, against the same.

use serde::{Deserialize, Serialize};

use crate::flow::cell::names;
use crate::flow::itvt::{Mode, Tree};
use crate::hit::tree::{IntentionTree, NodeId};

/// What one tick predicts.
#[derive(Debug, Clone, PartialEq)]
pub struct Predicted {
    /// The most probable leaf's name.
    pub task: String,
    pub cooperation: Option<bool>,
    /// On the VT tree while approaching only.
    pub normal: Option<bool>,
}

/// What the human intends at a tick, by name (a region's, or
/// `failure_recovery`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Labels {
    /// Fig. 8's task label.
    pub task: String,
    /// Where the hand is headed.
    pub reach: String,
    pub cooperation: bool,
}

/// The prediction of the active tree `which` (its `tree`, each node's
/// marginal by `marginal`) in `mode`.
pub fn predict(tree: &IntentionTree, marginal: impl Fn(NodeId) -> f64, which: Tree, mode: Mode) -> Predicted {
    let best = tree.leaves().max_by(|a, b| marginal(*a).total_cmp(&marginal(*b))).expect("trees have leaves");
    let of = |name| tree.find(name).map(&marginal);
    let above = |a, b| of(a).zip(of(b)).map(|(a, b)| a > b);
    let cooperation = match (mode, which) {
        (Mode::Guidance, _) => Some(true),
        (_, Tree::It) => above(names::COOPERATION, names::COEXISTENCE),
        (_, Tree::Vt) => above(names::NORMAL, names::ABNORMAL),
    };
    let normal = (which == Tree::Vt && mode == Mode::Approach).then(|| above(names::NORMAL, names::ABNORMAL)).flatten();
    Predicted { task: tree.node(best).name.clone(), cooperation, normal }
}

/// Counts of right and total for an accuracy.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Tally {
    pub right: u64,
    pub total: u64,
}

impl Tally {
    pub fn add(&mut self, right: bool) {
        self.right += u64::from(right);
        self.total += 1;
    }

    pub fn ratio(&self) -> Option<f64> {
        (self.total > 0).then(|| self.right as f64 / self.total as f64)
    }
}

/// A trial's four accuracies, tick by tick.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Tallies {
    pub task: Tally,
    pub task_reach: Tally,
    pub interaction: Tally,
    pub verification: Tally,
}

impl Tallies {
    /// One tick: `predicted` against `labels`.
    pub fn add(&mut self, predicted: &Predicted, labels: &Labels) {
        self.task.add(predicted.task == labels.task);
        self.task_reach.add(predicted.task == labels.reach);
        if let Some(p) = predicted.cooperation {
            self.interaction.add(p == labels.cooperation);
        }
        if let Some(n) = predicted.normal {
            self.verification.add(n == labels.cooperation);
        }
    }

    /// Another span's ticks of the same trial.
    pub fn absorb(&mut self, other: &Tallies) {
        for (mine, theirs) in [
            (&mut self.task, other.task),
            (&mut self.task_reach, other.task_reach),
            (&mut self.interaction, other.interaction),
            (&mut self.verification, other.verification),
        ] {
            mine.right += theirs.right;
            mine.total += theirs.total;
        }
    }
}
