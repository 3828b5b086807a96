//! One simulated trial of the four-pair assembly, and its metrics (the
//! paper's Table I, plus frame-wise intention accuracy).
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

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::cell::names;
use crate::itvt::{Event, EventKind, Itvt, ItvtConfig, Mode, Tree};
use crate::sim::camera::{SimCamera, to_detection};
use crate::sim::controller::{ControlInput, Controller, System};
use crate::sim::fusion::WristFusion;
use crate::sim::human::{Human, Intent, PartState, RobotView};
use crate::sim::noise::gauss;
use crate::sim::ur5e::{Joints, tool_down};
use crate::sim::workcell::Workcell;
use crate::thresholds::Thresholds;
use crate::tracker::Observation;

/// The control period (s): the UR5e's 500 Hz.
pub const CONTROL_PERIOD_S: f64 = 1.0 / 500.0;
/// The tracking period (s): 30 Hz.
pub const TRACKING_PERIOD_S: f64 = 1.0 / 30.0;
/// A fused wrist older than this is not given to the controller (s).
const WRIST_STALE_S: f64 = 0.3;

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
    pub robot_path_m: f64,
    pub human_path_m: f64,
    /// Mean force of the hand on the robot over the trial (N).
    pub human_force_n: f64,
    /// Work of the hand on the robot, `∫ |F · v| dt` (J).
    pub human_energy_j: f64,
    /// Parts not assembled at the end.
    pub failures: u32,
    /// Of those, parts the human gave up on (the robot did not respond).
    pub abandoned: u32,
    /// Recovery pushes after hand guidance (HIT systems only).
    pub failure_recoveries: Option<u32>,
    /// Cooperation detections when the human did not want to cooperate.
    pub abnormal: Option<u32>,
    /// Of those, caught by the VT tree (`abnormal_detected`).
    pub abnormal_detected: Option<u32>,
    /// Every push that met a part, and how many assembled it.
    pub pushes: u32,
    pub successful_pushes: u32,
    pub task_accuracy: Option<f64>,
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
    pub wrist: [f64; 3],
    pub fused: Option<[f64; 3]>,
    pub tool: [f64; 3],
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
    Workcell(String),
    #[error("the robot's home {0} cannot be reached with the tool pointing down")]
    HomeUnreachable(Point3<f64>),
}

/// A seed for one stream of one trial (SplitMix64 of the three numbers).
fn stream_seed(seed: u64, index: u64, stream: u64) -> u64 {
    let mut z = seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Counts of right and total for an accuracy.
#[derive(Debug, Clone, Copy, Default)]
struct Tally {
    right: u64,
    total: u64,
}

impl Tally {
    fn add(&mut self, right: bool) {
        self.right += right as u64;
        self.total += 1;
    }
    fn ratio(&self) -> Option<f64> {
        (self.total > 0).then(|| self.right as f64 / self.total as f64)
    }
}

/// Runs one trial on `cell` (workcell frame) with `thresholds`.
pub fn run_trial(cell: &Workcell, thresholds: &Thresholds, spec: &TrialSpec) -> Result<Trial, SimError> {
    cell.validate().map_err(|e| SimError::Workcell(e.0))?;
    thresholds.validate().map_err(|e| SimError::Workcell(e.to_string()))?;
    let cell = cell.in_base_frame();
    let regions = cell.region.clone();
    let help_label = regions.len();
    let mut human_rng = ChaCha8Rng::seed_from_u64(stream_seed(spec.seed, spec.index, 1));
    let mut robot_rng = ChaCha8Rng::seed_from_u64(stream_seed(spec.seed, spec.index, 2));
    let mut camera_rng = ChaCha8Rng::seed_from_u64(stream_seed(spec.seed, spec.index, 3));
    let mut sensor_rng = ChaCha8Rng::seed_from_u64(stream_seed(spec.seed, spec.index, 4));
    let human_seed = ChaCha8Rng::from_rng(&mut human_rng);
    let mut human = Human::new(cell.human, regions.clone(), human_seed);

    let mut controller = Controller::new(cell.robot, CONTROL_PERIOD_S);
    let highest_part = regions.iter().filter(|r| r.is_task()).map(|r| r.center.z).fold(f64::NEG_INFINITY, f64::max);
    controller.set_travel_floor(highest_part + cell.robot.push.approach_height_m - 0.01);
    let tcp = cell.robot.motion.tcp_offset_m;
    let seed_q = Joints::new(std::f64::consts::PI, -1.4, 1.6, -1.77, -1.57, 0.0);
    let mut q = controller
        .robot()
        .inverse(&cell.robot.motion.home, &tool_down(), tcp, &seed_q)
        .ok_or(SimError::HomeUnreachable(cell.robot.motion.home))?;

    let mut itvt = match spec.system.flow() {
        Some(flow) => Some(
            Itvt::new(ItvtConfig { thresholds: *thresholds, flow, ..ItvtConfig::new(regions.clone()) })
                .map_err(|e| SimError::Workcell(e.to_string()))?,
        ),
        None => None,
    };
    let mut cameras: Vec<SimCamera> =
        cell.camera.iter().enumerate().map(|(i, c)| SimCamera::new(i, c.clone(), 0.011 * i as f64)).collect();
    let mut fusion = WristFusion::new(cell.fusion);
    let mut parts: Vec<PartState> =
        regions.iter().map(|r| if r.is_task() { PartState::Unaligned } else { PartState::Assembled }).collect();

    let force_noise = cell.robot.force_noise_n;
    let push_cfg = cell.robot.push;
    let part_top_z = regions.iter().find(|r| r.is_task()).map_or(0.0, |r| r.center.z);

    let mut m = TrialMetrics {
        completion_s: cell.max_trial_s,
        finished: false,
        robot_path_m: 0.0,
        human_path_m: 0.0,
        human_force_n: 0.0,
        human_energy_j: 0.0,
        failures: 0,
        abandoned: 0,
        failure_recoveries: None,
        abnormal: None,
        abnormal_detected: None,
        pushes: 0,
        successful_pushes: 0,
        task_accuracy: None,
        interaction_accuracy: None,
        verification_accuracy: None,
        fusion_error_m: 0.0,
    };
    let (mut recoveries, mut abnormal, mut abnormal_detected) = (0u32, 0u32, 0u32);
    let (mut task_tally, mut interaction_tally, mut verification_tally) =
        (Tally::default(), Tally::default(), Tally::default());
    let (mut fusion_error_sum, mut fusion_frames) = (0.0, 0u64);
    let mut force_integral = 0.0;
    let mut events = Vec::new();
    let mut all_events = Vec::new();
    let mut trace = Vec::new();
    let mut points = Vec::new();
    let mut fused_wrist: Option<(f64, Point3<f64>)> = None;
    let mut previous_tool: Option<Point3<f64>> = None;
    let mut previous_wrist: Option<Point3<f64>> = None;
    let mut pressing: Option<usize> = None;
    let mut next_track_t = 0.0;
    let leaf_label = |name: &str| {
        if name == names::FAILURE_RECOVERY { Some(help_label) } else { regions.iter().position(|r| r.name == name) }
    };

    let max_ticks = (cell.max_trial_s / CONTROL_PERIOD_S).ceil() as u64;
    for tick in 0..=max_ticks {
        let t = tick as f64 * CONTROL_PERIOD_S;
        let kinematics = controller.robot().forward_tcp(&q, tcp);
        let tool = kinematics.tool_position();
        let tool_velocity = previous_tool.map_or(Vector3::zeros(), |p| (tool - p) / CONTROL_PERIOD_S);
        let sample = human.step(t, &RobotView { tool, tool_velocity }, &mut parts);

        // Contact between the tool and a part (or the table).
        let under = regions.iter().position(|r| {
            let h = r.half_size.unwrap_or(Vector3::new(0.03, 0.03, 0.0));
            r.is_task() && (tool.x - r.center.x).abs() <= h.x + 0.01 && (tool.y - r.center.y).abs() <= h.y + 0.01
        });
        let surface_z = under.map_or(0.0, |r| regions[r].center.z);
        let part_force = Vector3::new(0.0, 0.0, push_cfg.contact_stiffness_n_m * (surface_z - tool.z).max(0.0));
        match (under, part_force.z > push_cfg.complete_force_n) {
            (Some(r), true) if pressing != Some(r) => {
                pressing = Some(r);
                if parts[r] == PartState::Aligned {
                    m.pushes += 1;
                    let c = regions[r].center;
                    let inside =
                        (tool.x - c.x).abs() <= push_cfg.tolerance_m && (tool.y - c.y).abs() <= push_cfg.tolerance_m;
                    parts[r] = if inside { PartState::Assembled } else { PartState::Failed };
                    m.successful_pushes += inside as u32;
                }
            }
            (_, false) => pressing = None,
            _ => {}
        }
        let external = sample.hand_force + part_force;
        let sensed = external
            + Vector3::new(
                gauss(&mut sensor_rng, force_noise),
                gauss(&mut sensor_rng, force_noise),
                gauss(&mut sensor_rng, force_noise),
            );
        if let Some(itvt) = &mut itvt {
            itvt.observe_force(t, sensed.norm(), &mut events).expect("finite force");
        }

        let links = kinematics.joint_positions();
        for camera in &mut cameras {
            camera.capture(t, &sample.wrist, &links, &mut camera_rng);
        }
        if t + 1e-12 >= next_track_t {
            next_track_t += TRACKING_PERIOD_S;
            points.clear();
            for camera in &mut cameras {
                camera.deliver(t, &mut points);
            }
            for point in &points {
                let camera = &cameras[point.camera];
                fusion.add(to_detection(camera.pose(), &camera.config.covariance_camera(), point));
            }
            if let Some(estimate) = fusion.estimate(t) {
                fused_wrist = Some((t, estimate.position));
                fusion_error_sum += (estimate.position - sample.wrist).norm();
                fusion_frames += 1;
                if let Some(itvt) = &mut itvt {
                    let obs = Observation { t, wrist: estimate.position, end_effector: Some(tool) };
                    itvt.track(&obs, &mut events).expect("fused samples are finite and in time order");
                }
            }
            // Frame-wise accuracy against the human's true intention.
            let truth_task = match sample.intent {
                Intent::Region(r) => r,
                Intent::Help => help_label,
            };
            let truth_cooperation = sample.intent == Intent::Help;
            let mut frame = TraceFrame {
                t,
                wrist: sample.wrist.coords.into(),
                fused: fused_wrist.map(|(_, p)| p.coords.into()),
                tool: tool.coords.into(),
                mode: itvt.as_ref().map_or(Mode::Guidance, |i| i.mode()),
                tree: itvt.as_ref().map(|i| i.tree()),
                force_n: sensed.norm(),
                truth_task,
                predicted_task: None,
                truth_cooperation,
                predicted_cooperation: None,
                predicted_normal: None,
            };
            if let Some(itvt) = &itvt {
                let filter = itvt.active_filter();
                let ftree = filter.tree();
                let best_leaf = ftree
                    .leaves()
                    .max_by(|a, b| filter.marginal(*a).total_cmp(&filter.marginal(*b)))
                    .expect("trees have leaves");
                frame.predicted_task = leaf_label(&ftree.node(best_leaf).name);
                task_tally.add(frame.predicted_task == Some(truth_task));
                let marginal = |name| ftree.find(name).map(|id| filter.marginal(id));
                let predicted_cooperation = match (itvt.mode(), itvt.tree()) {
                    (Mode::Guidance, _) => Some(true),
                    (_, Tree::It) => marginal(names::COOPERATION).zip(marginal(names::COEXISTENCE)).map(|(a, b)| a > b),
                    (_, Tree::Vt) => marginal(names::NORMAL).zip(marginal(names::ABNORMAL)).map(|(a, b)| a > b),
                };
                if let Some(p) = predicted_cooperation {
                    interaction_tally.add(p == truth_cooperation);
                }
                frame.predicted_cooperation = predicted_cooperation;
                if itvt.tree() == Tree::Vt && itvt.mode() == Mode::Approach {
                    let normal = marginal(names::NORMAL).zip(marginal(names::ABNORMAL)).map(|(a, b)| a > b);
                    if let Some(n) = normal {
                        verification_tally.add(n == truth_cooperation);
                    }
                    frame.predicted_normal = normal;
                }
            }
            if spec.record {
                trace.push(frame);
            }
        }

        for event in events.drain(..) {
            match &event.kind {
                EventKind::CooperationDetected if sample.intent != Intent::Help => abnormal += 1,
                EventKind::AbnormalDetected => abnormal_detected += 1,
                EventKind::Release { region: Some(_) } => recoveries += 1,
                _ => {}
            }
            controller.on_event(&event, &tool, part_top_z);
            all_events.push(event);
        }
        let mode = match &mut itvt {
            Some(itvt) => {
                // The controller takes the next queued push when it is free.
                if itvt.mode() == Mode::Coexistence
                    && controller.current_push().is_none()
                    && let Some(region) = itvt.pop_task()
                {
                    let r = regions.iter().position(|x| x.name == region.name).expect("a region of the cell");
                    let e = push_cfg.error_m;
                    let error = if e > 0.0 {
                        [robot_rng.random_range(-e..=e), robot_rng.random_range(-e..=e)]
                    } else {
                        [0.0; 2]
                    };
                    controller.queue_push(r, regions[r].center, error);
                }
                itvt.mode()
            }
            None => Mode::Guidance,
        };
        let wrist = fused_wrist.filter(|(at, _)| t - at < WRIST_STALE_S).map(|(_, p)| p);
        let input = ControlInput {
            dt_s: CONTROL_PERIOD_S,
            q: &q,
            kinematics: &kinematics,
            wrist,
            force: sensed,
            mode,
            speed_scaling: 1.0,
        };
        let qd = controller.step(&input);
        controller.take_completed();
        q += qd * CONTROL_PERIOD_S;

        // Metrics of this period.
        if let Some(p) = previous_tool {
            m.robot_path_m += (tool - p).norm();
        }
        if let Some(p) = previous_wrist {
            m.human_path_m += (sample.wrist - p).norm();
        }
        force_integral += sample.hand_force.norm() * CONTROL_PERIOD_S;
        m.human_energy_j += sample.hand_force.dot(&tool_velocity).abs() * CONTROL_PERIOD_S;
        previous_tool = Some(tool);
        previous_wrist = Some(sample.wrist);

        if let Some(done) = human.done_at() {
            m.completion_s = done;
            m.finished = true;
            break;
        }
    }

    m.human_force_n = force_integral / m.completion_s.max(CONTROL_PERIOD_S);
    m.failures = regions.iter().zip(&parts).filter(|(r, p)| r.is_task() && **p != PartState::Assembled).count() as u32;
    m.abandoned = parts.iter().filter(|p| **p == PartState::Abandoned).count() as u32;
    let tracks = spec.system.flow().is_some();
    let hit = matches!(spec.system, System::HitIt | System::HitItvt);
    m.failure_recoveries = hit.then_some(recoveries);
    m.abnormal = hit.then_some(abnormal);
    m.abnormal_detected = (spec.system == System::HitItvt).then_some(abnormal_detected);
    m.task_accuracy = if tracks { task_tally.ratio() } else { None };
    m.interaction_accuracy = if hit { interaction_tally.ratio() } else { None };
    m.verification_accuracy = if spec.system == System::HitItvt { verification_tally.ratio() } else { None };
    m.fusion_error_m = if fusion_frames > 0 { fusion_error_sum / fusion_frames as f64 } else { 0.0 };
    let mut labels: Vec<String> = regions.iter().map(|r| r.name.clone()).collect();
    labels.push(names::FAILURE_RECOVERY.to_owned());
    Ok(Trial { system: spec.system, index: spec.index, metrics: m, events: all_events, trace, labels })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trial(system: System, seed: u64, record: bool) -> Trial {
        run_trial(&Workcell::default(), &Thresholds::default(), &TrialSpec { system, seed, index: 0, record }).unwrap()
    }

    #[test]
    fn the_same_seed_gives_the_same_trial() {
        let a = trial(System::HitItvt, 11, true);
        let b = trial(System::HitItvt, 11, true);
        assert_eq!(a, b);
        assert_eq!(a.trace, b.trace);
        let c = trial(System::HitItvt, 12, false);
        assert_ne!(a.metrics, c.metrics, "another seed, another trial");
    }

    #[test]
    fn stream_seeds_differ_by_stream_and_trial() {
        let seeds = [stream_seed(1, 0, 1), stream_seed(1, 0, 2), stream_seed(1, 1, 1), stream_seed(2, 0, 1)];
        for i in 0..seeds.len() {
            for j in i + 1..seeds.len() {
                assert_ne!(seeds[i], seeds[j]);
            }
        }
    }

    #[test]
    fn a_recorded_trial_keeps_a_30_hz_trace() {
        let t = trial(System::HitItvt, 3, true);
        let frames = t.trace.len() as f64;
        let expected = t.metrics.completion_s * 30.0;
        assert!((frames - expected).abs() < 2.0, "{frames} frames for {} s", t.metrics.completion_s);
        assert!(trial(System::HitItvt, 3, false).trace.is_empty());
    }
}
