//! Loading the command-line tools' files: trees (JSON), cells, thresholds
//! and behaviour parameters (TOML). Each loader validates what it read and
//! reports errors with the file name and the field.
//!
//! Data flow: files → typed, validated values from `tandem-shared`.

use std::path::Path;

use anyhow::{Context, Result, anyhow};
use serde::Deserialize;
use serde::de::DeserializeOwned;
use tandem_shared::flow::cell::{Region, validate_regions};
#[cfg(not(target_arch = "wasm32"))]
use tandem_shared::flow::thresholds::ThresholdsPatch;
use tandem_shared::robot::workcell::Workcell;
use tandem_shared::{BehaviorParams, IntentionTree, Thresholds};

fn read(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).with_context(|| format!("{}: cannot read", path.display()))
}

/// Parses a TOML file; an error is one line, `file:line:column: message`.
fn parse_toml<T: DeserializeOwned>(path: &Path) -> Result<T> {
    let text = read(path)?;
    toml::from_str(&text)
        .map_err(|e| anyhow!("{}{}: {}", path.display(), toml_place(&text, &e), e.message().trim_end()))
}

/// Parses TOML `text` naming the field that failed by its path: an error
/// is one line, `:line:column: field: message` (`:line:column` when the
/// parser gives a place, the field unless the error is the whole file's),
/// for the caller to put the file's name in front of.
#[cfg(not(target_arch = "wasm32"))]
pub fn parse_toml_fields<T: DeserializeOwned>(text: &str) -> Result<T> {
    serde_path_to_error::deserialize(toml::Deserializer::new(text)).map_err(|e| {
        let inner = e.inner();
        let at = toml_place(text, inner);
        let field = e.path().to_string();
        let message = inner.message().trim_end().replace('\n', " ");
        if field == "." { anyhow!("{at}: {message}") } else { anyhow!("{at}: {field}: {message}") }
    })
}

/// Where in `text` a TOML error is, as `:line:column` (empty when the
/// parser gives no place).
pub fn toml_place(text: &str, error: &toml::de::Error) -> String {
    error.span().map_or(String::new(), |span| {
        let before = &text[..span.start.min(text.len())];
        let line = before.matches('\n').count() + 1;
        let column = before.len() - before.rfind('\n').map_or(0, |i| i + 1) + 1;
        format!(":{line}:{column}")
    })
}

/// An intention tree from its JSON file.
pub fn load_tree(path: &Path) -> Result<IntentionTree> {
    let text = read(path)?;
    IntentionTree::from_json(&text).map_err(|e| anyhow!("{}: {e}", path.display()))
}

/// Behaviour model parameters; any field left out keeps its default.
pub fn load_params(path: Option<&Path>) -> Result<BehaviorParams> {
    let Some(path) = path else {
        return Ok(BehaviorParams::default());
    };
    let params: BehaviorParams = parse_toml(path)?;
    params.validate().map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(params)
}

/// Thresholds; any field left out keeps its default.
pub fn load_thresholds(path: Option<&Path>) -> Result<Thresholds> {
    let Some(path) = path else {
        return Ok(Thresholds::default());
    };
    let thresholds: Thresholds = parse_toml(path)?;
    thresholds.validate().map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(thresholds)
}

/// A partial thresholds file: only the thresholds to change (what-if replay).
#[cfg(not(target_arch = "wasm32"))]
pub fn load_thresholds_patch(path: Option<&Path>) -> Result<ThresholdsPatch> {
    let Some(path) = path else {
        return Ok(ThresholdsPatch::default());
    };
    let patch: ThresholdsPatch = parse_toml(path)?;
    patch.apply(&Thresholds::default()).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(patch)
}

/// The `[ros]` table of a workcell file (every field defaulted; no file,
/// or no table, gives the defaults), validated against this build.
#[cfg(not(target_arch = "wasm32"))]
pub fn load_ros_config(path: Option<&Path>) -> Result<crate::ros::RosConfig> {
    let Some(path) = path else { return Ok(crate::ros::RosConfig::default()) };
    let mut table: toml::Table = parse_toml(path)?;
    let config = match table.remove("ros") {
        Some(ros) => crate::ros::RosConfig::deserialize(ros).map_err(|e| anyhow!("{}: [ros]: {e}", path.display()))?,
        None => crate::ros::RosConfig::default(),
    };
    config.validate().map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(config)
}

/// The ROS 2 topic names (a TOML file of `Topics` fields); default the UR driver's.
#[cfg(not(target_arch = "wasm32"))]
pub fn load_topics(path: Option<&Path>) -> Result<crate::ros::Topics> {
    path.map_or_else(|| Ok(crate::ros::Topics::default()), parse_toml)
}

/// A workcell file: its `[[region]]` tables, and optionally the robot,
/// cameras and human (tables left out keep the paper's setup). The regions
/// are never defaulted: a cell without them is a mistake, not a wish. A
/// `[ros]` table is `tandem serve --ros`'s ([`load_ros_config`]).
fn parse_cell(path: &Path) -> Result<Workcell> {
    let mut table: toml::Table = parse_toml(path)?;
    let has_regions = table.contains_key("region");
    let cell: Workcell = if table.remove("ros").is_none() {
        // No `[ros]` table: parse the text itself, for line and column in errors.
        parse_toml(path)?
    } else {
        Workcell::deserialize(toml::Value::Table(table)).map_err(|e| anyhow!("{}: {e}", path.display()))?
    };
    if !has_regions {
        return Err(anyhow!("{}: no regions: the cell needs at least one [[region]] table", path.display()));
    }
    Ok(cell)
}

/// A whole workcell, validated. A camera's `orientation`, as
/// `tandem-detector calibrate` writes it, is checked against its `look_at`.
pub fn load_workcell(path: &Path) -> Result<Workcell> {
    let cell = parse_cell(path)?;
    cell.validate().map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(cell)
}

/// The goal regions of a workcell file, in the robot base frame (the file's
/// `robot.base` places the robot in the workcell).
pub fn load_regions(path: &Path) -> Result<Vec<Region>> {
    let cell = parse_cell(path)?;
    validate_regions(&cell.region).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(cell.in_base_frame().region)
}
