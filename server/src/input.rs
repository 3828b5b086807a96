//! Trajectory files: opened here, parsed by [`tandem_shared::hit::trajectory`]
//! (the browser's tree lab parses the same format with the same code).

use std::fs::File;
use std::path::Path;

use anyhow::{Context, Result};
use tandem_shared::hit::trajectory::{Needs, TrajectoryReader};

/// Opens a trajectory CSV and reads its header; errors name the file.
pub fn open_trajectory(path: &Path, needs: Needs) -> Result<TrajectoryReader<File>> {
    let file = File::open(path).with_context(|| format!("{}: cannot open", path.display()))?;
    Ok(TrajectoryReader::new(&path.display().to_string(), file, needs)?)
}
