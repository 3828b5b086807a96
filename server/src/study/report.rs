//! `tandem study report`: a study's tables and their statistics, from its
//! folder's recordings (paper Sec. V-A to V-C).
//!
//! - **Trials.** Every trial the folder's sessions recorded
//!   ([`super::recorded_trials`]), with Table I's figures from its
//!   recording (`tandem_shared::session::metrics`).
//! - **Exclusions.** A trial ended `invalid` is out of every figure, and
//!   listed with its reason; so is a trial of a participant the plan does
//!   not name.
//! - **Table I**: per system, each metric's mean ± SD and n over the valid
//!   trials. **Table II**: the same for the HIT systems over their valid
//!   trials with at least one abnormal event.
//! - **Paired comparisons**, each pair of the plan's systems, per metric:
//!   - each participant's mean over their valid trials under each system,
//!     a paired t-test and a Wilcoxon signed-rank test of `a − b` over the
//!     participants with both (`tandem_stats` pins the variants);
//!   - a linear mixed model of the trials, `metric ~ system + (1 |
//!     participant)`, REML, with treatment coding on the plan's first
//!     system; each pair is the contrast `β_a − β_b` with Satterthwaite's
//!     degrees of freedom. A singular fit says so.
//!
//! - **Table III**, per after-block questionnaire: each participant's
//!   score on each construct after each block (the mean of its items,
//!   reverse-coded ones reversed: `tandem_shared::study::questionnaire`),
//!   mean ± SE over participants as the paper prints it; every pair of
//!   systems tested on the scores as above (the mixed model has one score
//!   per participant and system). An answer is its item's newest entry.
//! - **Presurveys**: each construct's mean ± SE, and the Wilcoxon
//!   signed-rank test (the same variant) of every pair of constructs
//!   within participants, as the paper tests trust against willingness.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Result;
use nalgebra::{DMatrix, DVector};
use serde::Serialize;
use tandem_shared::protocol::tables::TrialLink;
use tandem_shared::protocol::trial::Outcome;
use tandem_shared::robot::controller::System;
use tandem_shared::session::metrics::RecordedMetrics;
use tandem_shared::study::paper;
use tandem_shared::study::plan::Plan;
use tandem_shared::study::questionnaire::{Answers, When};
use tandem_stats::descriptive::Stat;
use tandem_stats::lmm::{ContrastTest, LmmData, fit_random_intercept};
use tandem_stats::{Pair, PairedT, Wilcoxon, paired_t, wilcoxon};

use super::answers::load_answers;
use super::{Measure, ReadCache, RecordedTrial, load_plan, recorded_trials_with};

/// One metric of Table I: its column (with its unit), its label, and how a
/// trial's figures give it (`None`: not defined for the trial's system).
pub struct Metric {
    pub column: &'static str,
    pub label: &'static str,
    pub of: fn(&RecordedMetrics) -> Option<f64>,
    /// The paper's metric, for `--paper`.
    pub paper: paper::Metric,
}

/// Table I's metrics, in print order.
pub const METRICS: [Metric; 8] = [
    Metric {
        column: "completion_s",
        label: "completion time (s)",
        of: |m| Some(m.completion_s),
        paper: paper::Metric::Completion,
    },
    Metric {
        column: "robot_path_m",
        label: "robot path (m)",
        of: |m| Some(m.robot_path_m),
        paper: paper::Metric::RobotPath,
    },
    Metric {
        column: "human_path_m",
        label: "human path (m)",
        of: |m| Some(m.human_path_m),
        paper: paper::Metric::HumanPath,
    },
    Metric {
        column: "human_force_n",
        label: "human force (N)",
        of: |m| Some(m.human_force_n),
        paper: paper::Metric::HumanForce,
    },
    Metric {
        column: "human_energy_j",
        label: "human energy (J)",
        of: |m| Some(m.human_energy_j),
        paper: paper::Metric::HumanEnergy,
    },
    Metric {
        column: "failures_count",
        label: "failures #",
        of: |m| Some(f64::from(m.failures)),
        paper: paper::Metric::Failures,
    },
    Metric {
        column: "failure_recoveries_count",
        label: "failure recoveries #",
        of: |m| m.failure_recoveries.map(f64::from),
        paper: paper::Metric::Recoveries,
    },
    Metric {
        column: "abnormal_count",
        label: "abnormal #",
        of: |m| m.abnormal.map(f64::from),
        paper: paper::Metric::Abnormal,
    },
];

/// One trial, with the study's metadata (the `trials` table's row).
#[derive(Debug, Clone, Serialize)]
pub struct TrialRow {
    pub study: String,
    pub participant: String,
    pub system: System,
    /// The participant's sequence and the block's period, from the plan.
    pub sequence: Option<u32>,
    pub period: Option<u32>,
    /// Its number within the participant's block of its system, and within
    /// the participant's trials, from 1.
    pub trial_in_system: u32,
    pub trial_in_study: u32,
    pub session: String,
    /// The SHA-256 of each of the session's files, part by part.
    pub file_sha256: Vec<String>,
    /// ISO 8601, UTC.
    pub start_utc: String,
    pub end_utc: String,
    pub valid: bool,
    pub invalid_reason: Option<String>,
    pub metrics: RecordedMetrics,
    /// In Table II's subset: a HIT system's valid trial with an abnormal event.
    pub table_ii: bool,
    /// Where its replay opens.
    pub replay: TrialLink,
}

/// An excluded trial.
#[derive(Debug, Clone, Serialize)]
pub struct Exclusion {
    pub participant: String,
    pub system: System,
    pub session: String,
    pub trial_in_study: u32,
    pub reason: String,
}

/// One participant (the `participants` table's row).
#[derive(Debug, Clone, Serialize)]
pub struct ParticipantRow {
    pub participant: String,
    pub sequence: Option<u32>,
    /// The systems in the plan's order for them.
    pub order: Vec<System>,
    pub valid_trials: u32,
    pub invalid_trials: u32,
}

/// A table's column for one system: each metric's figures.
#[derive(Debug, Clone, Serialize)]
pub struct SystemColumn {
    pub system: System,
    /// Valid trials in the table.
    pub n: usize,
    /// By metric column; a metric the system does not define is absent.
    pub metrics: BTreeMap<&'static str, Stat>,
}

/// A test that ran, or why it could not.
#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum Tested<T> {
    Ran(T),
    Not { not_computed: String },
}

impl<T, E: std::fmt::Display> From<Result<T, E>> for Tested<T> {
    fn from(result: Result<T, E>) -> Self {
        match result {
            Ok(t) => Tested::Ran(t),
            Err(e) => Tested::Not { not_computed: e.to_string() },
        }
    }
}

/// The mixed model's test of one pair, and whether its fit was singular.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct MixedContrast {
    #[serde(flatten)]
    pub test: ContrastTest,
    /// The model's random-intercept variance came out at zero.
    pub singular: bool,
}

/// One pair of systems on one metric: `a − b`.
#[derive(Debug, Clone, Serialize)]
pub struct Comparison {
    /// A metric's column, or a construct (Table III).
    pub metric: String,
    pub a: System,
    pub b: System,
    /// Participants with valid trials under both.
    pub participants: usize,
    pub paired_t: Tested<PairedT>,
    pub wilcoxon: Tested<Wilcoxon>,
    pub mixed_model: Tested<MixedContrast>,
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub study: String,
    pub tandem_version: &'static str,
    pub systems: Vec<System>,
    pub trials: Vec<TrialRow>,
    pub participants: Vec<ParticipantRow>,
    pub exclusions: Vec<Exclusion>,
    pub table_i: Vec<SystemColumn>,
    pub table_ii: Vec<SystemColumn>,
    pub comparisons: Vec<Comparison>,
    /// Every item answered, its newest entry.
    pub answers: Vec<AnswerRow>,
    /// Table III: each after-block questionnaire's constructs.
    pub table_iii: Vec<QuestionnaireTable>,
    /// Each presurvey's constructs, and its paired tests.
    pub presurveys: Vec<PresurveyTable>,
    /// Files the report could not read: they have no summary.
    pub left_out: Vec<String>,
    /// Answers the plan no longer asks (it was edited since), with why.
    pub answers_left_out: Vec<String>,
}

/// One item answered (the `answers` table's row): its newest entry.
#[derive(Debug, Clone, Serialize)]
pub struct AnswerRow {
    pub study: String,
    pub participant: String,
    pub sequence: Option<u32>,
    /// The block's period (none for a presurvey).
    pub period: Option<u32>,
    pub questionnaire: String,
    pub when: When,
    pub system: Option<System>,
    pub item: String,
    pub construct: String,
    pub value: i32,
    /// The value scored: reversed for a reverse-coded item.
    pub score: f64,
    pub scale_min: i32,
    pub scale_max: i32,
    pub reverse_coded: bool,
    /// Who entered the newest entry, when (ISO 8601, UTC), and how many
    /// entries it replaced.
    pub entered_by: String,
    pub entered_utc: String,
    pub edits: u32,
}

/// A table's column of construct scores for one system.
#[derive(Debug, Clone, Serialize)]
pub struct ConstructColumn {
    pub system: System,
    /// By construct, over the participants with a score.
    pub constructs: BTreeMap<String, Stat>,
}

/// Table III for one after-block questionnaire: each construct's score
/// (the mean of its items', reverse-coded ones reversed) per participant
/// and system; mean ± SE over participants; every pair of systems tested.
#[derive(Debug, Clone, Serialize)]
pub struct QuestionnaireTable {
    pub questionnaire: String,
    pub title: String,
    pub constructs: Vec<String>,
    pub columns: Vec<ConstructColumn>,
    pub comparisons: Vec<Comparison>,
}

/// A presurvey's constructs, mean ± SE over participants, and the
/// Wilcoxon signed-rank test of every pair of them within participants
/// (the paper compares trust with willingness and with expectations).
#[derive(Debug, Clone, Serialize)]
pub struct PresurveyTable {
    pub questionnaire: String,
    pub constructs: BTreeMap<String, Stat>,
    pub order: Vec<String>,
    pub tests: Vec<ConstructPair>,
}

/// Two constructs of a presurvey compared within participants: `a − b`.
#[derive(Debug, Clone, Serialize)]
pub struct ConstructPair {
    pub a: String,
    pub b: String,
    pub participants: usize,
    pub wilcoxon: Tested<Wilcoxon>,
}

/// The report of the study in `dir`.
pub fn report(dir: &Path) -> Result<Report> {
    report_with(dir, &mut ReadCache::default())
}

/// [`report`], reading the recordings through `cache` (the live study's
/// tables keep one: `crate::serve::study_tables`).
pub fn report_with(dir: &Path, cache: &mut ReadCache) -> Result<Report> {
    let plan = load_plan(dir)?;
    let answers = load_answers(dir)?;
    let recorded = recorded_trials_with(dir, Measure::Metrics, cache)?;
    let trials = rows(&plan, &recorded.trials, cache)?;
    let mut report = Report::of(&plan, trials, recorded.left_out.iter().map(|p| p.display().to_string()).collect());
    report.add_questionnaires(&plan, &answers);
    Ok(report)
}

fn rows(plan: &Plan, recorded: &[RecordedTrial], cache: &mut ReadCache) -> Result<Vec<TrialRow>> {
    let mut in_study: BTreeMap<&str, u32> = BTreeMap::new();
    let mut in_system: BTreeMap<(&str, System), u32> = BTreeMap::new();
    let mut rows = Vec::new();
    for trial in recorded {
        let Some(metrics) = trial.metrics.clone() else { continue };
        let participant = trial.ended.participant.as_str();
        let system = trial.ended.system;
        let planned = plan.participants.iter().find(|p| p.id == participant);
        let block = planned.and_then(|p| p.blocks.iter().find(|b| b.system == system));
        let ordinal = in_study.entry(participant).or_default();
        *ordinal += 1;
        let within = in_system.entry((participant, system)).or_default();
        *within += 1;
        let file_sha256 = trial.files.iter().map(|file| cache.sha256(file)).collect::<Result<Vec<_>>>()?;
        let invalid_reason = match (planned, trial.ended.outcome) {
            (None, _) => Some(format!("participant {participant:?} is not in the plan")),
            (Some(_), Outcome::Invalid) => Some(trial.reason.clone().unwrap_or_else(|| "marked invalid".into())),
            (Some(_), Outcome::Completed) => None,
        };
        let valid = invalid_reason.is_none();
        let hit = system.is_hit();
        rows.push(TrialRow {
            study: plan.study.clone(),
            participant: participant.to_owned(),
            system,
            sequence: planned.map(|p| p.sequence),
            period: block.map(|b| b.period),
            trial_in_system: trial.number.unwrap_or(*within),
            trial_in_study: *ordinal,
            session: trial.session.clone(),
            file_sha256,
            start_utc: utc(trial.session_unix_ms + trial.start_s * 1000.0),
            end_utc: utc(trial.session_unix_ms + trial.end_s * 1000.0),
            valid,
            invalid_reason,
            table_ii: valid && hit && metrics.abnormal.is_some_and(|a| a > 0),
            metrics,
            replay: TrialLink { file: trial.start_file.clone(), start_s: trial.start_s },
        });
    }
    Ok(rows)
}

/// Unix ms as ISO 8601 UTC, to the millisecond.
fn utc(unix_ms: f64) -> String {
    let nanos = (unix_ms * 1e6).round() as i128;
    let format =
        time::macros::format_description!("[year]-[month]-[day]T[hour]:[minute]:[second].[subsecond digits:3]Z");
    time::OffsetDateTime::from_unix_timestamp_nanos(nanos)
        .ok()
        .and_then(|t| t.format(&format).ok())
        .unwrap_or_else(|| "NA".into())
}

impl Report {
    fn of(plan: &Plan, trials: Vec<TrialRow>, left_out: Vec<String>) -> Report {
        let exclusions = trials
            .iter()
            .filter_map(|t| {
                Some(Exclusion {
                    participant: t.participant.clone(),
                    system: t.system,
                    session: t.session.clone(),
                    trial_in_study: t.trial_in_study,
                    reason: t.invalid_reason.clone()?,
                })
            })
            .collect();
        let valid: Vec<&TrialRow> = trials.iter().filter(|t| t.valid).collect();
        let column = |system: System, subset: &dyn Fn(&TrialRow) -> bool| {
            let of: Vec<&TrialRow> = valid.iter().copied().filter(|t| t.system == system && subset(t)).collect();
            SystemColumn {
                system,
                n: of.len(),
                metrics: METRICS
                    .iter()
                    .filter_map(|m| {
                        let values: Vec<f64> = of.iter().filter_map(|t| (m.of)(&t.metrics)).collect();
                        Stat::of(&values).map(|s| (m.column, s))
                    })
                    .collect(),
            }
        };
        let table_i = plan.systems.iter().map(|&s| column(s, &|_| true)).collect();
        let table_ii = plan.systems.iter().filter(|s| s.is_hit()).map(|&s| column(s, &|t| t.table_ii)).collect();
        let participants = plan
            .participants
            .iter()
            .map(|p| {
                let count = |valid: bool| trials.iter().filter(|t| t.participant == p.id && t.valid == valid).count();
                ParticipantRow {
                    participant: p.id.clone(),
                    sequence: Some(p.sequence),
                    order: p.blocks.iter().map(|b| b.system).collect(),
                    valid_trials: count(true) as u32,
                    invalid_trials: count(false) as u32,
                }
            })
            .collect();
        let comparisons = METRICS.iter().flat_map(|m| compare(m, &plan.systems, &valid)).collect();
        Report {
            study: plan.study.clone(),
            tandem_version: env!("CARGO_PKG_VERSION"),
            systems: plan.systems.clone(),
            trials,
            participants,
            exclusions,
            table_i,
            table_ii,
            comparisons,
            answers: Vec::new(),
            table_iii: Vec::new(),
            presurveys: Vec::new(),
            left_out,
            answers_left_out: Vec::new(),
        }
    }

    /// Table III, the presurveys and the answers' rows.
    fn add_questionnaires(&mut self, plan: &Plan, answers: &Answers) {
        for (key, current) in answers.current() {
            let item = match plan.item_of(key) {
                Ok(item) => item,
                Err(why) => {
                    self.answers_left_out
                        .push(format!("{} {} {}: {why}", key.participant, key.questionnaire, key.item));
                    continue;
                }
            };
            let questionnaire = plan.questionnaire(&key.questionnaire).expect("item_of found it");
            let planned = plan.participants.iter().find(|p| p.id == key.participant);
            let block = planned.and_then(|p| p.blocks.iter().find(|b| Some(b.system) == key.system));
            self.answers.push(AnswerRow {
                study: plan.study.clone(),
                participant: key.participant.clone(),
                sequence: planned.map(|p| p.sequence),
                period: block.map(|b| b.period),
                questionnaire: key.questionnaire.clone(),
                when: questionnaire.when,
                system: key.system,
                item: item.id.clone(),
                construct: item.construct.clone(),
                value: current.entry.value,
                score: item.score(current.entry.value),
                scale_min: item.min,
                scale_max: item.max,
                reverse_coded: item.reverse,
                entered_by: current.entry.by.clone(),
                entered_utc: utc(current.entry.unix_ms as f64),
                edits: current.edits,
            });
        }
        for questionnaire in &plan.questionnaires {
            let scores = construct_scores(&self.answers, &questionnaire.id);
            let constructs: Vec<String> = questionnaire.constructs().into_iter().map(str::to_owned).collect();
            match questionnaire.when {
                When::AfterBlock => {
                    let columns = plan
                        .systems
                        .iter()
                        .map(|&system| ConstructColumn {
                            system,
                            constructs: constructs
                                .iter()
                                .filter_map(|c| {
                                    let values: Vec<f64> = scores
                                        .iter()
                                        .filter(|s| s.0 == *c && s.1.system == system)
                                        .map(|s| s.1.value)
                                        .collect();
                                    Some((c.clone(), Stat::of(&values)?))
                                })
                                .collect(),
                        })
                        .collect();
                    let comparisons = constructs
                        .iter()
                        .flat_map(|c| {
                            let observed: Vec<Observation> = scores.iter().filter(|s| s.0 == *c).map(|s| s.1).collect();
                            compare_observed(c, &plan.systems, &observed)
                        })
                        .collect();
                    self.table_iii.push(QuestionnaireTable {
                        questionnaire: questionnaire.id.clone(),
                        title: questionnaire.title.clone(),
                        constructs,
                        columns,
                        comparisons,
                    });
                }
                When::Presurvey => {
                    let of = |c: &str| -> BTreeMap<&str, f64> {
                        scores.iter().filter(|s| s.0 == c).map(|s| (s.1.participant, s.1.value)).collect()
                    };
                    let mut tests = Vec::new();
                    for (i, a) in constructs.iter().enumerate() {
                        for b in &constructs[i + 1..] {
                            let (of_a, of_b) = (of(a), of(b));
                            let pairs: Vec<Pair> =
                                of_a.iter().filter_map(|(p, &x)| Some(Pair { a: x, b: *of_b.get(p)? })).collect();
                            tests.push(ConstructPair {
                                a: a.clone(),
                                b: b.clone(),
                                participants: pairs.len(),
                                wilcoxon: wilcoxon(&pairs).into(),
                            });
                        }
                    }
                    let stats = constructs
                        .iter()
                        .filter_map(|c| Some((c.clone(), Stat::of(&of(c).into_values().collect::<Vec<_>>())?)))
                        .collect();
                    self.presurveys.push(PresurveyTable {
                        questionnaire: questionnaire.id.clone(),
                        constructs: stats,
                        order: constructs,
                        tests,
                    });
                }
            }
        }
    }
}

/// Each participant's score on each construct of `questionnaire`, per
/// block: the mean of the construct's items' scores they answered. A
/// presurvey's system is a placeholder (it has none).
fn construct_scores<'a>(answers: &'a [AnswerRow], questionnaire: &str) -> Vec<(String, Observation<'a>)> {
    let mut sums: BTreeMap<(&str, &str, Option<System>), (f64, u32)> = BTreeMap::new();
    for a in answers.iter().filter(|a| a.questionnaire == questionnaire) {
        let sum = sums.entry((a.construct.as_str(), a.participant.as_str(), a.system)).or_default();
        sum.0 += a.score;
        sum.1 += 1;
    }
    sums.into_iter()
        .map(|((construct, participant, system), (sum, n))| {
            let system = system.unwrap_or_default();
            (construct.to_owned(), Observation { participant, system, value: sum / f64::from(n) })
        })
        .collect()
}

/// One value of a measure: a trial's metric, or a participant's score on
/// a construct after a block.
#[derive(Debug, Clone, Copy)]
struct Observation<'a> {
    participant: &'a str,
    system: System,
    value: f64,
}

/// Every pair of `systems` on `measure`, over the valid trials.
fn compare(metric: &Metric, systems: &[System], valid: &[&TrialRow]) -> Vec<Comparison> {
    let observed: Vec<Observation> = valid
        .iter()
        .filter_map(|t| {
            let value = (metric.of)(&t.metrics)?;
            Some(Observation { participant: &t.participant, system: t.system, value })
        })
        .collect();
    compare_observed(metric.column, systems, &observed)
}

/// Every pair of `systems` on `measure`'s observations.
fn compare_observed(measure: &str, systems: &[System], observed: &[Observation]) -> Vec<Comparison> {
    let present: Vec<System> = systems.iter().copied().filter(|s| observed.iter().any(|o| o.system == *s)).collect();
    let model = MixedModel::fit(observed, &present);
    let mut comparisons = Vec::new();
    for (i, &a) in present.iter().enumerate() {
        for &b in &present[i + 1..] {
            let pairs = participant_means(observed, a, b);
            comparisons.push(Comparison {
                metric: measure.to_owned(),
                a,
                b,
                participants: pairs.len(),
                paired_t: paired_t(&pairs).into(),
                wilcoxon: wilcoxon(&pairs).into(),
                mixed_model: model.as_ref().map(|m| m.contrast(a, b)).map_err(String::clone).into(),
            });
        }
    }
    comparisons
}

/// Each participant's mean under `a` and under `b`, for those with both,
/// in participant order.
fn participant_means(observed: &[Observation], a: System, b: System) -> Vec<Pair> {
    let mut sums: BTreeMap<&str, [(f64, u32); 2]> = BTreeMap::new();
    for o in observed {
        let side = if o.system == a {
            0
        } else if o.system == b {
            1
        } else {
            continue;
        };
        let entry = &mut sums.entry(o.participant).or_default()[side];
        entry.0 += o.value;
        entry.1 += 1;
    }
    sums.values()
        .filter(|[a, b]| a.1 > 0 && b.1 > 0)
        .map(|[a, b]| Pair { a: a.0 / f64::from(a.1), b: b.0 / f64::from(b.1) })
        .collect()
}

/// `measure ~ system + (1 | participant)`, treatment-coded on the first
/// system present.
struct MixedModel {
    fit: tandem_stats::lmm::LmmFit,
    systems: Vec<System>,
}

impl MixedModel {
    fn fit(observed: &[Observation], systems: &[System]) -> Result<MixedModel, String> {
        if systems.len() < 2 {
            return Err("fewer than two systems have this measure".into());
        }
        let p = systems.len();
        let y: Vec<f64> = observed.iter().map(|o| o.value).collect();
        let x = DMatrix::from_fn(observed.len(), p, |row, column| {
            f64::from(u8::from(column == 0 || systems[column] == observed[row].system))
        });
        let mut columns = vec!["(Intercept)".to_owned()];
        columns.extend(systems[1..].iter().map(|s| format!("system{}", s.as_str())));
        let mut ids: BTreeMap<&str, usize> = BTreeMap::new();
        let groups: Vec<usize> = observed
            .iter()
            .map(|o| {
                let next = ids.len();
                *ids.entry(o.participant).or_insert(next)
            })
            .collect();
        let fit = fit_random_intercept(&LmmData { y: &y, x: &x, columns: &columns, groups: &groups })
            .map_err(|e| e.to_string())?;
        Ok(MixedModel { fit, systems: systems.to_vec() })
    }

    /// `β_a − β_b`, the reference's β being 0.
    fn contrast(&self, a: System, b: System) -> MixedContrast {
        let mut l = DVector::zeros(self.systems.len());
        for (system, sign) in [(a, 1.0), (b, -1.0)] {
            let j = self.systems.iter().position(|s| *s == system).expect("a system of the model");
            if j > 0 {
                l[j] += sign;
            }
        }
        MixedContrast { test: self.fit.contrast(&l), singular: self.fit.singular }
    }
}
