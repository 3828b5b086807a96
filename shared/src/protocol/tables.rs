//! `study_tables`: a study's tables as `tandem study report` prints them,
//! for the UI's Study page. The server makes them from the study folder's
//! finished recordings and answers (`tandem-server`'s `study::report`, the
//! same cells as the Markdown), at start and again whenever a part of the
//! session is finished (with `--study`, after each trial's end) or an
//! answer is written. The cells are text: the page shows them and decides
//! nothing.
//!
//! To operators only: the trial list and the points name participants.
//! A trial's [`TrialLink`] is where its replay opens: the file its start
//! is in, and the start on the session's clock.

use serde::{Deserialize, Serialize};

use crate::robot::controller::System;

/// The study's tables, plots and trials.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct StudyTables {
    /// The plan's study id.
    pub study: String,
    /// Trials the recordings hold, and how many of them are valid.
    pub trials: u32,
    pub valid: u32,
    /// Why the newest tables could not be made, if they could not; the
    /// rest of the message is then the last tables that could.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    /// The plan (each participant's order of systems and trials so far),
    /// then Tables I and II, the exclusions, the paired comparisons, Table
    /// III and the presurveys, in the report's order.
    pub tables: Vec<ReportTable>,
    /// Per metric of Table I that some valid trial has, every valid trial
    /// by system.
    pub plots: Vec<StripPlot>,
    /// Every trial, one row each, each linked to its replay.
    pub trial_list: ReportTable,
}

/// A table of text cells.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ReportTable {
    pub title: String,
    /// A sentence under the title: what the figures are.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub note: Option<String>,
    pub columns: Vec<String>,
    pub rows: Vec<ReportRow>,
}

/// A row: one cell per column, and the trial it is, if it is one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ReportRow {
    pub cells: Vec<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trial: Option<TrialLink>,
}

/// Where a trial's replay opens: `#/replay/{file}@{start_s}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct TrialLink {
    /// The id of the session file its start is in (as `/api/sessions`
    /// lists it).
    pub file: String,
    /// Its start on the session's clock (s).
    pub start_s: f64,
}

/// One metric's valid trials, a strip per system.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct StripPlot {
    /// The metric's column in the `trials` table (`completion_s`).
    pub metric: String,
    /// Its label, with its unit.
    pub label: String,
    /// The strips, left to right: the plan's systems that define it.
    pub systems: Vec<System>,
    pub points: Vec<StripPoint>,
    /// Each participant's mean per strip (`None`: no valid trial there),
    /// the line that links their trials across systems.
    pub participants: Vec<ParticipantLine>,
}

/// One trial's figure.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct StripPoint {
    pub participant: String,
    pub system: System,
    pub value: f64,
    pub trial: TrialLink,
}

/// A participant's means, one per strip of the plot.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ParticipantLine {
    pub participant: String,
    pub means: Vec<Option<f64>>,
}
