//! `tandem track`: the marginal posterior of every node of a tree along a
//! wrist trajectory, as CSV.
//!
//! Data flow: TREE.json + TRAJ.csv (+ PARAMS.toml) → [`Tracker`] → CSV on
//! stdout: `t,<every node but the root, depth-first pre-order>`, row 0 the
//! prior, row k the posterior after the step from row k-1 to row k.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Result, anyhow};
use tandem_shared::{Observation, Tracker};

use crate::config::{load_params, load_tree};
use tandem_shared::format::{SIGNIFICANT_DIGITS, significant, time};
use tandem_shared::hit::trajectory::Needs;

use crate::input::open_trajectory;

#[derive(Debug, clap::Args)]
pub struct TrackArgs {
    /// The intention tree (JSON: {"name", "kappa", "children": [...]}, leaves with "goal").
    #[arg(long, value_name = "TREE.json")]
    pub tree: PathBuf,
    /// The trajectory (CSV with t, wrist_x, wrist_y, wrist_z, and ee_x, ee_y, ee_z
    /// when a goal is "end_effector").
    #[arg(long, value_name = "TRAJ.csv")]
    pub input: PathBuf,
    /// Behaviour model parameters (TOML); defaults are the paper's.
    #[arg(long, value_name = "PARAMS.toml")]
    pub params: Option<PathBuf>,
}

pub fn run(args: &TrackArgs, out: &mut impl Write) -> Result<()> {
    let tree = load_tree(&args.tree)?;
    let params = load_params(args.params.as_deref())?;
    let needs = Needs { end_effector: tree.needs_end_effector(), force: false };
    let reader = open_trajectory(&args.input, needs)?;

    let columns: Vec<_> = tree.preorder().to_vec();
    let mut csv = csv::Writer::from_writer(out);
    csv.write_record(std::iter::once("t").chain(columns.iter().map(|&id| tree.node(id).name.as_str())))?;
    let mut tracker = Tracker::new(tree, params);
    let mut record = Vec::with_capacity(columns.len() + 1);
    let mut rows = 0usize;
    for row in reader {
        let row = row?;
        let obs = Observation { t: row.t, wrist: row.wrist, end_effector: row.end_effector };
        tracker.observe(&obs).map_err(|e| anyhow!("{}:{}: {e}", args.input.display(), row.line))?;
        record.clear();
        record.push(time(row.t));
        let filter = tracker.filter();
        record.extend(columns.iter().map(|&id| significant(filter.marginal(id), SIGNIFICANT_DIGITS)));
        csv.write_record(&record)?;
        rows += 1;
    }
    if rows == 0 {
        return Err(anyhow!("{}: no data rows after the header", args.input.display()));
    }
    csv.flush()?;
    Ok(())
}
