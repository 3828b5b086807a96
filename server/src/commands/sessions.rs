//! `tandem sessions`: the recorded sessions of `tandem serve`.
//!
//! `list` (a folder), `show` (one file: duration, message counts per topic),
//! `repair` (rewrite a file cut short by a crash as a complete one).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result, anyhow};

use crate::record::{inspect, repair, session_files};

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
            if &target == file {
                return Err(anyhow!("--out must differ from the damaged file"));
            }
            let kept = repair(file, &target)?;
            writeln!(out, "{}: {kept} messages recovered into {}", file.display(), target.display())?;
        }
    }
    Ok(())
}
