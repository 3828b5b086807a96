//! The paper's Tables I and II (Sec. VI-D), as printed, and `tandem eval
//! --table`, which prints the simulation's figures beside them in the
//! paper's layout.
//!
//! The paper's "±" are printed as they are; for the times, paths, forces
//! and energies they are standard deviations (see `stats.rs`), so the
//! simulation's are too.

use std::collections::BTreeMap;
use std::io::Write;

use anyhow::Result;
use tandem_shared::robot::controller::System;
use tandem_stats::descriptive::Stat;

use super::Report;

/// One cell as the paper prints it: a mean, with its "±" if it has one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Printed(pub f64, pub Option<f64>);

/// A column of a table: its heading and the metric it reports.
struct Column {
    heading: &'static str,
    metric: &'static str,
}

const TABLE_I: [Column; 8] = [
    Column { heading: "Completion (s)", metric: "completion_s" },
    Column { heading: "R. Path (m)", metric: "robot_path_m" },
    Column { heading: "H. Path (m)", metric: "human_path_m" },
    Column { heading: "H. Force (N)", metric: "human_force_n" },
    Column { heading: "H. Energy (J)", metric: "human_energy_j" },
    Column { heading: "Failures #", metric: "failures" },
    Column { heading: "Recovery #", metric: "failure_recoveries" },
    Column { heading: "Abnormal #", metric: "abnormal" },
];

const NA: Option<Printed> = None;

/// Table I, one row per system in the order of `System::ALL`.
fn table_i(system: System) -> [Option<Printed>; 8] {
    let p = |m, pm| Some(Printed(m, Some(pm)));
    let bare = |m| Some(Printed(m, None));
    match system {
        System::Coexistence => [p(103.08, 8.50), p(2.96, 0.22), p(6.72, 1.86), NA, NA, bare(1.84), NA, NA],
        System::Cooperation => {
            [p(64.47, 11.73), p(1.79, 0.19), p(8.90, 3.23), p(9.42, 1.44), p(31.83, 7.53), bare(0.0), NA, NA]
        }
        System::HitIt => [
            p(171.12, 45.41),
            p(5.54, 1.82),
            p(12.50, 4.88),
            p(1.33, 0.69),
            p(13.39, 10.10),
            bare(0.0),
            p(1.61, 0.12),
            p(0.58, 0.11),
        ],
        System::HitItvt => [
            p(167.14, 33.52),
            p(5.15, 1.13),
            p(12.55, 4.36),
            p(1.03, 0.59),
            p(8.88, 7.21),
            bare(0.0),
            p(1.74, 0.13),
            p(0.86, 0.12),
        ],
    }
}

/// Table II's columns: Table I's but the failures (none in its trials).
fn table_ii_columns() -> Vec<&'static Column> {
    TABLE_I.iter().filter(|c| c.metric != "failures").collect()
}

/// Table II: the trials with at least one abnormal event (21 of HIT-IT's,
/// 33 of HIT-ITVT's).
fn table_ii(system: System) -> Option<(usize, [Printed; 7])> {
    let p = |m, pm| Printed(m, Some(pm));
    match system {
        System::HitIt => Some((
            21,
            [
                p(202.28, 38.63),
                p(6.71, 1.41),
                p(15.05, 4.86),
                p(1.72, 0.65),
                p(20.49, 9.54),
                p(1.62, 0.20),
                p(1.62, 0.13),
            ],
        )),
        System::HitItvt => Some((
            33,
            [
                p(178.17, 29.15),
                p(5.57, 0.98),
                p(13.68, 3.94),
                p(1.02, 0.57),
                p(9.25, 7.43),
                p(1.76, 0.16),
                p(1.48, 0.11),
            ],
        )),
        _ => None,
    }
}

const WIDTH: usize = 16;

fn cell(value: Option<String>) -> String {
    format!("{:>WIDTH$}", value.unwrap_or_else(|| "N/A".to_owned()))
}

fn simulated(stat: Option<&Stat>) -> Option<String> {
    stat.map(|s| format!("{:.2} ± {:.2}", s.mean, s.sd))
}

fn printed(p: Option<Printed>) -> Option<String> {
    p.map(|Printed(mean, pm)| match pm {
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
        rows(out, system.system, &TABLE_I, &system.summary, &table_i(system.system), None)?;
    }
    writeln!(out)?;
    writeln!(out, "Table II (trials with at least one abnormal event; mean ± SD)")?;
    header(out, table_ii_columns())?;
    for system in &report.systems {
        let (Some((paper_n, paper)), Some(subset)) = (table_ii(system.system), &system.abnormal_trials) else {
            continue;
        };
        let paper: Vec<Option<Printed>> = paper.iter().map(|p| Some(*p)).collect();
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
