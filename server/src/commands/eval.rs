//! `tandem eval`: the paper's experiment (Sec. VI) on the simulated workcell.
//! Runs trials of the four-pair assembly per system and prints Table I's
//! metrics as mean ± standard error, plus frame-wise intention accuracy.
//!
//! Data flow: workcell + thresholds + seed → `run_trial` per (system, trial),
//! spread over the cores → summary on stdout, `--json`, `--plots`.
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
use tandem_shared::sim::trial::{Trial, TrialMetrics, TrialSpec, run_trial};

use crate::config::{load_thresholds, load_workcell};
use crate::plots;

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
}

/// Mean and standard error of one metric over trials.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Stat {
    pub mean: f64,
    /// Standard error of the mean (sample standard deviation / √n).
    pub se: f64,
    pub n: usize,
}

impl Stat {
    fn of(values: &[f64]) -> Option<Stat> {
        let n = values.len();
        if n == 0 {
            return None;
        }
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = if n > 1 { values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64 } else { 0.0 };
        Some(Stat { mean, se: (var / n as f64).sqrt(), n })
    }
}

/// The metrics of Table I, plus accuracies, in print order.
const METRICS: [(&str, &str); 14] = [
    ("completion_s", "completion time (s)"),
    ("robot_path_m", "robot path (m)"),
    ("human_path_m", "human path (m)"),
    ("human_force_n", "human force (N)"),
    ("human_energy_j", "human energy (J)"),
    ("failures", "failures #"),
    ("abandoned", "  of which given up #"),
    ("failure_recoveries", "failure recoveries #"),
    ("abnormal", "abnormal #"),
    ("abnormal_detected", "abnormal caught by VT #"),
    ("task_accuracy", "task intention accuracy"),
    ("interaction_accuracy", "interaction intention accuracy"),
    ("verification_accuracy", "verification intention accuracy"),
    ("finished", "trials finished"),
];

fn metric(m: &TrialMetrics, name: &str) -> Option<f64> {
    match name {
        "completion_s" => Some(m.completion_s),
        "robot_path_m" => Some(m.robot_path_m),
        "human_path_m" => Some(m.human_path_m),
        "human_force_n" => Some(m.human_force_n),
        "human_energy_j" => Some(m.human_energy_j),
        "failures" => Some(m.failures as f64),
        "abandoned" => Some(m.abandoned as f64),
        "failure_recoveries" => m.failure_recoveries.map(f64::from),
        "abnormal" => m.abnormal.map(f64::from),
        "abnormal_detected" => m.abnormal_detected.map(f64::from),
        "task_accuracy" => m.task_accuracy,
        "interaction_accuracy" => m.interaction_accuracy,
        "verification_accuracy" => m.verification_accuracy,
        "finished" => Some(m.finished as u8 as f64),
        _ => None,
    }
}

#[derive(Debug, Serialize)]
struct SystemReport {
    system: System,
    summary: BTreeMap<&'static str, Stat>,
    trials: Vec<TrialMetrics>,
}

#[derive(Debug, Serialize)]
struct Report {
    seed: u64,
    trials_per_system: u64,
    thresholds: Thresholds,
    systems: Vec<SystemReport>,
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

    let mut report = Report { seed: args.seed, trials_per_system: args.trials, thresholds, systems: Vec::new() };
    for &system in &systems {
        let of_system: Vec<&Trial> = trials.iter().filter(|t| t.system == system).collect();
        let summary = METRICS
            .iter()
            .filter_map(|&(name, _)| {
                let values: Vec<f64> = of_system.iter().filter_map(|t| metric(&t.metrics, name)).collect();
                Stat::of(&values).map(|s| (name, s))
            })
            .collect();
        report.systems.push(SystemReport {
            system,
            summary,
            trials: of_system.iter().map(|t| t.metrics.clone()).collect(),
        });
    }
    print_table(&report, out)?;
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

fn print_table(report: &Report, out: &mut impl Write) -> Result<()> {
    write!(out, "{:<34}", format!("metric (n = {} per system)", report.trials_per_system))?;
    for system in &report.systems {
        write!(out, "{:>20}", system.system.as_str())?;
    }
    writeln!(out)?;
    for (name, label) in METRICS {
        write!(out, "{label:<34}")?;
        for system in &report.systems {
            let cell = match system.summary.get(name) {
                Some(s) if name.ends_with("accuracy") => format!("{:.1}% ± {:.1}", 100.0 * s.mean, 100.0 * s.se),
                Some(s) => format!("{:.2} ± {:.2}", s.mean, s.se),
                None => "N/A".to_owned(),
            };
            write!(out, "{cell:>20}")?;
        }
        writeln!(out)?;
    }
    Ok(())
}
