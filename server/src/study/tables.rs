//! A report's tables as text, one place for every cell: the Markdown of
//! `tandem study report` and the Study page's `study_tables`
//! (`tandem_shared::protocol::tables`) are both made from
//! [`report_tables`], so that the page shows what the report prints.
//!
//! Figures: means and spreads to 2 decimals, test statistics to 3 and p to
//! 4 (as the paper prints them); a statistic that could not be computed
//! says why.

use std::collections::BTreeMap;

use anyhow::Result;
use tandem_shared::protocol::tables::{ParticipantLine, ReportRow, ReportTable, StripPlot, StripPoint, StudyTables};
use tandem_shared::robot::controller::System;
use tandem_shared::study::paper;
use tandem_stats::Wilcoxon;

use super::report::{Comparison, METRICS, Report, SystemColumn, Tested};

/// Whether the tables show the paper's figures beside the study's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Beside {
    Nothing,
    /// `--paper`: Tables I to III's cells from `tandem_shared::study::paper`.
    Paper,
}

/// The report's tables, in print order.
pub fn report_tables(report: &Report, beside: Beside) -> Vec<ReportTable> {
    let mut tables = Vec::new();
    let table_i = |s: System, m: paper::Metric| (beside == Beside::Paper).then(|| paper::table_i(s, m));
    tables.push(metric_table(
        "Table I: each system's valid trials, mean ± SD",
        &report.table_i,
        &paper::table_i_n,
        &table_i,
    ));
    let table_ii = |s: System, m: paper::Metric| (beside == Beside::Paper).then(|| paper::table_ii(s, m));
    tables.push(metric_table(
        "Table II: the HIT systems' valid trials with an abnormal event, mean ± SD",
        &report.table_ii,
        &paper::table_ii_n,
        &table_ii,
    ));
    tables.push(ReportTable {
        title: "Exclusions".into(),
        note: None,
        columns: ["participant", "system", "participant's trial", "session", "reason"].map(String::from).into(),
        rows: report
            .exclusions
            .iter()
            .map(|e| {
                row([
                    e.participant.clone(),
                    e.system.label().into(),
                    e.trial_in_study.to_string(),
                    e.session.clone(),
                    e.reason.clone(),
                ])
            })
            .collect(),
    });
    tables.push(comparisons_table(
        "Paired comparisons, a − b".into(),
        "Per-participant means: paired t-test and Wilcoxon signed-rank test. Mixed model: \
         metric ~ system + (1 | participant), REML, Satterthwaite df.",
        &report.comparisons,
        &|metric| METRICS.iter().find(|m| m.column == metric).map_or(metric.to_owned(), |m| m.label.to_owned()),
    ));
    for table in &report.table_iii {
        // The paper's Table III beside the post survey whose constructs are its.
        let with_paper =
            beside == Beside::Paper && table.constructs.iter().any(|c| paper::TABLE_III.contains(&c.as_str()));
        let mut columns = vec!["construct".to_owned()];
        for c in &table.columns {
            columns.push(c.system.label().into());
            if with_paper {
                columns.push("paper (n = 10)".into());
            }
        }
        let rows = table
            .constructs
            .iter()
            .map(|construct| {
                let mut cells = vec![construct.clone()];
                for c in &table.columns {
                    cells.push(match c.constructs.get(construct) {
                        Some(s) => format!("{:.2} ± {:.2} (n = {})", s.mean, s.se, s.n),
                        None => "N/A".into(),
                    });
                    if with_paper {
                        cells.push(printed(paper::table_iii(c.system, construct)));
                    }
                }
                ReportRow { cells, trial: None }
            })
            .collect();
        let name = format!("{} ({})", table.title, table.questionnaire);
        tables.push(ReportTable {
            title: format!("Table III: {name}, each participant's score, mean ± SE"),
            note: None,
            columns,
            rows,
        });
        tables.push(comparisons_table(
            format!("Table III: {name}, paired comparisons, a − b"),
            "As above, on the scores.",
            &table.comparisons,
            &|c| c.to_owned(),
        ));
    }
    for table in &report.presurveys {
        let rows = table
            .order
            .iter()
            .filter_map(|c| Some((c, table.constructs.get(c)?)))
            .map(|(c, s)| row([c.clone(), format!("{:.2} ± {:.2} (n = {})", s.mean, s.se, s.n)]))
            .collect();
        tables.push(ReportTable {
            title: format!("Presurvey ({}), mean ± SE", table.questionnaire),
            note: None,
            columns: ["construct", "mean ± SE"].map(String::from).into(),
            rows,
        });
        tables.push(ReportTable {
            title: format!("Presurvey ({}), constructs compared within participants", table.questionnaire),
            note: None,
            columns: ["a − b", "participants", "Wilcoxon"].map(String::from).into(),
            rows: table
                .tests
                .iter()
                .map(|t| row([format!("{} − {}", t.a, t.b), t.participants.to_string(), wilcoxon_cell(&t.wilcoxon)]))
                .collect(),
        });
    }
    tables
}

/// The Study page's message: the report's tables, a strip plot per metric
/// and the trial list.
pub fn study_tables(report: &Report) -> StudyTables {
    let trial_list = ReportTable {
        title: "Trials".into(),
        note: Some("In the order they ended; a row opens the trial's replay at its start.".into()),
        columns: ["participant", "system", "trial", "of the participant", "valid", "completion (s)", "abnormal #"]
            .map(String::from)
            .into(),
        rows: report
            .trials
            .iter()
            .map(|t| ReportRow {
                cells: vec![
                    t.participant.clone(),
                    t.system.label().into(),
                    t.trial_in_system.to_string(),
                    t.trial_in_study.to_string(),
                    t.invalid_reason.as_ref().map_or("yes".into(), |why| format!("no: {why}")),
                    format!("{:.2}", t.metrics.completion_s),
                    t.metrics.abnormal.map_or("N/A".into(), |a| a.to_string()),
                ],
                trial: Some(t.replay.clone()),
            })
            .collect(),
    };
    // The plan: each participant's order of systems, and their trials so far.
    let plan = ReportTable {
        title: "The plan".into(),
        note: Some("Each participant's sequence and order of systems, and their trials so far.".into()),
        columns: ["participant", "sequence", "order", "valid trials", "invalid trials"].map(String::from).into(),
        rows: report
            .participants
            .iter()
            .map(|p| {
                row([
                    p.participant.clone(),
                    p.sequence.map_or("NA".into(), |s| s.to_string()),
                    p.order.iter().map(|s| s.label()).collect::<Vec<_>>().join(" → "),
                    p.valid_trials.to_string(),
                    p.invalid_trials.to_string(),
                ])
            })
            .collect(),
    };
    let mut tables = vec![plan];
    tables.extend(report_tables(report, Beside::Nothing));
    StudyTables {
        study: report.study.clone(),
        trials: report.trials.len() as u32,
        valid: report.trials.iter().filter(|t| t.valid).count() as u32,
        error: None,
        tables,
        plots: METRICS.iter().map(|metric| strip_plot(report, metric)).filter(|p| !p.points.is_empty()).collect(),
        trial_list,
    }
}

fn strip_plot(report: &Report, metric: &super::report::Metric) -> StripPlot {
    let valid = || report.trials.iter().filter(|t| t.valid);
    let systems: Vec<System> = report
        .systems
        .iter()
        .copied()
        .filter(|s| valid().any(|t| t.system == *s && (metric.of)(&t.metrics).is_some()))
        .collect();
    let points: Vec<StripPoint> = valid()
        .filter_map(|t| {
            Some(StripPoint {
                participant: t.participant.clone(),
                system: t.system,
                value: (metric.of)(&t.metrics)?,
                trial: t.replay.clone(),
            })
        })
        .collect();
    let mut sums: BTreeMap<&str, Vec<(f64, u32)>> = BTreeMap::new();
    for p in &points {
        let Some(strip) = systems.iter().position(|s| *s == p.system) else { continue };
        let line = sums.entry(&p.participant).or_insert_with(|| vec![(0.0, 0); systems.len()]);
        line[strip].0 += p.value;
        line[strip].1 += 1;
    }
    let participants = sums
        .into_iter()
        .map(|(participant, line)| ParticipantLine {
            participant: participant.to_owned(),
            means: line.into_iter().map(|(sum, n)| (n > 0).then(|| sum / f64::from(n))).collect(),
        })
        .collect();
    StripPlot { metric: metric.column.into(), label: metric.label.into(), systems, points, participants }
}

/// Prints the report as Markdown: its counts, then every table.
pub fn write_markdown(report: &Report, beside: Beside, out: &mut impl std::io::Write) -> Result<()> {
    let valid = report.trials.iter().filter(|t| t.valid).count();
    writeln!(out, "# Study {}: report (tandem {})\n", report.study, report.tandem_version)?;
    writeln!(out, "{} trials recorded, {valid} valid, {} excluded.\n", report.trials.len(), report.exclusions.len())?;
    for file in &report.left_out {
        writeln!(out, "Left out: {file} has no summary (`tandem sessions repair` makes it whole).\n")?;
    }
    for table in report_tables(report, beside) {
        writeln!(out, "## {}\n", table.title)?;
        if let Some(note) = &table.note {
            writeln!(out, "{note}\n")?;
        }
        if table.rows.is_empty() {
            writeln!(out, "None.\n")?;
            continue;
        }
        writeln!(out, "| {} |", table.columns.join(" | "))?;
        writeln!(out, "|{}", "---|".repeat(table.columns.len()))?;
        for row in &table.rows {
            writeln!(out, "| {} |", row.cells.join(" | "))?;
        }
        writeln!(out)?;
    }
    for why in &report.answers_left_out {
        writeln!(out, "Left out: the answer {why}\n")?;
    }
    Ok(())
}

fn row<const N: usize>(cells: [String; N]) -> ReportRow {
    ReportRow { cells: cells.into(), trial: None }
}

fn wilcoxon_cell(w: &Tested<Wilcoxon>) -> String {
    match w {
        Tested::Ran(w) => format!(
            "W = {}, p = {:.4} ({})",
            w.statistic,
            w.p,
            match w.method {
                tandem_stats::WilcoxonMethod::Exact => "exact",
                tandem_stats::WilcoxonMethod::Normal => "normal",
            }
        ),
        Tested::Not { not_computed } => format!("not computed: {not_computed}"),
    }
}

fn comparisons_table(
    title: String,
    note: &str,
    comparisons: &[Comparison],
    label: &dyn Fn(&str) -> String,
) -> ReportTable {
    let rows = comparisons
        .iter()
        .map(|c| {
            let t = match &c.paired_t {
                Tested::Ran(t) => format!("{:+.3}, t({}) = {:.3}, p = {:.4}", t.mean_difference, t.df, t.t, t.p),
                Tested::Not { not_computed } => format!("not computed: {not_computed}"),
            };
            let m = match &c.mixed_model {
                Tested::Ran(m) => format!(
                    "{:+.3} ± {:.3}, t({:.2}) = {:.3}, p = {:.4}{}",
                    m.test.estimate,
                    m.test.se,
                    m.test.df,
                    m.test.t,
                    m.test.p,
                    if m.singular { ", singular fit" } else { "" }
                ),
                Tested::Not { not_computed } => format!("not computed: {not_computed}"),
            };
            row([
                label(&c.metric),
                format!("{} − {}", c.a.label(), c.b.label()),
                c.participants.to_string(),
                t,
                wilcoxon_cell(&c.wilcoxon),
                m,
            ])
        })
        .collect();
    ReportTable {
        title,
        note: Some(note.into()),
        columns: ["measure", "a − b", "participants", "paired t", "Wilcoxon", "mixed model"].map(String::from).into(),
        rows,
    }
}

/// The paper's cell: `Some` with `--paper` (its figure, or N/A).
type PaperCell<'a, K> = &'a dyn Fn(System, K) -> Option<Option<paper::Printed>>;

fn printed(p: Option<paper::Printed>) -> String {
    match p {
        Some(paper::Printed { mean, pm: Some(pm) }) => format!("{mean:.2} ± {pm:.2}"),
        Some(paper::Printed { mean, pm: None }) => format!("{mean:.2}"),
        None => "N/A".into(),
    }
}

/// A table of metrics by system; with the paper's cells, a paper column
/// after each system's (headed with the paper's n where it gives one).
fn metric_table(
    title: &str,
    columns: &[SystemColumn],
    paper_n: &dyn Fn(System) -> Option<usize>,
    paper: PaperCell<'_, paper::Metric>,
) -> ReportTable {
    let with_paper = paper(System::default(), paper::Metric::Completion).is_some();
    let mut head = vec!["metric".to_owned()];
    for c in columns {
        head.push(format!("{} (n = {})", c.system.label(), c.n));
        if with_paper {
            head.push(format!("paper{}", paper_n(c.system).map_or(String::new(), |n| format!(" (n = {n})"))));
        }
    }
    let rows = METRICS
        .iter()
        .map(|metric| {
            let mut cells = vec![metric.label.to_owned()];
            for c in columns {
                cells.push(match c.metrics.get(metric.column) {
                    Some(s) => format!("{:.2} ± {:.2}", s.mean, s.sd),
                    None => "N/A".into(),
                });
                if let Some(cell) = paper(c.system, metric.paper) {
                    cells.push(printed(cell));
                }
            }
            ReportRow { cells, trial: None }
        })
        .collect();
    ReportTable { title: title.into(), note: None, columns: head, rows }
}
