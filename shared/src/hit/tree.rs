//! Intention trees (paper Sec. III-C): the hierarchy of intentions that the
//! HIT filter tracks, loaded from JSON and validated.
//!
//! Data flow: tree JSON → [`IntentionTree`] → [`crate::hit::filter::HitFilter`].
//!
//! A tree is a root with children; every node has exactly one parent (the
//! paper's single-parent assumption, which is what lets Eq. 10 drop the parent
//! from the likelihood). Leaves carry the goal of the Gaussian behaviour
//! model. Leaves may sit at different depths.
//!
//! The JSON form:
//!
//! ```json
//! {"name": "it", "kappa": 0.99, "children": [
//!   {"name": "coexistence", "children": [{"name": "0", "goal": [0.4, -0.3, 0.05]}]},
//!   {"name": "cooperation", "children": [{"name": "failure_recovery", "goal": "end_effector"}]}
//! ]}
//! ```
//!
//! `kappa` on a node is the probability that one of *its children* keeps its
//! intention from one step to the next (Eq. 9); it defaults to
//! [`DEFAULT_KAPPA`]. A group of one child keeps it with probability 1.
//!
//! Internally nodes are stored in breadth-first order, so that the children
//! of every node are contiguous and every parent comes before its children:
//! one filter step is then two linear passes with no pointer chasing. The
//! depth-first pre-order that users see (the `tandem track` columns) is kept
//! beside it.

use std::collections::HashMap;
use std::ops::Range;

use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use serde_json::Value;

/// The paper's momentum probability (Sec. V-C): κ = 0.99 at every level.
pub const DEFAULT_KAPPA: f64 = 0.99;

/// The goal string for a dynamic goal at the robot's end-effector.
pub const END_EFFECTOR_GOAL: &str = "end_effector";

/// The goal of a leaf intention, in metres in the robot base frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Goal {
    /// A fixed goal region centred here.
    Fixed(Point3<f64>),
    /// The robot's end-effector position at the moment of the step
    /// (a dynamic goal region, as for *failure recovery* in Sec. IV-D).
    EndEffector,
}

/// A node's position in the tree's internal (breadth-first) order. The root
/// is always `NodeId(0)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NodeId(pub usize);

impl NodeId {
    pub const ROOT: NodeId = NodeId(0);
}

/// One intention in the tree.
#[derive(Debug, Clone, PartialEq)]
pub struct Node {
    pub name: String,
    pub parent: Option<NodeId>,
    /// The children, contiguous in breadth-first order.
    pub children: Range<usize>,
    /// Probability that a child of this node keeps its intention (Eq. 9).
    pub kappa: f64,
    /// `Some` exactly for leaves.
    pub goal: Option<Goal>,
    pub depth: usize,
}

impl Node {
    pub fn is_leaf(&self) -> bool {
        self.goal.is_some()
    }

    pub fn child_ids(&self) -> impl ExactSizeIterator<Item = NodeId> + use<> {
        self.children.clone().map(NodeId)
    }
}

/// A validated intention tree.
#[derive(Debug, Clone, PartialEq)]
pub struct IntentionTree {
    /// Breadth-first: `nodes[0]` is the root, siblings are contiguous.
    nodes: Vec<Node>,
    /// Every node but the root, in depth-first pre-order.
    preorder: Vec<NodeId>,
    by_name: HashMap<String, NodeId>,
}

/// Why a tree was rejected. Every variant names the node by its path from the
/// root, e.g. `it > coexistence > 0`.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum TreeError {
    #[error("not a valid tree: {0}")]
    Json(String),
    #[error("node {path}: {message}")]
    Invalid { path: String, message: String },
    #[error("node '{name}' appears twice: at {first} and at {second}; node names must be unique")]
    DuplicateName { name: String, first: String, second: String },
}

/// The JSON form of a node, as written by users and exported by the UI.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NodeSpec {
    pub name: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kappa: Option<f64>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub children: Vec<NodeSpec>,
    /// `[x, y, z]` in metres, or `"end_effector"`. Kept as raw JSON so that a
    /// bad goal gets a message naming its node rather than serde's generic one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub goal: Option<Value>,
}

impl NodeSpec {
    /// A leaf with the given goal.
    pub fn leaf(name: impl Into<String>, goal: Goal) -> Self {
        let goal = match goal {
            Goal::Fixed(p) => serde_json::json!([p.x, p.y, p.z]),
            Goal::EndEffector => Value::String(END_EFFECTOR_GOAL.into()),
        };
        NodeSpec { name: name.into(), kappa: None, children: Vec::new(), goal: Some(goal) }
    }

    /// An internal node with the default κ.
    pub fn group(name: impl Into<String>, children: Vec<NodeSpec>) -> Self {
        NodeSpec { name: name.into(), kappa: None, children, goal: None }
    }

    pub fn with_kappa(mut self, kappa: f64) -> Self {
        self.kappa = Some(kappa);
        self
    }
}

impl IntentionTree {
    /// Parses and validates a tree from its JSON text.
    pub fn from_json(text: &str) -> Result<Self, TreeError> {
        let spec: NodeSpec = serde_json::from_str(text).map_err(|e| TreeError::Json(e.to_string()))?;
        Self::from_spec(&spec)
    }

    /// Validates a tree given as a [`NodeSpec`].
    pub fn from_spec(root: &NodeSpec) -> Result<Self, TreeError> {
        let root_path = root.name.clone();
        if root.children.is_empty() {
            return Err(TreeError::Invalid {
                path: root_path,
                message: "the root has no children; a tree needs at least one leaf".into(),
            });
        }
        let mut builder = Builder::default();
        builder.check_node(root, &root_path)?;

        // Breadth-first layout: a queue of (spec, parent, path, depth).
        let mut queue = std::collections::VecDeque::from([(root, None, root_path, 0usize)]);
        let mut nodes: Vec<Node> = Vec::new();
        while let Some((spec, parent, path, depth)) = queue.pop_front() {
            let id = NodeId(nodes.len());
            let first_child = nodes.len() + queue.len() + 1;
            for child in &spec.children {
                let child_path = format!("{path} > {}", child.name);
                builder.check_node(child, &child_path)?;
                queue.push_back((child, Some(id), child_path, depth + 1));
            }
            nodes.push(Node {
                name: spec.name.clone(),
                parent,
                children: first_child..first_child + spec.children.len(),
                kappa: spec.kappa.unwrap_or(DEFAULT_KAPPA),
                goal: parse_goal(spec, &path)?,
                depth,
            });
        }

        let mut preorder = Vec::with_capacity(nodes.len() - 1);
        push_preorder(&nodes, NodeId::ROOT, &mut preorder);
        preorder.remove(0); // the root is not an intention anyone tracks
        let by_name = nodes.iter().enumerate().map(|(i, n)| (n.name.clone(), NodeId(i))).collect();
        Ok(IntentionTree { nodes, preorder, by_name })
    }

    /// The tree back in its JSON form (with every κ written out).
    pub fn to_spec(&self) -> NodeSpec {
        self.spec_of(NodeId::ROOT)
    }

    fn spec_of(&self, id: NodeId) -> NodeSpec {
        let node = self.node(id);
        match node.goal {
            Some(goal) => NodeSpec::leaf(node.name.clone(), goal),
            None => NodeSpec::group(node.name.clone(), node.child_ids().map(|c| self.spec_of(c)).collect())
                .with_kappa(node.kappa),
        }
    }

    pub fn node(&self, id: NodeId) -> &Node {
        &self.nodes[id.0]
    }

    /// All nodes in breadth-first order (root first).
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    pub fn len(&self) -> usize {
        self.nodes.len()
    }

    /// Never true: a valid tree has a root and at least one leaf.
    pub fn is_empty(&self) -> bool {
        self.nodes.is_empty()
    }

    pub fn root(&self) -> &Node {
        &self.nodes[0]
    }

    /// Every node except the root, in depth-first pre-order: the column order
    /// of `tandem track`.
    pub fn preorder(&self) -> &[NodeId] {
        &self.preorder
    }

    pub fn leaves(&self) -> impl Iterator<Item = NodeId> + '_ {
        (0..self.nodes.len()).map(NodeId).filter(|&id| self.node(id).is_leaf())
    }

    pub fn find(&self, name: &str) -> Option<NodeId> {
        self.by_name.get(name).copied()
    }

    /// True when some leaf's goal is the end-effector, so that observations
    /// must carry its position.
    pub fn needs_end_effector(&self) -> bool {
        self.nodes.iter().any(|n| n.goal == Some(Goal::EndEffector))
    }
}

fn push_preorder(nodes: &[Node], id: NodeId, out: &mut Vec<NodeId>) {
    out.push(id);
    for child in nodes[id.0].child_ids() {
        push_preorder(nodes, child, out);
    }
}

/// Checks each node once as it is first seen: names, κ, and leaf/group shape.
#[derive(Default)]
struct Builder {
    /// name → path where it was first seen, to report both places of a duplicate.
    paths: HashMap<String, String>,
}

impl Builder {
    fn check_node(&mut self, spec: &NodeSpec, path: &str) -> Result<(), TreeError> {
        let invalid = |message: String| TreeError::Invalid { path: path.to_owned(), message };
        if spec.name.trim().is_empty() {
            return Err(invalid("the name is empty".into()));
        }
        if let Some(kappa) = spec.kappa
            && !(0.0..=1.0).contains(&kappa)
        {
            return Err(invalid(format!("kappa = {kappa} is outside [0, 1]")));
        }
        match (&spec.goal, spec.children.is_empty()) {
            (Some(_), false) => {
                return Err(invalid("has both a goal and children; a goal belongs on a leaf only".into()));
            }
            (None, true) => {
                return Err(invalid(
                    "has no children and no goal; a leaf needs \"goal\": [x, y, z] or \"end_effector\"".into(),
                ));
            }
            _ => {}
        }
        if let Some(first) = self.paths.get(&spec.name) {
            return Err(TreeError::DuplicateName {
                name: spec.name.clone(),
                first: first.clone(),
                second: path.to_owned(),
            });
        }
        self.paths.insert(spec.name.clone(), path.to_owned());
        Ok(())
    }
}

fn parse_goal(spec: &NodeSpec, path: &str) -> Result<Option<Goal>, TreeError> {
    let Some(value) = &spec.goal else {
        return Ok(None);
    };
    let invalid = |found: &Value| TreeError::Invalid {
        path: path.to_owned(),
        message: format!(
            "goal {found} is not a goal; expected [x, y, z] (three finite numbers, metres) or \"{END_EFFECTOR_GOAL}\""
        ),
    };
    match value {
        Value::String(s) if s == END_EFFECTOR_GOAL => Ok(Some(Goal::EndEffector)),
        Value::Array(items) if items.len() == 3 => {
            let coords: Option<Vec<f64>> = items.iter().map(Value::as_f64).collect();
            match coords {
                Some(c) if c.iter().all(|v| v.is_finite()) => Ok(Some(Goal::Fixed(Point3::new(c[0], c[1], c[2])))),
                _ => Err(invalid(value)),
            }
        }
        other => Err(invalid(other)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const NESTED: &str = r#"{"name": "root", "children": [
        {"name": "a", "kappa": 0.9, "children": [
            {"name": "a1", "goal": [0, 0, 0]},
            {"name": "a2", "children": [{"name": "a2x", "goal": [1, 0, 0]}]}
        ]},
        {"name": "b", "goal": "end_effector"}
    ]}"#;

    #[test]
    fn breadth_first_layout_keeps_siblings_contiguous() {
        let tree = IntentionTree::from_json(NESTED).unwrap();
        let names: Vec<_> = tree.nodes().iter().map(|n| n.name.as_str()).collect();
        assert_eq!(names, ["root", "a", "b", "a1", "a2", "a2x"]);
        assert_eq!(tree.root().children, 1..3);
        assert_eq!(tree.node(tree.find("a").unwrap()).children, 3..5);
        assert_eq!(tree.node(tree.find("a2x").unwrap()).parent, tree.find("a2"));
    }

    #[test]
    fn preorder_is_depth_first_without_root() {
        let tree = IntentionTree::from_json(NESTED).unwrap();
        let names: Vec<_> = tree.preorder().iter().map(|&id| tree.node(id).name.as_str()).collect();
        assert_eq!(names, ["a", "a1", "a2", "a2x", "b"]);
    }

    #[test]
    fn kappa_defaults_to_099_and_is_kept_per_node() {
        let tree = IntentionTree::from_json(NESTED).unwrap();
        assert_eq!(tree.root().kappa, DEFAULT_KAPPA);
        assert_eq!(tree.node(tree.find("a").unwrap()).kappa, 0.9);
    }

    #[test]
    fn goals_parse_fixed_and_dynamic() {
        let tree = IntentionTree::from_json(NESTED).unwrap();
        assert_eq!(tree.node(tree.find("a2x").unwrap()).goal, Some(Goal::Fixed(Point3::new(1.0, 0.0, 0.0))));
        assert_eq!(tree.node(tree.find("b").unwrap()).goal, Some(Goal::EndEffector));
        assert!(tree.needs_end_effector());
    }

    #[test]
    fn spec_round_trips() {
        let tree = IntentionTree::from_json(NESTED).unwrap();
        let again = IntentionTree::from_spec(&tree.to_spec()).unwrap();
        assert_eq!(tree, again);
    }

    fn error_of(json: &str) -> String {
        IntentionTree::from_json(json).unwrap_err().to_string()
    }

    #[test]
    fn rejects_a_tree_with_no_leaves() {
        let msg = error_of(r#"{"name": "root", "children": []}"#);
        assert!(msg.contains("at least one leaf"), "{msg}");
        let msg = error_of(r#"{"name": "root", "children": [{"name": "x"}]}"#);
        assert!(msg.contains("root > x") && msg.contains("no goal"), "{msg}");
    }

    #[test]
    fn rejects_duplicate_names_naming_both_places() {
        let msg = error_of(
            r#"{"name": "r", "children": [{"name": "g", "children": [{"name": "x", "goal": [0,0,0]}]},
                                          {"name": "x", "goal": [1,1,1]}]}"#,
        );
        assert!(msg.contains("'x'") && msg.contains("r > g > x") && msg.contains("r > x"), "{msg}");
    }

    #[test]
    fn rejects_kappa_outside_unit_interval() {
        let msg = error_of(r#"{"name": "r", "kappa": 1.5, "children": [{"name": "x", "goal": [0,0,0]}]}"#);
        assert!(msg.contains("kappa = 1.5") && msg.contains("[0, 1]"), "{msg}");
    }

    #[test]
    fn rejects_unknown_goal_strings_and_bad_arrays() {
        let msg = error_of(r#"{"name": "r", "children": [{"name": "x", "goal": "elbow"}]}"#);
        assert!(msg.contains("r > x") && msg.contains("\"elbow\""), "{msg}");
        let msg = error_of(r#"{"name": "r", "children": [{"name": "x", "goal": [1, 2]}]}"#);
        assert!(msg.contains("[1,2]"), "{msg}");
    }

    #[test]
    fn rejects_goal_and_children_together() {
        let msg = error_of(
            r#"{"name": "r", "children": [{"name": "x", "goal": [0,0,0], "children": [{"name": "y", "goal": [0,0,0]}]}]}"#,
        );
        assert!(msg.contains("both a goal and children"), "{msg}");
    }

    #[test]
    fn rejects_unknown_fields_and_bad_json_with_position() {
        let msg = error_of(r#"{"name": "r", "kapa": 0.5, "children": []}"#);
        assert!(msg.contains("kapa") && msg.contains("line 1"), "{msg}");
    }
}
