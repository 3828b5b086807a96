//! The workcell's goal regions and the two trees of the use case (Sec. IV,
//! Fig. 3): the IT tree and the VT tree, built from the regions.
//!
//! Data flow: `CELL.toml` `[[region]]` tables → [`Region`] → [`build_it_tree`]
//! and [`build_vt_tree`] → [`crate::flow::itvt::Itvt`].
//!
//! - IT: `it` → `coexistence` → {0, 1, 2, 3, prep}; `cooperation` → {failure_recovery}
//! - VT: `vt` → `normal` → {failure_recovery}; `abnormal` → {0, 1, 2, 3, prep}
//!
//! Both trees share the task layer, leaf for leaf, which is what lets the
//! posterior carry over when the flow switches trees.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::hit::tree::{DEFAULT_KAPPA, Goal, IntentionTree, NodeSpec, TreeError};

/// Names of the nodes that the use case's trees add around the regions.
pub mod names {
    pub const IT: &str = "it";
    pub const VT: &str = "vt";
    /// Root of the task-only tree of the Coexistence baseline.
    pub const TASK: &str = "task";
    pub const COEXISTENCE: &str = "coexistence";
    pub const COOPERATION: &str = "cooperation";
    pub const NORMAL: &str = "normal";
    pub const ABNORMAL: &str = "abnormal";
    pub const FAILURE_RECOVERY: &str = "failure_recovery";
    /// The region where the human picks parts: never queued for a push.
    pub const PREP: &str = "prep";
    pub const RESERVED: [&str; 8] = [IT, VT, TASK, COEXISTENCE, COOPERATION, NORMAL, ABNORMAL, FAILURE_RECOVERY];
}

/// What a region is for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RegionKind {
    /// An assembly location: an alignment here queues a push.
    Task,
    /// The preparation area: tracked, never pushed.
    Prep,
}

/// A fixed goal region on the table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Region {
    pub name: String,
    /// Centre of the region, the goal of its leaf (m, robot base frame).
    #[serde(with = "crate::xyz::point")]
    #[schemars(with = "[f64; 3]")]
    pub center: Point3<f64>,
    /// Half extents along x, y, z (m), for drawing and for the simulator.
    #[serde(default, skip_serializing_if = "Option::is_none", with = "crate::xyz::option_vector")]
    #[schemars(with = "Option<[f64; 3]>")]
    pub half_size: Option<Vector3<f64>>,
    /// Defaults to `prep` for the region named "prep", `task` otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kind: Option<RegionKind>,
}

impl Region {
    pub fn new(name: impl Into<String>, center: Point3<f64>) -> Self {
        Region { name: name.into(), center, half_size: None, kind: None }
    }

    pub fn kind(&self) -> RegionKind {
        self.kind.unwrap_or(if self.name == names::PREP { RegionKind::Prep } else { RegionKind::Task })
    }

    pub fn is_task(&self) -> bool {
        self.kind() == RegionKind::Task
    }
}

/// A set of regions that cannot make the use case's trees.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CellError {
    #[error("no regions: the cell needs at least one [[region]]")]
    NoRegions,
    #[error("region {index} ('{name}'): {message}")]
    BadRegion { index: usize, name: String, message: String },
    #[error(transparent)]
    Tree(#[from] TreeError),
}

/// Checks names, positions and sizes of the regions.
pub fn validate_regions(regions: &[Region]) -> Result<(), CellError> {
    if regions.is_empty() {
        return Err(CellError::NoRegions);
    }
    for (index, region) in regions.iter().enumerate() {
        let bad = |message: String| CellError::BadRegion { index, name: region.name.clone(), message };
        if region.name.trim().is_empty() {
            return Err(bad("the name is empty".into()));
        }
        if names::RESERVED.contains(&region.name.as_str()) {
            return Err(bad(format!(
                "'{}' is a node of the IT/VT trees; reserved names are {}",
                region.name,
                names::RESERVED.join(", ")
            )));
        }
        if regions[..index].iter().any(|r| r.name == region.name) {
            return Err(bad("the name is used by an earlier region".into()));
        }
        if !region.center.iter().all(|v| v.is_finite()) {
            return Err(bad("center must be three finite numbers (m)".into()));
        }
        if let Some(h) = region.half_size
            && !h.iter().all(|v| v.is_finite() && *v >= 0.0)
        {
            return Err(bad("half_size must be three finite numbers >= 0 (m)".into()));
        }
    }
    Ok(())
}

fn region_leaves(regions: &[Region]) -> Vec<NodeSpec> {
    regions.iter().map(|r| NodeSpec::leaf(r.name.clone(), Goal::Fixed(r.center))).collect()
}

fn failure_recovery() -> NodeSpec {
    NodeSpec::leaf(names::FAILURE_RECOVERY, Goal::EndEffector)
}

fn two_layer_tree(root: &str, groups: [(&str, Vec<NodeSpec>); 2], kappa: f64) -> Result<IntentionTree, CellError> {
    let [(a, a_leaves), (b, b_leaves)] = groups;
    let spec = NodeSpec::group(
        root,
        vec![NodeSpec::group(a, a_leaves).with_kappa(kappa), NodeSpec::group(b, b_leaves).with_kappa(kappa)],
    )
    .with_kappa(kappa);
    Ok(IntentionTree::from_spec(&spec)?)
}

/// The IT tree: interaction intention over the task layer.
pub fn build_it_tree(regions: &[Region], kappa: f64) -> Result<IntentionTree, CellError> {
    validate_regions(regions)?;
    two_layer_tree(
        names::IT,
        [(names::COEXISTENCE, region_leaves(regions)), (names::COOPERATION, vec![failure_recovery()])],
        kappa,
    )
}

/// The VT tree: verification intention over the same task layer.
pub fn build_vt_tree(regions: &[Region], kappa: f64) -> Result<IntentionTree, CellError> {
    validate_regions(regions)?;
    two_layer_tree(
        names::VT,
        [(names::NORMAL, vec![failure_recovery()]), (names::ABNORMAL, region_leaves(regions))],
        kappa,
    )
}

/// The tree of low-level tracking alone (the Coexistence baseline): `task`
/// over the regions.
pub fn build_task_tree(regions: &[Region], kappa: f64) -> Result<IntentionTree, CellError> {
    validate_regions(regions)?;
    Ok(IntentionTree::from_spec(&NodeSpec::group(names::TASK, region_leaves(regions)).with_kappa(kappa))?)
}

/// The paper's layout: four assembly regions and prep (metres, base frame).
/// The default cell file (`examples/cell.toml`) holds the same numbers.
pub fn default_regions() -> Vec<Region> {
    let square = Some(Vector3::new(0.06, 0.06, 0.02));
    let mut regions: Vec<Region> = [
        ("0", [0.45, -0.30, 0.05]),
        ("1", [0.45, -0.10, 0.05]),
        ("2", [0.65, -0.30, 0.05]),
        ("3", [0.65, -0.10, 0.05]),
    ]
    .into_iter()
    .map(|(name, c)| Region { half_size: square, ..Region::new(name, Point3::from(c)) })
    .collect();
    regions.push(Region {
        half_size: Some(Vector3::new(0.08, 0.15, 0.02)),
        ..Region::new(names::PREP, Point3::new(0.55, 0.30, 0.05))
    });
    regions
}

/// The default κ for both trees (Sec. V-C).
pub const ITVT_KAPPA: f64 = DEFAULT_KAPPA;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn it_and_vt_share_the_task_layer() {
        let regions = default_regions();
        let it = build_it_tree(&regions, ITVT_KAPPA).unwrap();
        let vt = build_vt_tree(&regions, ITVT_KAPPA).unwrap();
        let leaves = |t: &IntentionTree| {
            let mut v: Vec<String> = t.leaves().map(|l| t.node(l).name.clone()).collect();
            v.sort();
            v
        };
        assert_eq!(leaves(&it), leaves(&vt));
        assert_eq!(leaves(&it), ["0", "1", "2", "3", "failure_recovery", "prep"]);
        let coexistence = it.find("coexistence").unwrap();
        assert_eq!(it.node(coexistence).children.len(), 5);
        assert_eq!(vt.node(vt.find("normal").unwrap()).children.len(), 1);
    }

    #[test]
    fn prep_is_not_a_task_unless_said() {
        let regions = default_regions();
        assert!(regions[0].is_task());
        assert!(!regions[4].is_task());
        let r = Region { kind: Some(RegionKind::Prep), ..Region::new("bin", Point3::origin()) };
        assert!(!r.is_task());
    }

    #[test]
    fn rejects_reserved_duplicate_and_non_finite_regions() {
        let mut r = default_regions();
        r[1].name = "cooperation".into();
        assert!(validate_regions(&r).unwrap_err().to_string().contains("reserved"));
        let mut r = default_regions();
        r[2].name = "0".into();
        assert!(validate_regions(&r).unwrap_err().to_string().contains("earlier region"));
        let mut r = default_regions();
        r[0].center.x = f64::NAN;
        assert!(validate_regions(&r).unwrap_err().to_string().contains("region 0 ('0')"));
        assert_eq!(validate_regions(&[]).unwrap_err(), CellError::NoRegions);
    }
}
