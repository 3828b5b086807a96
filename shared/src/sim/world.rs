//! The simulated workcell as a steppable world: one call, one control
//! period (2 ms). `run_trial` loops it to the end; the live server (and the
//! browser) step it in real time and read its state between steps.
//!
//! Data flow of one [`World::step`]:
//!
//! ```text
//! human ─wrist─▶ cameras ─(30 Hz)─▶ fusion ─▶ ITVT ─mode, events─▶ controller ─▶ limit ─▶ UR5e
//!   ▲ ◀── hand force, parts, what the tool does ─────────────────────────────────────────┘
//! ```
//!
//! Randomness comes from separate seeded streams (human, robot, cameras,
//! force sensor) derived from the trial's seed, so that a system change
//! never reshuffles, say, the human's plan. The same seed gives the same
//! world, bit for bit, natively and in wasm.

use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::flow::calls::FlowInput;
use crate::flow::cell::{Region, names};
use crate::flow::itvt::{Event, EventKind, Itvt, Mode};
use crate::flow::thresholds::Thresholds;
use crate::robot::camera::{CameraPoint, to_detection};
use crate::robot::controller::System;
use crate::robot::core::{CONTROL_PERIOD_S, CellCore, RobotState, WristGate};
use crate::robot::measure::{Effort, PathLength, hand_on_tool};
use crate::robot::ur5e::{Joints, Kinematics, tool_down};
use crate::robot::workcell::{PushConfig, Workcell};
use crate::sim::camera::SimCamera;
use crate::sim::human::{Doing, Human, HumanSample, Intent, PartState, RobotView};
use crate::sim::noise::gauss;
use crate::sim::score::{Labels, Tallies, predict};
use crate::sim::trial::{SimError, TraceFrame, Trial, TrialMetrics, TrialSpec};

/// A seed for one stream of one trial (SplitMix64 of the three numbers).
pub(crate) fn stream_seed(seed: u64, index: u64, stream: u64) -> u64 {
    let mut z = seed ^ index.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// What the metrics accumulate along the way.
#[derive(Debug, Clone, Default)]
struct Score {
    robot_path: PathLength,
    /// The fused wrist's path, at the tracking steps that fused one.
    human_path: PathLength,
    true_human_path: PathLength,
    effort: Effort,
    pushes: u32,
    successful_pushes: u32,
    /// Releases after guidance the human asked for (failure recoveries),
    /// and how many of their pushes assembled the part.
    recoveries: u32,
    recoveries_assembled: u32,
    /// False cooperations: approaches that did not end in guidance the
    /// human asked for (Fig. 6); of those, caught by the VT tree before
    /// any contact.
    abnormal: u32,
    abnormal_caught: u32,
    /// Every `abnormal_detected`, and those while the human did ask for help.
    abnormal_detected: u32,
    help_refused: u32,
    /// The frame-wise accuracies (`crate::sim::score`).
    accuracy: Tallies,
    fusion_error_sum: f64,
    fusion_frames: u64,
}

/// The separate random streams of one trial (the human owns its own).
#[derive(Debug, Clone)]
struct Streams {
    robot: ChaCha8Rng,
    camera: ChaCha8Rng,
    sensor: ChaCha8Rng,
}

/// The last control period's state, for readers between steps.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldState {
    pub t: f64,
    pub human: HumanSample,
    pub tool: Point3<f64>,
    /// The force the sensor measured (N, base frame).
    pub sensed_force: Vector3<f64>,
    pub mode: Mode,
}

/// The simulated workcell: the cell core, and around it the simulated
/// human, cameras, contact and score.
#[derive(Debug, Clone)]
pub struct World {
    spec: TrialSpec,
    max_trial_s: f64,
    push: PushConfig,
    force_noise_n: f64,
    streams: Streams,
    human: Human,
    core: CellCore,
    q: Joints,
    qd: Joints,
    cameras: Vec<SimCamera>,
    parts: Vec<PartState>,
    tick: u64,
    previous_tool: Option<Point3<f64>>,
    /// The part the tool is pressing, so that one press counts once.
    pressing: Option<usize>,
    /// The guidance under way was asked for (the hand grabbed to be helped).
    guided: bool,
    /// A guided release's push has yet to meet its part.
    recovery_push_pending: bool,
    state: Option<WorldState>,
    score: Score,
    completion_s: Option<f64>,
    tick_events: Vec<Event>,
    events: Vec<Event>,
    trace: Vec<TraceFrame>,
    /// The camera reports of the last tracking tick.
    points: Vec<CameraPoint>,
    /// While true, every joint velocity command is zero.
    estopped: bool,
}

impl World {
    /// A world at time 0, the robot at home, the human about to start.
    pub fn new(cell: &Workcell, thresholds: &Thresholds, spec: &TrialSpec) -> Result<Self, SimError> {
        cell.validate()?;
        thresholds.validate()?;
        let cell = cell.in_base_frame();
        let regions = cell.region.clone();
        let mut human_rng = ChaCha8Rng::seed_from_u64(stream_seed(spec.seed, spec.index, 1));
        let streams = Streams {
            robot: ChaCha8Rng::seed_from_u64(stream_seed(spec.seed, spec.index, 2)),
            camera: ChaCha8Rng::seed_from_u64(stream_seed(spec.seed, spec.index, 3)),
            sensor: ChaCha8Rng::seed_from_u64(stream_seed(spec.seed, spec.index, 4)),
        };
        let human = Human::new(cell.human, regions.clone(), ChaCha8Rng::from_rng(&mut human_rng));

        let config = spec.system.flow_config(regions.clone(), *thresholds);
        let core = CellCore::new(&cell, config, WristGate::Fusion)?;
        let seed_q = Joints::new(std::f64::consts::PI, -1.4, 1.6, -1.77, -1.57, 0.0);
        let q = core
            .arm()
            .inverse(&cell.robot.motion.home, &tool_down(), cell.robot.motion.tcp_offset_m, &seed_q)
            .ok_or(SimError::HomeUnreachable(cell.robot.motion.home))?;
        let cameras =
            cell.camera.iter().enumerate().map(|(i, c)| SimCamera::new(i, c.clone(), 0.011 * i as f64)).collect();
        let parts =
            regions.iter().map(|r| if r.is_task() { PartState::Unaligned } else { PartState::Assembled }).collect();
        Ok(World {
            spec: *spec,
            max_trial_s: cell.max_trial_s,
            push: cell.robot.push,
            force_noise_n: cell.robot.force_noise_n,
            streams,
            human,
            core,
            q,
            qd: Joints::zeros(),
            cameras,
            parts,
            tick: 0,
            previous_tool: None,
            pressing: None,
            guided: false,
            recovery_push_pending: false,
            state: None,
            score: Score::default(),
            completion_s: None,
            tick_events: Vec::new(),
            events: Vec::new(),
            trace: Vec::new(),
            points: Vec::new(),
            estopped: false,
        })
    }

    /// The time of the next step (s).
    pub fn t(&self) -> f64 {
        self.tick as f64 * CONTROL_PERIOD_S
    }

    /// True once the human has finished, or the trial ran out of time.
    pub fn done(&self) -> bool {
        self.completion_s.is_some() || self.t() > self.max_trial_s + 1e-9
    }

    /// The last step's state (`None` before the first step).
    pub fn state(&self) -> Option<&WorldState> {
        self.state.as_ref()
    }

    pub fn joints(&self) -> &Joints {
        &self.q
    }

    /// The last joint velocity command, after the velocity limit (rad/s).
    pub fn joint_velocities(&self) -> &Joints {
        &self.qd
    }

    /// The decision flow, for systems that track intentions.
    pub fn itvt(&self) -> Option<&Itvt> {
        self.core.flow()
    }

    pub fn parts(&self) -> &[PartState] {
        &self.parts
    }

    pub fn regions(&self) -> &[Region] {
        self.core.regions()
    }

    /// Holds (or releases) the robot: while held, every joint velocity
    /// command is zero from the next control period on. The world goes on.
    pub fn set_estop(&mut self, estopped: bool) {
        self.estopped = estopped;
    }

    pub fn estopped(&self) -> bool {
        self.estopped
    }

    /// Replaces the decision flow's thresholds from the next tracking step.
    pub fn set_thresholds(&mut self, thresholds: Thresholds) -> Result<(), crate::flow::thresholds::FieldError> {
        self.core.set_thresholds(self.t(), thresholds)
    }

    /// Starts logging every call into the decision flow, from its
    /// configuration on, for recordings and what-if replay (`replay.rs`).
    /// A world without a flow (the baselines) logs nothing.
    pub fn log_flow_inputs(&mut self) {
        self.core.log_calls();
    }

    /// The calls logged since the last take (empty unless logging).
    pub fn take_flow_inputs(&mut self) -> Vec<FlowInput> {
        self.core.take_calls()
    }

    /// The camera reports of the last tracking tick, in the base frame.
    pub fn detections(&self) -> impl Iterator<Item = (&str, crate::robot::fusion::Detection)> + '_ {
        self.points.iter().map(|p| {
            let camera = &self.cameras[p.camera];
            (camera.config.name.as_str(), to_detection(camera.pose(), &camera.config.covariance_camera(), p))
        })
    }

    /// The fused wrist, while the track is fresh.
    pub fn fused_wrist(&self) -> Option<Point3<f64>> {
        self.core.fused_wrist(self.t())
    }

    /// What the simulated human is doing, in a few words.
    pub fn human_activity(&self) -> String {
        self.human.activity()
    }

    /// One control period. Returns the decision flow's events of this period.
    pub fn step(&mut self) -> &[Event] {
        self.tick_events.clear();
        if self.done() {
            // A finished world stands still while its time goes on (a live
            // trial waits for its end): the robot holds, nothing is sensed.
            let t = self.t();
            if let Some(state) = &mut self.state {
                state.t = t;
            }
            self.qd = Joints::zeros();
            self.tick += 1;
            return &self.tick_events;
        }
        let t = self.t();
        let kinematics = self.core.kinematics(&self.q);
        let tool = kinematics.tool_position();
        let tool_velocity = self.previous_tool.map_or(Vector3::zeros(), |p| (tool - p) / CONTROL_PERIOD_S);
        let sample = self.human.step(t, &RobotView { tool, tool_velocity }, &mut self.parts);

        let sensed = self.sense_force(&tool, &sample);
        self.core.observe_force(t, sensed.norm()).expect("a finite force, in time order");
        let links = kinematics.joint_positions();
        for camera in &mut self.cameras {
            camera.capture(t, &sample.wrist, &links, &mut self.streams.camera);
        }
        if self.core.tick_due(t) {
            self.track(t, &tool, &sample, &sensed);
        }
        self.dispatch_events(&tool, &sample);
        let mode = self.serve_queue(t);
        self.control(t, &kinematics, sensed, mode);
        self.account(&tool, &tool_velocity, &sample, &sensed);
        self.state = Some(WorldState { t, human: sample, tool, sensed_force: sensed, mode });
        self.tick += 1;
        if let Some(done) = self.human.done_at() {
            self.completion_s = Some(done);
        }
        &self.tick_events
    }

    /// The contact between the tool and a part (or the table), the pushes it
    /// completes, and the force the sensor reads.
    fn sense_force(&mut self, tool: &Point3<f64>, sample: &HumanSample) -> Vector3<f64> {
        let push = self.push;
        let regions = self.core.regions();
        let under = regions.iter().position(|r| {
            let h = r.half_size.unwrap_or(Vector3::new(0.03, 0.03, 0.0));
            r.is_task() && (tool.x - r.center.x).abs() <= h.x + 0.01 && (tool.y - r.center.y).abs() <= h.y + 0.01
        });
        let surface_z = under.map_or(0.0, |r| regions[r].center.z);
        let part_force = Vector3::new(0.0, 0.0, push.contact_stiffness_n_m * (surface_z - tool.z).max(0.0));
        match (under, part_force.z > push.complete_force_n) {
            (Some(r), true) if self.pressing != Some(r) => {
                self.pressing = Some(r);
                if self.parts[r] == PartState::Aligned {
                    self.score.pushes += 1;
                    let c = self.core.regions()[r].center;
                    let inside = (tool.x - c.x).abs() <= push.tolerance_m && (tool.y - c.y).abs() <= push.tolerance_m;
                    self.parts[r] = if inside { PartState::Assembled } else { PartState::Failed };
                    self.score.successful_pushes += inside as u32;
                    if std::mem::take(&mut self.recovery_push_pending) {
                        self.score.recoveries_assembled += inside as u32;
                    }
                }
            }
            (_, false) => self.pressing = None,
            _ => {}
        }
        let noise = self.force_noise_n;
        let sensor = &mut self.streams.sensor;
        sample.hand_force + part_force + Vector3::new(gauss(sensor, noise), gauss(sensor, noise), gauss(sensor, noise))
    }

    /// The 30 Hz tick: camera reports → fusion → tracking, and the
    /// frame-wise score against the human's true intention.
    fn track(&mut self, t: f64, tool: &Point3<f64>, sample: &HumanSample, sensed: &Vector3<f64>) {
        self.points.clear();
        for camera in &mut self.cameras {
            camera.deliver(t, &mut self.points);
        }
        for point in &self.points {
            let camera = &self.cameras[point.camera];
            self.core.add_detection(to_detection(camera.pose(), &camera.config.covariance_camera(), point), t);
        }
        let estimate = self.core.track(t, Some(*tool)).expect("fused samples are finite and in time order");
        if let Some(estimate) = estimate {
            self.score.human_path.add(estimate.position);
            self.score.fusion_error_sum += (estimate.position - sample.wrist).norm();
            self.score.fusion_frames += 1;
        }
        let frame = self.score_frame(t, tool, sample, sensed);
        if self.spec.record {
            self.trace.push(frame);
        }
    }

    fn score_frame(&mut self, t: f64, tool: &Point3<f64>, sample: &HumanSample, sensed: &Vector3<f64>) -> TraceFrame {
        let (truth_task, truth_cooperation) = self.label_indices(sample);
        let mut frame = TraceFrame {
            t,
            wrist: sample.wrist,
            fused: self.core.last_track().map(|(_, wrist)| wrist),
            tool: *tool,
            mode: self.core.mode(),
            tree: self.core.flow().map(|i| i.tree()),
            force_n: sensed.norm(),
            truth_task,
            predicted_task: None,
            truth_cooperation,
            predicted_cooperation: None,
            predicted_normal: None,
        };
        let Some(itvt) = self.core.flow() else { return frame };
        let filter = itvt.active_filter();
        let predicted = predict(filter.tree(), |id| filter.marginal(id), itvt.tree(), itvt.mode());
        let labels = self.labels(sample);
        self.score.accuracy.add(&predicted, &labels);
        frame.predicted_task = self.label_index(&predicted.task);
        frame.predicted_cooperation = predicted.cooperation;
        frame.predicted_normal = predicted.normal;
        frame
    }

    /// Fig. 8's task label (a region's index, or one past the last for
    /// help) and whether the human wants cooperation (`crate::sim::score`).
    fn label_indices(&self, sample: &HumanSample) -> (usize, bool) {
        let help_label = self.core.regions().len();
        let prep = self.core.regions().iter().position(|r| !r.is_task()).unwrap_or(0);
        // Fig. 8: a recovery runs from the help request until the release,
        // the paper's (force under `release_force_n` for `release_dwell_s`
        // after the hand lets go), in both layers.
        let releasing = self.guided && self.core.mode() == Mode::Guidance;
        let task = match sample.doing {
            _ if releasing => help_label,
            Doing::At(r) => r,
            Doing::Recovering => help_label,
            Doing::Moving => prep,
        };
        (task, sample.intent == Intent::Help || releasing)
    }

    /// A label's index: a region's, or one past the last for help.
    fn label_index(&self, name: &str) -> Option<usize> {
        let regions = self.core.regions();
        if name == names::FAILURE_RECOVERY { Some(regions.len()) } else { regions.iter().position(|r| r.name == name) }
    }

    /// What the human intends at `sample`, by name, as the frame-wise
    /// accuracies score it.
    fn labels(&self, sample: &HumanSample) -> Labels {
        let regions = self.core.regions();
        let name = |i: usize| regions.get(i).map_or(names::FAILURE_RECOVERY, |r| r.name.as_str()).to_owned();
        let (task, cooperation) = self.label_indices(sample);
        let reach = match sample.intent {
            Intent::Region(r) => r,
            Intent::Help => regions.len(),
        };
        Labels { task: name(task), reach: name(reach), cooperation }
    }

    /// What the human intends now, as the frame-wise accuracies score it
    /// (`None` before the first step): a simulated frame's truth.
    pub fn labels_now(&self) -> Option<Labels> {
        self.state.as_ref().map(|s| self.labels(&s.human))
    }

    /// Hands this period's events to the controller, and counts them.
    fn dispatch_events(&mut self, tool: &Point3<f64>, sample: &HumanSample) {
        // Both `abnormal_detected` and a contact end an approach (the flow
        // raises them only then), the first before any contact.
        let asking = sample.intent == Intent::Help;
        for event in self.core.events() {
            match &event.kind {
                EventKind::AbnormalDetected => {
                    self.score.abnormal_detected += 1;
                    if asking {
                        self.score.help_refused += 1;
                    } else {
                        self.score.abnormal += 1;
                        self.score.abnormal_caught += 1;
                    }
                }
                EventKind::Contact { .. } => {
                    // Guidance asked for, or a hand counteracting a robot it
                    // did not want.
                    if !asking {
                        self.score.abnormal += 1;
                    }
                    self.guided = asking;
                }
                EventKind::Release { .. } => {
                    let guided = std::mem::take(&mut self.guided);
                    self.score.recoveries += guided as u32;
                    self.recovery_push_pending |= guided;
                }
                _ => {}
            }
        }
        self.core.dispatch_events(tool);
        self.tick_events = self.core.take_events();
        self.events.extend_from_slice(&self.tick_events);
    }

    /// The controller takes the next queued push when it is free, off by
    /// the robot's push error; returns the mode to control in.
    fn serve_queue(&mut self, t: f64) -> Mode {
        let e = self.push.error_m;
        let rng = &mut self.streams.robot;
        self.core
            .serve_queue(t, || if e > 0.0 { [rng.random_range(-e..=e), rng.random_range(-e..=e)] } else { [0.0; 2] })
    }

    fn control(&mut self, t: f64, kinematics: &Kinematics, sensed: Vector3<f64>, mode: Mode) {
        let robot = RobotState { q: &self.q, kinematics, force: sensed, speed_scaling: 1.0 };
        self.qd = self.core.control(t, &robot, mode);
        if self.estopped {
            self.qd = Joints::zeros();
        }
        self.q += self.qd * CONTROL_PERIOD_S;
    }

    /// Table I's paths and effort, as `crate::robot::measure` defines them:
    /// what a recording measures (the sensed force while the hand is on
    /// the tool), so that `tandem eval` and a recorded trial agree.
    fn account(
        &mut self,
        tool: &Point3<f64>,
        tool_velocity: &Vector3<f64>,
        sample: &HumanSample,
        sensed: &Vector3<f64>,
    ) {
        self.score.robot_path.add(*tool);
        self.score.true_human_path.add(sample.wrist);
        if hand_on_tool(self.spec.system, self.core.mode()) {
            let force_n = sensed.norm();
            self.score.effort.add(force_n, force_n * tool_velocity.norm(), CONTROL_PERIOD_S);
        }
        self.previous_tool = Some(*tool);
    }

    /// Ends the trial: its metrics, events and (if recorded) trace.
    pub fn into_trial(self) -> Trial {
        let system = self.spec.system;
        // An approach still under way at the end, towards a hand that does
        // not want it, is a false cooperation too.
        let approaching = self.core.mode() == Mode::Approach;
        let unanswered = approaching && self.state.is_some_and(|s| s.human.intent != Intent::Help);
        let s = &self.score;
        let completion_s = self.completion_s.unwrap_or(self.max_trial_s);
        let task_regions = self.core.regions().iter().zip(&self.parts).filter(|(r, _)| r.is_task());
        let tracks = system.flow().is_some();
        let hit = system.is_hit();
        let itvt = system == System::HitItvt;
        let metrics = TrialMetrics {
            completion_s,
            finished: self.completion_s.is_some(),
            robot_path_m: s.robot_path.length_m(),
            human_path_m: s.human_path.length_m(),
            true_human_path_m: s.true_human_path.length_m(),
            human_force_n: s.effort.mean_force_n(completion_s, CONTROL_PERIOD_S),
            human_energy_j: s.effort.energy_j(),
            failures: task_regions.filter(|(_, p)| **p != PartState::Assembled).count() as u32,
            abandoned: self.parts.iter().filter(|p| **p == PartState::Abandoned).count() as u32,
            failure_recoveries: hit.then_some(s.recoveries),
            recoveries_assembled: hit.then_some(s.recoveries_assembled),
            abnormal: hit.then_some(s.abnormal + unanswered as u32),
            abnormal_caught: hit.then_some(s.abnormal_caught),
            abnormal_detected: itvt.then_some(s.abnormal_detected),
            help_refused: itvt.then_some(s.help_refused),
            pushes: s.pushes,
            successful_pushes: s.successful_pushes,
            task_accuracy: if tracks { s.accuracy.task.ratio() } else { None },
            task_accuracy_reach: if tracks { s.accuracy.task_reach.ratio() } else { None },
            interaction_accuracy: if hit { s.accuracy.interaction.ratio() } else { None },
            verification_accuracy: if itvt { s.accuracy.verification.ratio() } else { None },
            fusion_error_m: if s.fusion_frames > 0 { s.fusion_error_sum / s.fusion_frames as f64 } else { 0.0 },
        };
        let mut labels: Vec<String> = self.core.regions().iter().map(|r| r.name.clone()).collect();
        labels.push(names::FAILURE_RECOVERY.to_owned());
        Trial { system, index: self.spec.index, metrics, events: self.events, trace: self.trace, labels }
    }
}

/// Runs one trial on `cell` (workcell frame) with `thresholds`, to the end.
pub fn run_trial(cell: &Workcell, thresholds: &Thresholds, spec: &TrialSpec) -> Result<Trial, SimError> {
    let mut world = World::new(cell, thresholds, spec)?;
    while !world.done() {
        world.step();
    }
    Ok(world.into_trial())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_human_lets_go_of_a_guided_tool_only_at_rest_and_its_push_assembles_the_part() {
        let mut let_go = 0;
        for index in 0..4 {
            let spec = TrialSpec { system: System::HitItvt, seed: 21, index, record: false };
            let mut world = World::new(&Workcell::default(), &Thresholds::default(), &spec).unwrap();
            let (mut previous, mut previous_tool): (String, Option<Point3<f64>>) = (String::new(), None);
            while !world.done() {
                world.step();
                let activity = world.human_activity();
                let tool = world.state().unwrap().tool;
                if previous.starts_with("guiding") && activity.starts_with("waiting for a push") {
                    let speed = (tool - previous_tool.unwrap()).norm() / CONTROL_PERIOD_S;
                    // At rest, or the robot already pushing on its own.
                    let pushing = tool.z < world.state().unwrap().human.wrist.z - 0.02;
                    assert!(speed < 0.003 || pushing, "trial {index}: let go at {speed:.4} m/s");
                    let_go += 1;
                }
                if activity != "idle" {
                    previous = activity; // (a step ends a period before the next begins)
                }
                previous_tool = Some(tool);
            }
            let m = world.into_trial().metrics;
            assert_eq!(m.recoveries_assembled, m.failure_recoveries, "trial {index}: every guided push assembled");
        }
        assert!(let_go > 0, "the trials had guided recoveries");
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
    fn an_estop_stops_every_joint_in_the_next_period_and_resume_restores_motion() {
        let spec = TrialSpec { system: System::HitItvt, seed: 4, index: 0, record: false };
        let mut world = World::new(&Workcell::default(), &Thresholds::default(), &spec).unwrap();
        // Run until the robot moves.
        while world.joint_velocities().amax() < 0.05 {
            world.step();
            assert!(world.t() < 60.0, "the robot never moved");
        }
        world.set_estop(true);
        let q = *world.joints();
        for _ in 0..500 {
            world.step();
            assert_eq!(*world.joint_velocities(), Joints::zeros());
        }
        assert_eq!(*world.joints(), q, "held in place");
        world.set_estop(false);
        let mut moved = false;
        for _ in 0..5000 {
            world.step();
            moved |= world.joint_velocities().amax() > 0.0;
        }
        assert!(moved, "motion resumes");
    }

    #[test]
    fn stepping_exposes_the_state_between_steps() {
        let spec = TrialSpec { system: System::HitItvt, seed: 4, index: 0, record: false };
        let mut world = World::new(&Workcell::default(), &Thresholds::default(), &spec).unwrap();
        assert!(world.state().is_none());
        let mut events = 0;
        for _ in 0..2500 {
            events += world.step().len();
        }
        let state = world.state().unwrap();
        assert!((state.t - 2499.0 * CONTROL_PERIOD_S).abs() < 1e-9);
        assert!((world.t() - 5.0).abs() < 1e-9);
        assert!(world.joint_velocities().iter().all(|v| v.abs() <= 0.3 * std::f64::consts::PI + 1e-12));
        assert!(world.itvt().is_some());
        assert!(!world.human_activity().is_empty());
        assert!(events <= world.clone().into_trial().events.len());
    }
}

#[cfg(test)]
mod trial_tests {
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
    fn a_recorded_trial_keeps_a_30_hz_trace() {
        let t = trial(System::HitItvt, 3, true);
        let frames = t.trace.len() as f64;
        let expected = t.metrics.completion_s * 30.0;
        assert!((frames - expected).abs() < 2.0, "{frames} frames for {} s", t.metrics.completion_s);
        assert!(trial(System::HitItvt, 3, false).trace.is_empty());
    }
}
