//! The simulated workcell as a [`Plant`](super::Plant): a
//! [`World`](tandem_shared::sim::world::World) per trial.

use tandem_shared::Thresholds;
use tandem_shared::flow::calls::FlowInput;
use tandem_shared::flow::cell::names;
use tandem_shared::flow::itvt::Event;
use tandem_shared::protocol::{DetectionReport, ErrorCode, ForceSample, PlantFrame, ProtocolError, StateFrame, Truth};
use tandem_shared::robot::controller::System;
use tandem_shared::sim::human::{Intent, PartState};
use tandem_shared::sim::participant::SimParticipant;
use tandem_shared::sim::trial::TrialSpec;
use tandem_shared::sim::world::World;

use super::{LiveConfig, Plant};

/// The simulated workcell: a [`World`] per trial.
pub struct SimPlant {
    config: LiveConfig,
    /// The study's participant, once a trial names one.
    participant: Option<SimParticipant>,
    world: World,
    /// The world's trial index.
    trial: u64,
    /// Force samples since the last frame.
    forces: Vec<ForceSample>,
}

impl SimPlant {
    pub fn new(config: LiveConfig) -> anyhow::Result<Self> {
        let world = new_world(&config, None, 0)?;
        Ok(SimPlant { config, participant: None, world, trial: 0, forces: Vec::new() })
    }
}

/// Trial `trial` of the configured seed and human, or of `participant`'s.
pub(super) fn new_world(
    config: &LiveConfig,
    participant: Option<&SimParticipant>,
    trial: u64,
) -> anyhow::Result<World> {
    let seed = participant.map_or(config.seed, |p| p.seed);
    let spec = TrialSpec { system: config.system, seed, index: trial, record: false };
    let world = match participant {
        Some(p) => World::new(&p.cell(&config.cell), &config.thresholds, &spec),
        None => World::new(&config.cell, &config.thresholds, &spec),
    };
    let mut world = world?;
    world.log_flow_inputs();
    Ok(world)
}

impl Plant for SimPlant {
    fn simulated(&self) -> bool {
        true
    }

    fn step(&mut self) -> Vec<Event> {
        let events = self.world.step().to_vec();
        if let Some(state) = self.world.state() {
            self.forces.push(ForceSample { t: state.t, force_n: state.sensed_force.norm() });
        }
        events
    }

    fn t(&self) -> f64 {
        self.world.t()
    }

    fn trial_over(&self) -> bool {
        self.world.done()
    }

    fn start_trial(&mut self, index: u64) -> anyhow::Result<()> {
        let estopped = self.world.estopped();
        self.world = new_world(&self.config, self.participant.as_ref(), index)?;
        self.world.set_estop(estopped);
        self.trial = index;
        Ok(())
    }

    fn set_participant(&mut self, participant: Option<&str>) {
        self.participant = participant.map(|id| SimParticipant::of(self.config.seed, id));
    }

    fn held(&self) -> bool {
        self.world.estopped()
    }

    fn system(&self) -> System {
        self.config.system
    }

    fn set_system(&mut self, system: System) -> Result<(), ProtocolError> {
        let before = std::mem::replace(&mut self.config.system, system);
        self.start_trial(self.trial).map_err(|e| {
            self.config.system = before;
            ProtocolError::new(ErrorCode::Internal, e.to_string())
        })
    }

    fn set_estop(&mut self, estopped: bool) -> Result<(), ProtocolError> {
        self.world.set_estop(estopped);
        Ok(())
    }

    fn thresholds(&self) -> Thresholds {
        self.world.itvt().map_or(self.config.thresholds, |i| *i.thresholds())
    }

    fn set_thresholds(&mut self, thresholds: Thresholds) -> Result<(), ProtocolError> {
        self.world.set_thresholds(thresholds)?;
        self.config.thresholds = thresholds;
        Ok(())
    }

    fn take_flow_inputs(&mut self) -> Vec<FlowInput> {
        self.world.take_flow_inputs()
    }

    fn fail_safe(&mut self) {
        self.world.set_estop(true);
    }

    fn frame(&mut self) -> StateFrame {
        let world = &self.world;
        let state = world.state();
        let labels = world.regions();
        let truth = state.map(|s| Truth {
            task: match s.human.intent {
                Intent::Region(r) => labels[r].name.clone(),
                Intent::Help => names::FAILURE_RECOVERY.to_owned(),
            },
            cooperation: s.human.intent == Intent::Help,
            activity: world.human_activity(),
            finished: world.done(),
            unassembled: labels
                .iter()
                .zip(world.parts())
                .filter(|(r, p)| r.is_task() && **p != PartState::Assembled)
                .map(|(r, _)| r.name.clone())
                .collect(),
            labels: world.labels_now(),
        });
        let plant = PlantFrame {
            t: state.map_or(0.0, |s| s.t),
            wrist: world.fused_wrist(),
            detections: world.detections().map(|(camera, d)| DetectionReport::new(camera, &d)).collect(),
            end_effector: state.map(|s| s.tool),
            joints: Some(*world.joints()),
            velocities: *world.joint_velocities(),
            forces: std::mem::take(&mut self.forces),
            estopped: world.estopped(),
            stale: Vec::new(),
            truth,
            system: self.config.system,
        };
        StateFrame::assemble(world.itvt(), plant)
    }
}
