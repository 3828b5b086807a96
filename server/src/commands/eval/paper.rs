//! `tandem eval --table`: the simulation's Tables I and II beside the
//! paper's (`tandem_shared::study::paper`), in the paper's layout.
//!
//! The paper's "±" are printed as they are; for the times, paths, forces
//! and energies they are standard deviations (see `stats.rs`), so the
//! simulation's are too.

use std::collections::BTreeMap;
use std::io::Write;

use anyhow::Result;
use tandem_shared::robot::controller::System;
use tandem_shared::study::paper::{self, Metric, Printed};
use tandem_stats::descriptive::Stat;

use super::Report;

/// A column of a table: its heading, the metric it reports, and the
/// paper's.
struct Column {
    heading: &'static str,
    metric: &'static str,
    paper: Metric,
}

const TABLE_I: [Column; 8] = [
    Column { heading: "Completion (s)", metric: "completion_s", paper: Metric::Completion },
    Column { heading: "R. Path (m)", metric: "robot_path_m", paper: Metric::RobotPath },
    Column { heading: "H. Path (m)", metric: "human_path_m", paper: Metric::HumanPath },
    Column { heading: "H. Force (N)", metric: "human_force_n", paper: Metric::HumanForce },
    Column { heading: "H. Energy (J)", metric: "human_energy_j", paper: Metric::HumanEnergy },
    Column { heading: "Failures #", metric: "failures", paper: Metric::Failures },
    Column { heading: "Recovery #", metric: "failure_recoveries", paper: Metric::Recoveries },
    Column { heading: "Abnormal #", metric: "abnormal", paper: Metric::Abnormal },
];

/// Table II's columns: Table I's but the failures (none in its trials).
fn table_ii_columns() -> Vec<&'static Column> {
    TABLE_I.iter().filter(|c| c.paper != Metric::Failures).collect()
}

const WIDTH: usize = 16;

fn cell(value: Option<String>) -> String {
    format!("{:>WIDTH$}", value.unwrap_or_else(|| "N/A".to_owned()))
}

fn simulated(stat: Option<&Stat>) -> Option<String> {
    stat.map(|s| format!("{:.2} ± {:.2}", s.mean, s.sd))
}

fn printed(p: Option<Printed>) -> Option<String> {
    p.map(|Printed { mean, pm }| match pm {
        Some(pm) => format!("{mean:.2} ± {pm:.2}"),
        None => format!("{mean:.2}"),
    })
}

fn header<'a>(out: &mut impl Write, columns: impl IntoIterator<Item = &'a Column>) -> Result<()> {
    write!(out, "{:<22}", "System")?;
    for c in columns {
        write!(out, "{:>WIDTH$}", c.heading)?;
    }
    writeln!(out)?;
    Ok(())
}

/// Prints Table I and Table II with the simulation's figures (mean ± SD)
/// beside the paper's.
pub fn print_tables(report: &Report, out: &mut impl Write) -> Result<()> {
    writeln!(out, "Table I (n = {} simulated trials per system; mean ± SD)", report.trials_per_system)?;
    header(out, &TABLE_I)?;
    for system in &report.systems {
        let paper: Vec<Option<Printed>> = TABLE_I.iter().map(|c| paper::table_i(system.system, c.paper)).collect();
        rows(out, system.system, &TABLE_I, &system.summary, &paper, None)?;
    }
    writeln!(out)?;
    writeln!(out, "Table II (trials with at least one abnormal event; mean ± SD)")?;
    header(out, table_ii_columns())?;
    for system in &report.systems {
        let (Some(paper_n), Some(subset)) = (paper::table_ii_n(system.system), &system.abnormal_trials) else {
            continue;
        };
        let paper: Vec<Option<Printed>> =
            table_ii_columns().iter().map(|c| paper::table_ii(system.system, c.paper)).collect();
        rows(out, system.system, table_ii_columns(), &subset.summary, &paper, Some((subset.n, paper_n)))?;
    }
    Ok(())
}

fn rows<'a>(
    out: &mut impl Write,
    system: System,
    columns: impl IntoIterator<Item = &'a Column>,
    summary: &BTreeMap<&'static str, Stat>,
    paper: &[Option<Printed>],
    counts: Option<(usize, usize)>,
) -> Result<()> {
    let (sim_label, paper_label) = match counts {
        Some((sim, paper)) => (format!("  simulated ({sim})"), format!("  paper ({paper})")),
        None => ("  simulated".to_owned(), "  paper".to_owned()),
    };
    writeln!(out, "{}", system.as_str())?;
    write!(out, "{sim_label:<22}")?;
    for c in columns {
        write!(out, "{}", cell(simulated(summary.get(c.metric))))?;
    }
    writeln!(out)?;
    write!(out, "{paper_label:<22}")?;
    for p in paper {
        write!(out, "{}", cell(printed(*p)))?;
    }
    writeln!(out)?;
    Ok(())
}
