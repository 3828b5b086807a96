//! What the live views remember of past frames: the last 30 s for trails,
//! ribbons and the force plot, and the last minutes of the wrist for the
//! tree lab. A new trial (time going backwards) starts it afresh.

use std::collections::VecDeque;

use nalgebra::Point3;

use tandem_shared::flow::cell::names;
use tandem_shared::flow::itvt::Tree;
use tandem_shared::hit::tree::NodeSpec;
use tandem_shared::protocol::{ForceSample, StateFrame, Trees};

/// The window of the ribbons, trails and force plot (s).
pub const WINDOW_S: f64 = 30.0;
/// The window the tree lab may take as a trajectory (s).
pub const LAB_WINDOW_S: f64 = 300.0;

/// The most likely intention of each layer at one frame, and the truth.
#[derive(Debug, Clone, PartialEq)]
pub struct Beliefs {
    pub t: f64,
    pub task: Option<String>,
    pub interaction: Option<String>,
    /// Only while the VT tree is active.
    pub verification: Option<String>,
    pub truth_task: Option<String>,
    pub truth_interaction: Option<String>,
    pub truth_verification: Option<String>,
}

/// One sample of the tree lab's "live session" trajectory.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WristSample {
    pub t: f64,
    pub wrist: Point3<f64>,
    pub end_effector: Point3<f64>,
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct History {
    pub beliefs: VecDeque<Beliefs>,
    pub forces: VecDeque<ForceSample>,
    /// (t, fused wrist) for the trail.
    pub wrist: VecDeque<(f64, Point3<f64>)>,
    pub end_effector: VecDeque<(f64, Point3<f64>)>,
    pub lab: VecDeque<WristSample>,
}

impl History {
    pub fn push(&mut self, frame: &StateFrame, trees: Option<&Trees>) {
        if self.beliefs.back().is_some_and(|b| frame.t < b.t) {
            *self = History::default();
        }
        self.beliefs.push_back(beliefs(frame, trees));
        self.forces.extend(frame.forces.iter().copied());
        if let Some(wrist) = frame.wrist {
            self.wrist.push_back((frame.t, wrist));
            self.lab.push_back(WristSample { t: frame.t, wrist, end_effector: frame.end_effector });
        }
        self.end_effector.push_back((frame.t, frame.end_effector));
        let since = frame.t - WINDOW_S;
        trim(&mut self.beliefs, |b| b.t < since);
        trim(&mut self.forces, |f| f.t < since);
        trim(&mut self.wrist, |w| w.0 < since);
        trim(&mut self.end_effector, |e| e.0 < since);
        trim(&mut self.lab, |s| s.t < frame.t - LAB_WINDOW_S);
    }
}

fn trim<T>(queue: &mut VecDeque<T>, old: impl Fn(&T) -> bool) {
    while queue.front().is_some_and(&old) {
        queue.pop_front();
    }
}

/// The most likely of `names` by the frame's posteriors.
fn most_likely<'a>(frame: &StateFrame, names: impl Iterator<Item = &'a str>) -> Option<String> {
    let posterior = |name: &str| frame.posteriors.iter().find(|(n, _)| n == name).map(|(_, p)| *p);
    names.filter_map(|n| posterior(n).map(|p| (n, p))).max_by(|a, b| a.1.total_cmp(&b.1)).map(|(n, _)| n.to_owned())
}

/// A tree's leaf names, depth first: the task layer's intentions of the IT
/// tree (names are unique within a tree).
pub fn leaf_names(node: &NodeSpec) -> Vec<String> {
    if node.children.is_empty() {
        return vec![node.name.clone()];
    }
    node.children.iter().flat_map(leaf_names).collect()
}

fn beliefs(frame: &StateFrame, trees: Option<&Trees>) -> Beliefs {
    let tasks = trees.map(|t| leaf_names(&t.it)).unwrap_or_default();
    let in_it = frame.tree == Tree::It;
    let truth = frame.truth.as_ref();
    Beliefs {
        t: frame.t,
        // In VT the task layer is not tracked: the ribbon shows a gap.
        task: if in_it { most_likely(frame, tasks.iter().map(String::as_str)) } else { None },
        interaction: if in_it {
            most_likely(frame, [names::COEXISTENCE, names::COOPERATION].into_iter())
        } else {
            None
        },
        verification: if in_it { None } else { most_likely(frame, [names::NORMAL, names::ABNORMAL].into_iter()) },
        truth_task: truth.map(|t| t.task.clone()),
        truth_interaction: truth
            .map(|t| if t.cooperation { names::COOPERATION } else { names::COEXISTENCE }.to_owned()),
        // While verifying, the approach is "normal" exactly when the human
        // truly wants help.
        truth_verification: truth
            .filter(|_| !in_it)
            .map(|t| if t.cooperation { names::NORMAL } else { names::ABNORMAL }.to_owned()),
    }
}

#[cfg(test)]
mod tests {
    use tandem_shared::protocol::{ServerMessage, Trees};
    use tandem_shared::robot::workcell::Workcell;

    use super::*;

    /// The protocol's example frame (IT tree, region 1 most likely, the
    /// truth "1") at sample time `t`.
    fn frame(t: f64) -> StateFrame {
        let message = serde_json::from_str(include_str!("../../../docs/protocol/state.json"));
        let Ok(ServerMessage::State(frame)) = message else { panic!("{message:?}") };
        let forces = frame.forces.iter().map(|f| ForceSample { t: t + f.t - frame.t, ..*f }).collect();
        StateFrame { t, forces, ..*frame }
    }

    fn trees() -> Trees {
        let cell = Workcell::default().in_base_frame();
        Trees::of(&cell.region).unwrap()
    }

    #[test]
    fn the_most_likely_intention_of_each_layer_and_the_truth_under_it() {
        let mut history = History::default();
        history.push(&frame(12.5), Some(&trees()));
        let beliefs = history.beliefs.back().unwrap();
        assert_eq!(beliefs.task.as_deref(), Some("1"));
        assert_eq!(beliefs.interaction.as_deref(), Some(names::COEXISTENCE));
        assert_eq!(beliefs.verification, None, "the VT tree is not active");
        assert_eq!(beliefs.truth_task.as_deref(), Some("1"));
        assert_eq!(beliefs.truth_interaction.as_deref(), Some(names::COEXISTENCE));
        assert_eq!(beliefs.truth_verification, None);
    }

    #[test]
    fn in_the_vt_tree_the_task_layer_is_a_gap_and_verification_is_shown() {
        let mut vt = frame(3.0);
        vt.tree = Tree::Vt;
        vt.posteriors = vec![(names::NORMAL.to_owned(), 0.2), (names::ABNORMAL.to_owned(), 0.8)];
        let mut history = History::default();
        history.push(&vt, Some(&trees()));
        let beliefs = history.beliefs.back().unwrap();
        assert_eq!((beliefs.task.as_deref(), beliefs.interaction.as_deref()), (None, None));
        assert_eq!(beliefs.verification.as_deref(), Some(names::ABNORMAL));
        assert_eq!(beliefs.truth_verification.as_deref(), Some(names::ABNORMAL), "no help wanted: abnormal");
    }

    #[test]
    fn the_window_keeps_30_s_and_a_new_trial_starts_afresh() {
        let mut history = History::default();
        for i in 0..=400 {
            history.push(&frame(f64::from(i) * 0.1), None);
        }
        let oldest = history.beliefs.front().unwrap().t;
        assert!((oldest - (40.0 - WINDOW_S)).abs() < 1e-9, "{oldest}");
        assert!(history.forces.front().unwrap().t >= 40.0 - WINDOW_S);
        assert!(history.wrist.front().unwrap().0 >= 40.0 - WINDOW_S);
        assert_eq!(history.lab.len(), 401, "the lab keeps its five minutes");
        history.push(&frame(1.0), None);
        assert_eq!(history.beliefs.len(), 1, "time went back: a new trial");
        assert_eq!(history.lab.len(), 1);
    }

    #[test]
    fn the_task_layer_is_the_it_trees_leaves_depth_first() {
        let leaves = leaf_names(&trees().it);
        assert!(leaves.starts_with(&["0".to_owned(), "1".to_owned()]), "{leaves:?}");
        assert_eq!(leaves.last().map(String::as_str), Some(names::FAILURE_RECOVERY), "{leaves:?}");
        assert!(!leaves.iter().any(|l| l == names::COEXISTENCE || l == names::COOPERATION), "{leaves:?}");
    }
}
