//! `tandem itvt`: the full HIT-ITVT decision flow over a recorded trial, as
//! JSON lines, one per event (and with `--frames`, one per sample).
//!
//! Data flow: CELL.toml + TRIAL.csv (+ T.toml) → [`Itvt`] → JSON lines on
//! stdout. Each row's force is processed before its tracking step (see
//! `tandem_shared::flow::itvt` for the conventions).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Result, anyhow};
use serde::Serialize;
use tandem_shared::{Itvt, ItvtConfig, Observation, Snapshot};

use crate::config::{load_regions, load_thresholds};
use tandem_shared::hit::trajectory::Needs;

use crate::input::open_trajectory;

#[derive(Debug, clap::Args)]
pub struct ItvtArgs {
    /// The workcell: `[[region]]` tables with name, center = [x, y, z], optional half_size.
    #[arg(long, value_name = "CELL.toml")]
    pub cell: PathBuf,
    /// The trial (CSV with t, wrist_x/y/z, ee_x/y/z and force in N).
    #[arg(long, value_name = "TRIAL.csv")]
    pub input: PathBuf,
    /// Thresholds (TOML); any left out keep the paper's values.
    #[arg(long, value_name = "T.toml")]
    pub thresholds: Option<PathBuf>,
    /// Also print one line per sample: active tree, mode, every posterior, timers, queue.
    #[arg(long)]
    pub frames: bool,
}

/// A `--frames` line: the snapshot, marked as a frame so that readers that
/// dispatch on `event` can skip it.
#[derive(Serialize)]
struct FrameLine<'a> {
    event: &'static str,
    #[serde(flatten)]
    snapshot: &'a Snapshot,
}

pub fn run(args: &ItvtArgs, out: &mut impl Write) -> Result<()> {
    let config = ItvtConfig {
        thresholds: load_thresholds(args.thresholds.as_deref())?,
        ..ItvtConfig::new(load_regions(&args.cell)?)
    };
    let mut itvt = Itvt::new(config).map_err(|e| anyhow!("{}: {e}", args.cell.display()))?;
    let needs = Needs { end_effector: true, force: true };
    let mut events = Vec::new();
    let mut rows = 0usize;
    for row in open_trajectory(&args.input, needs)? {
        let row = row?;
        let at_line = |e| anyhow!("{}:{}: {e}", args.input.display(), row.line);
        let force_n = row.force_n.expect("the reader requires the force column");
        itvt.observe_force(row.t, force_n, &mut events).map_err(at_line)?;
        let obs = Observation { t: row.t, wrist: row.wrist, end_effector: row.end_effector };
        itvt.track(&obs, &mut events).map_err(at_line)?;
        for event in events.drain(..) {
            serde_json::to_writer(&mut *out, &event)?;
            out.write_all(b"\n")?;
        }
        if args.frames {
            let snapshot = itvt.snapshot();
            serde_json::to_writer(&mut *out, &FrameLine { event: "frame", snapshot: &snapshot })?;
            out.write_all(b"\n")?;
        }
        rows += 1;
    }
    if rows == 0 {
        return Err(anyhow!("{}: no data rows after the header", args.input.display()));
    }
    out.flush()?;
    Ok(())
}
