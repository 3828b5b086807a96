//! `tandem study`: a study's folder. `new` writes its plan (`study.toml`,
//! `tandem_shared::study::plan`); `status` walks it with the trials the
//! folder's sessions recorded. Every command reads the plan through
//! [`load_plan`], whose errors are one line naming the file, the line and
//! the field.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use tandem_shared::protocol::trial::{LoggedMark, marked_trials};
use tandem_shared::robot::controller::System;
use tandem_shared::study::plan::{NewPlan, Order, Plan};
use tandem_shared::study::progress::{EndedTrial, Progress};

use crate::record::{self, IndexedSession};

/// The plan's file name in a study folder.
pub const PLAN_FILE: &str = "study.toml";

#[derive(Debug, clap::Args)]
pub struct StudyArgs {
    #[command(subcommand)]
    pub command: StudyCommand,
}

#[derive(Debug, clap::Subcommand)]
pub enum StudyCommand {
    /// Write a study's plan, DIR/study.toml: each participant's order of
    /// the systems, with the trials per system.
    New {
        dir: PathBuf,
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..=10_000))]
        participants: u32,
        /// The systems, comma-separated: coexistence, cooperation, hit-it, hit-itvt.
        #[arg(long, value_delimiter = ',', value_parser = crate::serve::parse_system,
              default_value = "coexistence,cooperation,hit-it,hit-itvt")]
        systems: Vec<System>,
        /// Trials per system.
        #[arg(long, value_parser = clap::value_parser!(u32).range(1..=1000))]
        trials: u32,
        /// balanced-latin (a Williams design), paper (HIT-IT against HIT-ITVT,
        /// the baselines first) or fixed (every participant the order given).
        #[arg(long, value_parser = order, default_value = "balanced-latin")]
        order: Order,
        /// The study's id (default: the folder's name).
        #[arg(long)]
        id: Option<String>,
    },
    /// Check a study's plan and print it (JSON).
    Show { dir: PathBuf },
    /// Where the study stands: its plan against the trials that the
    /// folder's sessions recorded (the next step, and every deviation).
    Status { dir: PathBuf },
}

fn order(name: &str) -> Result<Order, String> {
    name.parse().map_err(|_| "expected balanced-latin, paper or fixed".to_owned())
}

pub fn run(args: &StudyArgs, out: &mut impl Write) -> Result<()> {
    match &args.command {
        StudyCommand::New { dir, participants, systems, trials, order, id } => {
            let study = match id {
                Some(id) => id.clone(),
                None => dir.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default(),
            };
            let new = NewPlan {
                study,
                participants: *participants as usize,
                systems: systems.clone(),
                trials: *trials,
                order: *order,
            };
            let plan = Plan::new(&new).map_err(|e| anyhow!("{e}"))?;
            let path = write_plan(dir, &plan)?;
            writeln!(
                out,
                "{}: {} participants × {} systems × {} trials ({} trials), order {}",
                path.display(),
                plan.participants.len(),
                plan.systems.len(),
                plan.trials_per_system,
                plan.trial_count(),
                plan.order.as_str()
            )?;
        }
        StudyCommand::Show { dir } => {
            let plan = load_plan(dir)?;
            serde_json::to_writer_pretty(&mut *out, &plan)?;
            writeln!(out)?;
        }
        StudyCommand::Status { dir } => status(dir, out)?,
    }
    Ok(())
}

/// A trial that ended, and where it was recorded.
struct RecordedTrial {
    ended: EndedTrial,
    session: String,
    start_s: f64,
    /// Unix ms of its end: the order the plan is walked in.
    end_unix_ms: f64,
}

/// Prints where the study in `dir` stands (`tandem_shared::study::progress`
/// has the conventions). A session's trials are its marks, all its parts'
/// in order (a trial may end in a later part than it began); a trial's
/// system is the one its session began with, changed by every `set_system`
/// before the trial's start (none is taken while a trial is open); its
/// participant is the session's study, as corrected in its sidecar. A file
/// without a summary is left out, and said so: it needs `tandem sessions
/// repair`.
fn status(dir: &Path, out: &mut impl Write) -> Result<()> {
    let plan = load_plan(dir)?;
    let trials = recorded_trials(dir, out)?;
    let ended: Vec<EndedTrial> = trials.iter().map(|t| t.ended.clone()).collect();
    let progress = Progress::of(&plan, &ended);
    writeln!(out, "study {}: {} of {} trials ended", plan.study, progress.done(), plan.trial_count())?;
    match progress.next.and_then(|step| step.describe(&plan)) {
        Some(next) => writeln!(out, "next: {next}")?,
        None => writeln!(out, "next: none, every planned trial has ended")?,
    }
    for deviation in &progress.deviations {
        let trial = &trials[deviation.trial];
        let what = deviation.departure.describe(&plan, &trial.ended);
        writeln!(out, "deviation: {what} (session {}, trial at {:.1} s)", trial.session, trial.start_s)?;
    }
    for skipped in &progress.skipped {
        let participant = &plan.participants[skipped.participant];
        let system = participant.blocks[skipped.block].system.label();
        writeln!(out, "skipped: {} trials of {}'s {system} block, when it moved on", skipped.trials, participant.id)?;
    }
    Ok(())
}

/// Every ended trial of the sessions in `dir`, in the order they ended.
fn recorded_trials(dir: &Path, out: &mut impl Write) -> Result<Vec<RecordedTrial>> {
    let mut sessions: BTreeMap<String, Vec<IndexedSession>> = BTreeMap::new();
    for path in record::session_files(dir).with_context(|| format!("cannot list {}", dir.display()))? {
        let Some(mut indexed) = record::read_indexed(&path)? else {
            writeln!(out, "left out: {} has no summary (`tandem sessions repair` makes it whole)", path.display())?;
            continue;
        };
        let session = indexed.index.part.as_ref().map_or_else(|| indexed.info.id.clone(), |p| p.session.clone());
        let study = record::read_sidecar(&path)?.and_then(|s| s.current().cloned());
        if study.is_some() {
            indexed.info.study = study;
        }
        sessions.entry(session).or_default().push(indexed);
    }
    let mut trials = Vec::new();
    for (session, mut parts) in sessions {
        parts.sort_by_key(|p| p.index.part.as_ref().map_or(0, |part| part.number));
        let first = &parts[0];
        let started_unix_ms = first.info.started_unix_ms.unwrap_or(0) as f64;
        // The last part's study is the session's newest word.
        let participant =
            parts.last().and_then(|p| p.info.study.as_ref()).map_or(String::new(), |s| s.participant.clone());
        let marks: Vec<LoggedMark> = parts.iter().flat_map(|p| p.index.trials.iter().cloned()).collect();
        let switches: Vec<(f64, System)> = parts
            .iter()
            .flat_map(|p| &p.index.actions)
            .filter(|a| a.action.command == "set_system")
            .filter_map(|a| Some((a.session_s, a.action.detail.as_deref()?.parse().ok()?)))
            .collect();
        for trial in marked_trials(&marks) {
            let (Some(end_s), Some(outcome)) = (trial.end_s, trial.outcome) else { continue };
            let system = switches.iter().rev().find(|(at, _)| *at <= trial.start_s).map_or(first.system, |s| s.1);
            trials.push(RecordedTrial {
                ended: EndedTrial { participant: participant.clone(), system, outcome },
                session: session.clone(),
                start_s: trial.start_s,
                end_unix_ms: started_unix_ms + end_s * 1000.0,
            });
        }
    }
    trials.sort_by(|a, b| a.end_unix_ms.total_cmp(&b.end_unix_ms));
    Ok(trials)
}

/// Writes `dir/study.toml` (the folder is made; an existing plan is never
/// overwritten).
pub fn write_plan(dir: &Path, plan: &Plan) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot make {}", dir.display()))?;
    let path = dir.join(PLAN_FILE);
    let body = toml::to_string(plan).context("the plan does not serialise")?;
    let text = format!(
        "# A study's plan, written by `tandem study new` ({}). It may be edited by hand:\n\
         # `tandem study show` checks it. Each participant's blocks run in period order.\n\n{body}",
        env!("CARGO_PKG_VERSION")
    );
    let mut file =
        std::fs::OpenOptions::new().write(true).create_new(true).open(&path).map_err(|e| match e.kind() {
            std::io::ErrorKind::AlreadyExists => {
                anyhow!("{} exists: a study's plan is never overwritten", path.display())
            }
            _ => anyhow!("cannot write {}: {e}", path.display()),
        })?;
    file.write_all(text.as_bytes())
        .and_then(|()| file.sync_all())
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

/// Reads and checks `dir/study.toml`. An error is one line: the file, the
/// line and column when the parser knows them, the field's path, the problem.
pub fn load_plan(dir: &Path) -> Result<Plan> {
    let path = dir.join(PLAN_FILE);
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    parse_plan(&text).map_err(|e| anyhow!("{}{e}", path.display()))
}

/// The plan in `text`, checked; an error starts with `:line:column: ` when
/// the parser gives a place, else `: `.
pub fn parse_plan(text: &str) -> Result<Plan> {
    let plan: Plan = crate::config::parse_toml_fields(text)?;
    if let Err(e) = plan.check() {
        bail!(": {e}");
    }
    Ok(plan)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plan() -> Plan {
        let new = NewPlan {
            study: "dry-run".into(),
            participants: 4,
            systems: System::ALL.to_vec(),
            trials: 2,
            order: Order::BalancedLatin,
        };
        Plan::new(&new).unwrap()
    }

    #[test]
    fn a_written_plan_reads_back_the_same_and_is_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let path = write_plan(dir.path(), &plan()).unwrap();
        assert_eq!(load_plan(dir.path()).unwrap(), plan());
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("# A study's plan"), "{text}");
        assert!(text.contains("[[participant.block]]"), "{text}");
        let again = write_plan(dir.path(), &plan()).unwrap_err().to_string();
        assert!(again.contains("never overwritten"), "{again}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), text, "left as it was");
    }

    #[test]
    fn a_damaged_plan_is_one_line_naming_the_field() {
        let text = toml::to_string(&plan()).unwrap();
        let unknown = text.replacen("system = \"hit-it\"", "system = \"hit-itv\"", 1);
        let e = parse_plan(&unknown).unwrap_err().to_string();
        assert!(e.contains(".block[") && e.contains("].system: ") && e.contains("hit-itv"), "{e}");
        assert!(e.starts_with(':') && !e.contains('\n'), "{e}");
        let line: usize = e[1..].split(':').next().unwrap().parse().unwrap();
        assert!(unknown.lines().nth(line - 1).unwrap().contains("hit-itv"), "the line is the system's: {e}");
        let typo = text.replacen("trials_per_system", "trial_per_system", 1);
        let e = parse_plan(&typo).unwrap_err().to_string();
        assert!(e.contains("trial_per_system") && !e.contains('\n'), "{e}");
        let broken = text.replacen("sequence = 2", "sequence = [", 1);
        let e = parse_plan(&broken).unwrap_err().to_string();
        assert!(e.starts_with(':') && !e.contains('\n'), "{e}");
        let period = text.replacen("period = 2", "period = 5", 1);
        let e = parse_plan(&period).unwrap_err().to_string();
        assert!(e.starts_with(": participant[0].block[1].period: is 5"), "{e}");
    }
}
