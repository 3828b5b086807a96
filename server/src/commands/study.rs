//! `tandem study`: a study's folder (`crate::study`). `new` writes its plan
//! (`study.toml`, `tandem_shared::study::plan`); `status` walks it with the
//! trials the folder's sessions recorded. Every command reads the plan
//! through [`load_plan`], whose errors are one line naming the file, the
//! line and the field.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Result, anyhow};
use tandem_shared::robot::controller::System;
use tandem_shared::study::plan::{NewPlan, Order, Plan};
use tandem_shared::study::progress::{EndedTrial, Progress};
use tandem_shared::study::questionnaire::{self, Questionnaire};

use crate::study::export::TableFormat;
use crate::study::tables::Beside;
use crate::study::{Measure, RecordedTrials, load_plan, recorded_trials, write_plan};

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
        /// The questionnaires, comma-separated: presurvey (the paper's),
        /// paper (its post-interaction survey, Table III), nasa-tlx (raw,
        /// after each block too), or none. Each is written out in full, to
        /// be edited.
        #[arg(long, value_delimiter = ',', default_value = "presurvey,paper")]
        questionnaires: Vec<String>,
    },
    /// Check a study's plan and print it (JSON).
    Show { dir: PathBuf },
    /// Where the study stands: its plan against the trials that the
    /// folder's sessions recorded (the next step, and every deviation).
    Status { dir: PathBuf },
    /// The study's tables and statistics from its recordings: Table I and
    /// II per system, the exclusions, and the paired comparisons (paired t,
    /// Wilcoxon, a mixed model). md and json print; csv and parquet write the tables
    /// and their data dictionary (datapackage.json) into --out.
    Report {
        dir: PathBuf,
        #[arg(long, value_enum, default_value = "md")]
        format: ReportFormat,
        /// Where csv writes its files (default: DIR/report).
        #[arg(long, value_name = "DIR")]
        out: Option<PathBuf>,
        /// md: show the paper's figures beside each table's (Tables I to
        /// III, as `tandem eval --table` does).
        #[arg(long)]
        paper: bool,
    },
    /// Run the plan's remaining trials on the simulated workcell, through
    /// `tandem serve --study DIR` driven as the UI drives it, each
    /// participant a simulated person of their own, as fast as the machine
    /// allows: a dry run of the protocol and the analysis.
    Simulate {
        dir: PathBuf,
        /// The simulated study's seed: each participant's person and trials
        /// derive from it and their id.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Run the plan R times instead, with seeds S, S+1, …, each in a
        /// folder of its own (DIR/repeats/seed-S), and print how often each
        /// paired comparison of the report came out significant.
        #[arg(long, value_name = "R", value_parser = clap::value_parser!(u32).range(1..=1000))]
        repeat: Option<u32>,
        /// The significance level the repeats count against.
        #[arg(long, default_value_t = 0.05, requires = "repeat")]
        alpha: f64,
        /// Keep each repeat's folder (its sessions) after its report.
        #[arg(long, requires = "repeat")]
        keep: bool,
        /// Hold each trial open until this much of its simulated time has
        /// passed, the human idle once done (the paper's trials took about
        /// 3 minutes): a dry run of a study's recordings and report at its
        /// real size. The trials' figures then count the idle time too.
        #[arg(long, value_name = "S", value_parser = trial_s)]
        trial_s: Option<f64>,
    },
}

fn trial_s(text: &str) -> Result<f64, String> {
    let s: f64 = text.parse().map_err(|e| format!("{e}"))?;
    if (1.0..=900.0).contains(&s) { Ok(s) } else { Err(format!("{s} is outside 1..=900 s")) }
}

/// What `tandem study report` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ReportFormat {
    Md,
    Json,
    Csv,
    Parquet,
}

/// The named questionnaires (`none` alone: none).
fn questionnaire_bank(names: &[String]) -> Result<Vec<Questionnaire>> {
    if names == ["none"] {
        return Ok(Vec::new());
    }
    names
        .iter()
        .map(|name| {
            questionnaire::named(name).ok_or_else(|| {
                anyhow!("--questionnaires: {name:?} is none of {}, or none", questionnaire::NAMED.join(", "))
            })
        })
        .collect()
}

fn order(name: &str) -> Result<Order, String> {
    name.parse().map_err(|_| "expected balanced-latin, paper or fixed".to_owned())
}

pub fn run(args: &StudyArgs, out: &mut impl Write) -> Result<()> {
    match &args.command {
        StudyCommand::New { dir, participants, systems, trials, order, id, questionnaires } => {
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
                questionnaires: questionnaire_bank(questionnaires)?,
            };
            let plan = Plan::new(&new).map_err(|e| match id {
                None if e.field == "study" => {
                    anyhow!("the folder's name {:?} is no study id ({}): give one with --id", new.study, e.problem)
                }
                _ => anyhow!("{e}"),
            })?;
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
        StudyCommand::Report { dir, format, out: folder, paper } => {
            let report = crate::study::report::report(dir)?;
            match format {
                ReportFormat::Md => {
                    let beside = if *paper { Beside::Paper } else { Beside::Nothing };
                    crate::study::tables::write_markdown(&report, beside, out)?;
                }
                ReportFormat::Json => {
                    serde_json::to_writer_pretty(&mut *out, &report)?;
                    writeln!(out)?;
                }
                ReportFormat::Csv | ReportFormat::Parquet => {
                    let folder = folder.clone().unwrap_or_else(|| dir.join("report"));
                    let tables = if *format == ReportFormat::Csv { TableFormat::Csv } else { TableFormat::Parquet };
                    for file in crate::study::export::write_package(&report, tables, &folder)? {
                        writeln!(out, "{}", file.display())?;
                    }
                }
            }
        }
        StudyCommand::Simulate { dir, seed, repeat: None, trial_s, .. } => {
            super::simulate::run(dir, *seed, *trial_s, out)?
        }
        StudyCommand::Simulate { dir, seed, repeat: Some(repeats), alpha, keep, trial_s } => {
            let repeats = super::power::Repeats {
                dir,
                seed: *seed,
                repeats: *repeats,
                alpha: *alpha,
                keep: *keep,
                trial_s: *trial_s,
            };
            super::power::run(&repeats, out)?;
        }
    }
    Ok(())
}

/// Prints where the study in `dir` stands (`crate::study` says how the
/// folder's trials are read, `tandem_shared::study::progress` how the plan
/// is walked).
fn status(dir: &Path, out: &mut impl Write) -> Result<()> {
    let plan = load_plan(dir)?;
    let RecordedTrials { trials, left_out } = recorded_trials(dir, Measure::Marks)?;
    for path in left_out {
        writeln!(out, "left out: {} has no summary (`tandem sessions repair` makes it whole)", path.display())?;
    }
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
