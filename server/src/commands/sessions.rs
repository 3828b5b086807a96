//! `tandem sessions`: the recorded sessions of `tandem serve`.
//!
//! `list` (a folder), `show` (one file: duration, message counts per topic),
//! `repair` (rewrite a file cut short by a crash as a complete one),
//! `import` (a rosbag2 recording as a session: `import.rs`), `export`
//! (a session's inputs as a rosbag2 bag: `export.rs`).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result};

use tandem_shared::robot::workcell::Workcell;

use crate::config::{load_thresholds, load_topics, load_workcell};
use crate::record::{OnCollision, inspect, repair, session_files};

/// `sessions/session-imported-<bag name>.mcap`, the name kept to what the
/// sessions API accepts as an id.
fn default_import_path(bag: &std::path::Path) -> PathBuf {
    let stem = bag.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
    let stem: String = stem.chars().map(|c| if c.is_ascii_alphanumeric() || c == '-' { c } else { '_' }).collect();
    PathBuf::from("sessions").join(format!("session-imported-{stem}.mcap"))
}

#[derive(Debug, clap::Args)]
pub struct SessionsArgs {
    #[command(subcommand)]
    pub command: SessionsCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum SessionsCommand {
    /// Every session in a folder, newest first.
    List {
        #[arg(long, default_value = "sessions")]
        dir: PathBuf,
    },
    /// One session's metadata and message counts (JSON).
    Show { file: PathBuf },
    /// Recover a session cut short (the process was killed): every message
    /// before the damage, as a complete, indexed file.
    Repair {
        file: PathBuf,
        /// Where to write it; default FILE with `.repaired.mcap`.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Turn a rosbag2 recording (MCAP, CDR: sensor_msgs/JointState,
    /// geometry_msgs/WrenchStamped, one geometry_msgs/PointStamped wrist
    /// topic per camera) into a session that replays like a recorded one.
    Import {
        bag: PathBuf,
        /// The workcell (regions, cameras and their poses); default the paper's.
        #[arg(long, value_name = "CELL.toml")]
        cell: Option<PathBuf>,
        /// The topic names (joint_states, wrench, wrist with `{camera}`); default the UR driver's.
        #[arg(long, value_name = "TOPICS.toml")]
        topics: Option<PathBuf>,
        /// The thresholds to run the flow with; default the paper's.
        #[arg(long, value_name = "T.toml")]
        thresholds: Option<PathBuf>,
        /// Where to write the session; default `sessions/session-imported-<bag name>.mcap`.
        #[arg(long)]
        out: Option<PathBuf>,
        /// The longest session to write (s); later messages are left out, and counted.
        #[arg(long, value_name = "S", default_value_t = crate::import::DEFAULT_MAX_DURATION_S)]
        max_duration: f64,
    },
    /// Write a session's inputs (joint states, wrench, each camera's wrist
    /// points) as a rosbag2 bag of the messages `import` reads, for
    /// `ros2 bag play`.
    Export {
        file: PathBuf,
        /// The bag's folder, created (never overwritten): `DIR/metadata.yaml` and `DIR/DIR_0.mcap`.
        #[arg(long, value_name = "DIR")]
        rosbag2: PathBuf,
        /// The topic names (joint_states, wrench, wrist with `{camera}`); default the UR driver's.
        #[arg(long, value_name = "TOPICS.toml")]
        topics: Option<PathBuf>,
    },
}

pub fn run(args: &SessionsArgs, out: &mut impl Write) -> Result<()> {
    match &args.command {
        SessionsCommand::List { dir } => {
            let files =
                session_files(dir).with_context(|| format!("cannot read the sessions folder {}", dir.display()))?;
            writeln!(out, "{:<28} {:>10} {:>12} {:>9}  complete", "id", "seconds", "bytes", "messages")?;
            for file in files {
                let info = inspect(&file)?;
                let messages: u64 = info.counts.values().sum();
                let complete = if info.complete { "yes" } else { "no (repair it)" };
                writeln!(
                    out,
                    "{:<28} {:>10.1} {:>12} {:>9}  {complete}",
                    info.id, info.duration_s, info.size_bytes, messages
                )?;
            }
        }
        SessionsCommand::Show { file } => {
            writeln!(out, "{}", serde_json::to_string_pretty(&inspect(file)?)?)?;
        }
        SessionsCommand::Repair { file, out: target } => {
            let target = target.clone().unwrap_or_else(|| file.with_extension("repaired.mcap"));
            let kept = repair(file, &target)?;
            writeln!(out, "{}: {kept} messages recovered into {}", file.display(), target.display())?;
        }
        SessionsCommand::Import { bag, cell, topics, thresholds, out: target, max_duration } => {
            let cell = match cell {
                Some(path) => load_workcell(path)?,
                None => Workcell::default(),
            };
            let topics = load_topics(topics.as_deref())?;
            let thresholds = load_thresholds(thresholds.as_deref())?;
            // A name the user gave is never overwritten; a default one that
            // is taken (two bags that sanitise alike) gets a suffix.
            let on_collision = if target.is_some() { OnCollision::Refuse } else { OnCollision::Suffix };
            let target = target.clone().unwrap_or_else(|| default_import_path(bag));
            if let Some(folder) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
                std::fs::create_dir_all(folder).with_context(|| format!("cannot create {}", folder.display()))?;
            }
            let done = crate::import::import(bag, &target, on_collision, &cell, &topics, thresholds, *max_duration)?;
            writeln!(
                out,
                "{}: {} messages, {:.1} s → {} ({} frames, {} events)",
                bag.display(),
                done.messages,
                done.duration_s,
                done.path.display(),
                done.frames,
                done.events
            )?;
            let skipped = done.skipped;
            if skipped.total() > 0 {
                writeln!(
                    out,
                    "skipped {} messages: {} stamped more than {} s outside the bag's receive times, \
                     {} beyond --max-duration {max_duration} s, {} more than {} s out of order",
                    skipped.total(),
                    skipped.outside_bag,
                    crate::import::STAMP_SLACK_S,
                    skipped.beyond_max_duration,
                    skipped.late,
                    crate::import::REORDER_S
                )?;
            }
        }
        SessionsCommand::Export { file, rosbag2, topics } => {
            let topics = load_topics(topics.as_deref())?;
            let done = crate::export::export_rosbag2(file, rosbag2, &topics)?;
            let messages: u64 = done.counts.values().sum();
            writeln!(
                out,
                "{}: {messages} messages, {:.1} s → {} ({})",
                file.display(),
                done.duration_s,
                done.bag.display(),
                done.file.display()
            )?;
            for (topic, count) in &done.counts {
                writeln!(out, "  {topic}: {count}")?;
            }
        }
    }
    Ok(())
}
