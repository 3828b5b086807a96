//! The simulated workcell as a [`Plant`](super::Plant): a
//! [`World`](tandem_shared::sim::world::World) per trial.

use tandem_shared::Thresholds;
use tandem_shared::flow::calls::FlowInput;
use tandem_shared::flow::cell::names;
use tandem_shared::flow::itvt::Event;
use tandem_shared::protocol::{DetectionReport, ErrorCode, ForceSample, PlantFrame, ProtocolError, StateFrame, Truth};
use tandem_shared::robot::controller::System;
use tandem_shared::sim::human::Intent;
use tandem_shared::sim::trial::TrialSpec;
use tandem_shared::sim::world::World;

use super::{LiveConfig, Plant};

/// The simulated workcell: a [`World`] per trial.
pub struct SimPlant {
    config: LiveConfig,
    world: World,
    /// The world's trial index.
    trial: u64,
    /// Force samples since the last frame.
    forces: Vec<ForceSample>,
}

impl SimPlant {
    pub fn new(config: LiveConfig) -> anyhow::Result<Self> {
        let world = new_world(&config, 0)?;
        Ok(SimPlant { config, world, trial: 0, forces: Vec::new() })
    }
}

pub(super) fn new_world(config: &LiveConfig, trial: u64) -> anyhow::Result<World> {
    let spec = TrialSpec { system: config.system, seed: config.seed, index: trial, record: false };
    let mut world = World::new(&config.cell, &config.thresholds, &spec)?;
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
        self.world = new_world(&self.config, index)?;
        self.world.set_estop(estopped);
        self.trial = index;
        Ok(())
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
