//! `tandem eval`: the paper's experiment (Sec. VI) on the simulated workcell.
//! Runs trials of the four-pair assembly per system and prints Table I's
//! metrics as mean ± SD [SE], the paired differences between HIT-IT and
//! HIT-ITVT (over all trials, and over Table II's subset), and the per-trial
//! distribution of the frame-wise accuracies; `--table` prints Tables I and
//! II beside the paper's numbers instead.
//!
//! Data flow: workcell + thresholds + seed → `run_trial` per (system, trial),
//! spread over the cores → [`Report`] → stdout, `--json`, `--plots`.
//! [`stats`] holds the statistics, [`paper`] the paper's tables.
//!
//! Determinism: each trial's randomness comes from (seed, trial index) alone,
//! and results are gathered in a fixed order, so the same seed gives the same
//! bytes whatever the thread count.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};

use anyhow::{Context, Result, anyhow};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use tandem_shared::Thresholds;
use tandem_shared::robot::controller::System;
use tandem_shared::robot::workcell::Workcell;
use tandem_shared::sim::trial::{Trial, TrialMetrics, TrialSpec};
use tandem_shared::sim::world::run_trial;
use tandem_stats::descriptive::{Difference, Spread, Stat};

use crate::config::{load_thresholds, load_workcell};
use crate::plots;

mod paper;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SystemChoice {
    Coexistence,
    Cooperation,
    HitIt,
    HitItvt,
    All,
}

impl SystemChoice {
    fn systems(self) -> Vec<System> {
        match self {
            SystemChoice::Coexistence => vec![System::Coexistence],
            SystemChoice::Cooperation => vec![System::Cooperation],
            SystemChoice::HitIt => vec![System::HitIt],
            SystemChoice::HitItvt => vec![System::HitItvt],
            SystemChoice::All => System::ALL.to_vec(),
        }
    }
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Which system to evaluate.
    #[arg(long, value_enum, default_value = "all")]
    pub system: SystemChoice,
    /// Trials per system.
    #[arg(long, default_value_t = 10)]
    pub trials: u64,
    /// Seed of every random stream (human, robot, cameras, sensor).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Workcell file (TOML); defaults to the paper's layout.
    #[arg(long, value_name = "FILE")]
    pub cell: Option<PathBuf>,
    /// Thresholds (TOML); any left out keep the paper's values.
    #[arg(long, value_name = "T.toml")]
    pub thresholds: Option<PathBuf>,
    /// Write every trial's metrics and the summary as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Write SVG figures of each system's first trial into this folder.
    #[arg(long, value_name = "DIR")]
    pub plots: Option<PathBuf>,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Print Tables I and II in the paper's layout, beside the paper's numbers.
    #[arg(long)]
    pub table: bool,
}

/// The metrics of Table I and more, in print order: (name, label).
const METRICS: [(&str, &str); 19] = [
    ("completion_s", "completion time (s)"),
    ("robot_path_m", "robot path (m)"),
    ("human_path_m", "human path (m, fused wrist)"),
    ("true_human_path_m", "  the true wrist's (m)"),
    ("human_force_n", "human force (N)"),
    ("human_energy_j", "human energy (J)"),
    ("failures", "failures # (not assembled)"),
    ("abandoned", "  of which given up #"),
    ("hit_cap", "trials that hit the cap"),
    ("failure_recoveries", "failure recoveries #"),
    ("recoveries_assembled", "  of which assembled #"),
    ("abnormal", "abnormal # (false cooperation)"),
    ("abnormal_caught", "  caught before contact #"),
    ("abnormal_detected", "abnormal_detected events #"),
    ("help_refused", "  while help was asked #"),
    ("task_accuracy", "task accuracy (Fig. 8)"),
    ("task_accuracy_reach", "task accuracy (by reach)"),
    ("interaction_accuracy", "interaction accuracy"),
    ("verification_accuracy", "verification accuracy"),
];

/// The frame-wise accuracies, and the paper's showcased trial (Fig. 8).
const ACCURACIES: [(&str, Option<f64>); 4] = [
    ("task_accuracy", Some(0.900)),
    ("task_accuracy_reach", None),
    ("interaction_accuracy", Some(0.878)),
    ("verification_accuracy", Some(0.955)),
];

/// Metrics compared between HIT-IT and HIT-ITVT.
const COMPARED: [&str; 7] = [
    "completion_s",
    "robot_path_m",
    "human_path_m",
    "human_force_n",
    "human_energy_j",
    "failure_recoveries",
    "abnormal",
];

fn metric(m: &TrialMetrics, name: &str) -> Option<f64> {
    match name {
        "completion_s" => Some(m.completion_s),
        "robot_path_m" => Some(m.robot_path_m),
        "human_path_m" => Some(m.human_path_m),
        "true_human_path_m" => Some(m.true_human_path_m),
        "human_force_n" => Some(m.human_force_n),
        "human_energy_j" => Some(m.human_energy_j),
        "failures" => Some(m.failures as f64),
        "abandoned" => Some(m.abandoned as f64),
        "hit_cap" => Some(!m.finished as u8 as f64),
        "failure_recoveries" => m.failure_recoveries.map(f64::from),
        "recoveries_assembled" => m.recoveries_assembled.map(f64::from),
        "abnormal" => m.abnormal.map(f64::from),
        "abnormal_caught" => m.abnormal_caught.map(f64::from),
        "abnormal_detected" => m.abnormal_detected.map(f64::from),
        "help_refused" => m.help_refused.map(f64::from),
        "task_accuracy" => m.task_accuracy,
        "task_accuracy_reach" => m.task_accuracy_reach,
        "interaction_accuracy" => m.interaction_accuracy,
        "verification_accuracy" => m.verification_accuracy,
        _ => None,
    }
}

fn values<'a>(trials: impl IntoIterator<Item = &'a TrialMetrics>, name: &str) -> Vec<f64> {
    trials.into_iter().filter_map(|t| metric(t, name)).collect()
}

fn summarize<'a>(trials: impl IntoIterator<Item = &'a TrialMetrics> + Clone) -> BTreeMap<&'static str, Stat> {
    METRICS.iter().filter_map(|&(name, _)| Stat::of(&values(trials.clone(), name)).map(|s| (name, s))).collect()
}

/// Table II's subset of a system's trials: those with an abnormal event.
#[derive(Debug, Serialize)]
pub struct Subset {
    pub n: usize,
    pub summary: BTreeMap<&'static str, Stat>,
}

#[derive(Debug, Serialize)]
pub struct SystemReport {
    pub system: System,
    /// Every metric over all trials (mean, SD, SE).
    pub summary: BTreeMap<&'static str, Stat>,
    /// The same over the trials with at least one abnormal event (Table II;
    /// HIT systems only).
    pub abnormal_trials: Option<Subset>,
    /// Per-trial distribution of each frame-wise accuracy.
    pub accuracy: BTreeMap<&'static str, Spread>,
    pub trials: Vec<TrialMetrics>,
}

/// HIT-IT against HIT-ITVT: `HIT-IT − HIT-ITVT`.
#[derive(Debug, Serialize)]
pub struct Comparison {
    /// Paired by trial index (the same human, the same seed streams).
    pub paired: BTreeMap<&'static str, Difference>,
    /// Between the two systems' Table II subsets (Welch).
    pub abnormal_trials: BTreeMap<&'static str, Difference>,
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub seed: u64,
    pub trials_per_system: u64,
    pub thresholds: Thresholds,
    pub systems: Vec<SystemReport>,
    /// When both HIT systems ran.
    pub hit_it_minus_hit_itvt: Option<Comparison>,
}

pub fn run(args: &EvalArgs, out: &mut impl Write) -> Result<()> {
    if args.trials == 0 {
        return Err(anyhow!("--trials must be at least 1"));
    }
    let cell = match &args.cell {
        Some(path) => load_workcell(path)?,
        None => Workcell::default(),
    };
    let thresholds = load_thresholds(args.thresholds.as_deref())?;
    let systems = args.system.systems();
    let specs: Vec<TrialSpec> = systems
        .iter()
        .flat_map(|&system| {
            (0..args.trials).map(move |index| TrialSpec { system, seed: args.seed, index, record: index == 0 })
        })
        .collect();
    let trials = run_all(&cell, &thresholds, &specs, args.jobs)?;
    let report = report(args, thresholds, &systems, &trials);
    if args.table {
        paper::print_tables(&report, out)?;
    } else {
        print_summary(&report, out)?;
    }
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        std::fs::write(path, text + "\n").with_context(|| format!("{}: cannot write", path.display()))?;
    }
    if let Some(dir) = &args.plots {
        std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create", dir.display()))?;
        for trial in trials.iter().filter(|t| t.index == 0) {
            plots::write_trial(dir, trial, &cell)?;
        }
    }
    Ok(())
}

fn report(args: &EvalArgs, thresholds: Thresholds, systems: &[System], trials: &[Trial]) -> Report {
    let of = |system: System| trials.iter().filter(move |t| t.system == system).map(|t| &t.metrics);
    let abnormal = |system: System| of(system).filter(|m| m.abnormal.is_some_and(|a| a > 0));
    let reports = systems
        .iter()
        .map(|&system| {
            let hit = system.is_hit();
            let subset: Vec<&TrialMetrics> = abnormal(system).collect();
            SystemReport {
                system,
                summary: summarize(of(system)),
                abnormal_trials: hit.then(|| Subset { n: subset.len(), summary: summarize(subset.iter().copied()) }),
                accuracy: ACCURACIES
                    .iter()
                    .filter_map(|&(name, _)| Spread::of(&values(of(system), name)).map(|s| (name, s)))
                    .collect(),
                trials: of(system).cloned().collect(),
            }
        })
        .collect();
    let both = systems.contains(&System::HitIt) && systems.contains(&System::HitItvt);
    let comparison = both.then(|| Comparison {
        paired: COMPARED
            .iter()
            .filter_map(|&name| {
                Difference::paired(&values(of(System::HitIt), name), &values(of(System::HitItvt), name))
                    .map(|d| (name, d))
            })
            .collect(),
        abnormal_trials: COMPARED
            .iter()
            .filter_map(|&name| {
                let a = Stat::of(&values(abnormal(System::HitIt), name))?;
                let b = Stat::of(&values(abnormal(System::HitItvt), name))?;
                Some((name, Difference::welch(&a, &b)))
            })
            .collect(),
    });
    Report {
        seed: args.seed,
        trials_per_system: args.trials,
        thresholds,
        systems: reports,
        hit_it_minus_hit_itvt: comparison,
    }
}

/// Runs every trial, on `jobs` threads; results come back in `specs` order.
fn run_all(cell: &Workcell, thresholds: &Thresholds, specs: &[TrialSpec], jobs: Option<usize>) -> Result<Vec<Trial>> {
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get())).max(1);
    let bar = ProgressBar::new(specs.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{spinner} trials {pos}/{len} [{bar:30}] {elapsed_precise} eta {eta}")
            .expect("a valid template")
            .progress_chars("=> "),
    );
    if jobs == 1 {
        // No threads at all: this also runs where there are none (wasm32-wasip1).
        let trials = specs
            .iter()
            .map(|spec| {
                let trial = run_one(cell, thresholds, spec);
                bar.inc(1);
                trial
            })
            .collect();
        bar.finish_and_clear();
        return trials;
    }
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<Trial>>>> = Mutex::new((0..specs.len()).map(|_| None).collect());
    std::thread::scope(|scope| {
        for _ in 0..jobs.min(specs.len()) {
            scope.spawn(|| {
                loop {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(spec) = specs.get(i) else { break };
                    let trial = run_one(cell, thresholds, spec);
                    results.lock().expect("no worker panics")[i] = Some(trial);
                    bar.inc(1);
                }
            });
        }
    });
    bar.finish_and_clear();
    results.into_inner().expect("no worker panics").into_iter().map(|r| r.expect("every trial ran")).collect()
}

fn run_one(cell: &Workcell, thresholds: &Thresholds, spec: &TrialSpec) -> Result<Trial> {
    run_trial(cell, thresholds, spec).map_err(|e| anyhow!("{} trial {}: {e}", spec.system.as_str(), spec.index))
}

fn print_summary(report: &Report, out: &mut impl Write) -> Result<()> {
    const LABEL: usize = 34;
    const CELL: usize = 24;
    write!(out, "{:<LABEL$}", format!("metric (n = {}; mean ± SD [SE])", report.trials_per_system))?;
    for system in &report.systems {
        write!(out, "{:>CELL$}", system.system.as_str())?;
    }
    writeln!(out)?;
    for (name, label) in METRICS {
        write!(out, "{label:<LABEL$}")?;
        for system in &report.systems {
            let cell = match system.summary.get(name) {
                Some(s) if name.ends_with("accuracy") || name.starts_with("task_accuracy") => {
                    format!("{:.1}% ± {:.1} [{:.1}]", 100.0 * s.mean, 100.0 * s.sd, 100.0 * s.se)
                }
                Some(s) => format!("{:.2} ± {:.2} [{:.2}]", s.mean, s.sd, s.se),
                None => "N/A".to_owned(),
            };
            write!(out, "{cell:>CELL$}")?;
        }
        writeln!(out)?;
    }
    if let Some(c) = &report.hit_it_minus_hit_itvt {
        writeln!(out)?;
        writeln!(out, "HIT-IT − HIT-ITVT: paired by trial | over each system's trials with an abnormal event (Welch)")?;
        for name in COMPARED {
            let label = METRICS.iter().find(|(n, _)| *n == name).map_or(name, |(_, l)| l);
            let show = |d: Option<&Difference>| {
                d.map_or("N/A".to_owned(), |d| format!("{:+.2} ± {:.2} SE (t = {:.1})", d.mean, d.se, d.t))
            };
            writeln!(out, "{label:<LABEL$}{:>30}{:>32}", show(c.paired.get(name)), show(c.abnormal_trials.get(name)))?;
        }
    }
    writeln!(out)?;
    writeln!(out, "per-trial accuracy: median [IQR] p90 (the paper's showcased trial, Fig. 8)")?;
    for system in &report.systems {
        for (name, paper) in ACCURACIES {
            let Some(s) = system.accuracy.get(name) else { continue };
            let paper = paper.map_or(String::new(), |p| format!("  (paper {:.1}%)", 100.0 * p));
            writeln!(
                out,
                "{:<12}{name:<24}{:>6.1}% [{:.1}, {:.1}] {:.1}%{paper}",
                system.system.as_str(),
                100.0 * s.median,
                100.0 * s.q1,
                100.0 * s.q3,
                100.0 * s.p90
            )?;
        }
    }
    Ok(())
}
