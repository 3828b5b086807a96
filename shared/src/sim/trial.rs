//! One simulated trial of the four-pair assembly, and its metrics (the
//! paper's Table I, plus frame-wise intention accuracy). The simulation
//! itself is [`crate::sim::world::World`], and [`crate::sim::world::run_trial`]
//! steps it to the end: this file holds the data.
//!
//! Data flow, every 2 ms (500 Hz), with tracking every 1/30 s:
//!
//! ```text
//! human ─wrist─▶ cameras ─▶ fusion ─▶ ITVT ─mode, events─▶ controller ─▶ limit ─▶ UR5e
//!   ▲ ◀── hand force, parts, what the tool does ──────────────────────────────────┘
//! ```
//!
//! Randomness comes from separate seeded streams (human, robot, cameras,
//! force sensor) derived from the trial's seed, so that a system change
//! never reshuffles, say, the human's plan. The same seed gives the same
//! trial, bit for bit.

use nalgebra::Point3;
use serde::Serialize;

use crate::flow::itvt::{ConfigError, Event, Mode, Tree};
use crate::flow::thresholds::FieldError;
use crate::robot::controller::System;
use crate::robot::workcell::WorkcellError;

/// Which trial to run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrialSpec {
    pub system: System,
    pub seed: u64,
    pub index: u64,
    /// Keep a 30 Hz trace for plots.
    pub record: bool,
}

/// The metrics of one trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrialMetrics {
    /// When every part was assembled or given up (s); `max_trial_s` if not.
    pub completion_s: f64,
    pub finished: bool,
    /// Table I's paths, force and energy, as `crate::robot::measure`
    /// defines them: what a recording of the trial measures.
    pub robot_path_m: f64,
    /// The fused wrist's path (m).
    pub human_path_m: f64,
    /// The true wrist's path (m): what the cameras' noise adds to the
    /// fused one is the difference.
    pub true_human_path_m: f64,
    /// Mean sensed force while the hand is on the tool, over the trial (N).
    pub human_force_n: f64,
    /// Its work, `∫ |F| |v| dt` (J).
    pub human_energy_j: f64,
    /// Parts not assembled at the end (the paper's "Failures #").
    pub failures: u32,
    /// Of those, parts the human gave up on (the robot did not respond).
    pub abandoned: u32,
    /// Failure recoveries: releases after guidance the human asked for,
    /// each followed by the robot's push (HIT systems only).
    pub failure_recoveries: Option<u32>,
    /// Of those, recovery pushes that assembled their part.
    pub recoveries_assembled: Option<u32>,
    /// False cooperations (the paper's "Abnormal #", Fig. 6): approaches
    /// that did not end in guidance the human asked for, whether the human
    /// never wanted help (a reach passing by) or withdrew its request.
    pub abnormal: Option<u32>,
    /// Of those, ended by the VT tree (`abnormal_detected`) before any
    /// contact; none in HIT-IT, by construction.
    pub abnormal_caught: Option<u32>,
    /// Every `abnormal_detected` of the trial (HIT-ITVT).
    pub abnormal_detected: Option<u32>,
    /// Of those, while the human did ask for help: a cooperation refused.
    pub help_refused: Option<u32>,
    /// Every push that met a part, and how many assembled it.
    pub pushes: u32,
    pub successful_pushes: u32,
    /// Frame-wise task accuracy with the labels of the paper's Fig. 8:
    /// the region while dwelling or working there, failure recovery while
    /// asking for help, guiding or pressing, prep otherwise.
    pub task_accuracy: Option<f64>,
    /// The same with each reach labelled by its destination from its first
    /// sample (the labelling before issue 15).
    pub task_accuracy_reach: Option<f64>,
    pub interaction_accuracy: Option<f64>,
    pub verification_accuracy: Option<f64>,
    /// Mean distance between the fused and the true wrist (m).
    pub fusion_error_m: f64,
}

/// The task-layer label of a sample: a region index, or `help` (failure
/// recovery) as `regions.len()`.
pub type TaskLabel = usize;

/// One 30 Hz sample of a recorded trial, for plots.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TraceFrame {
    pub t: f64,
    #[serde(with = "crate::xyz::point")]
    pub wrist: Point3<f64>,
    #[serde(with = "crate::xyz::option_point")]
    pub fused: Option<Point3<f64>>,
    #[serde(with = "crate::xyz::point")]
    pub tool: Point3<f64>,
    pub mode: Mode,
    pub tree: Option<Tree>,
    pub force_n: f64,
    pub truth_task: TaskLabel,
    pub predicted_task: Option<TaskLabel>,
    pub truth_cooperation: bool,
    pub predicted_cooperation: Option<bool>,
    /// The VT tree's verdict (`true`: normal), when it is the active tree.
    pub predicted_normal: Option<bool>,
}

/// A finished trial.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Trial {
    pub system: System,
    pub index: u64,
    pub metrics: TrialMetrics,
    pub events: Vec<Event>,
    #[serde(skip)]
    pub trace: Vec<TraceFrame>,
    /// Region names, so that task labels can be read.
    #[serde(skip)]
    pub labels: Vec<String>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SimError {
    #[error("the workcell is invalid: {0}")]
    Workcell(#[from] WorkcellError),
    #[error("the workcell is invalid: {0}")]
    Thresholds(#[from] FieldError),
    #[error("the workcell is invalid: {0}")]
    Flow(#[from] ConfigError),
    #[error("the robot's home {0} cannot be reached with the tool pointing down")]
    HomeUnreachable(Point3<f64>),
}
