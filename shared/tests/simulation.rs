//! The simulated workcell end to end: every system completes its trials
//! driven by the simulated human, and perception fusion holds up with either
//! camera missing.

use nalgebra::Point3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tandem_shared::Thresholds;
use tandem_shared::robot::camera::to_detection;
use tandem_shared::robot::controller::System;
use tandem_shared::robot::fusion::{FusionParams, WristFusion};
use tandem_shared::robot::workcell::{Workcell, default_cameras};
use tandem_shared::sim::camera::SimCamera;
use tandem_shared::sim::trial::{TrialMetrics, TrialSpec};
use tandem_shared::sim::world::run_trial;

const TRIALS: u64 = 8;

fn trials(system: System) -> Vec<TrialMetrics> {
    (0..TRIALS)
        .map(|index| {
            let spec = TrialSpec { system, seed: 2026, index, record: false };
            run_trial(&Workcell::default(), &Thresholds::default(), &spec).unwrap().metrics
        })
        .collect()
}

fn assembled_share(metrics: &[TrialMetrics]) -> f64 {
    let parts = 4.0 * metrics.len() as f64;
    1.0 - metrics.iter().map(|m| m.failures as f64).sum::<f64>() / parts
}

#[test]
fn every_system_completes_its_trials() {
    for system in System::ALL {
        for (i, m) in trials(system).iter().enumerate() {
            assert!(m.finished, "{} trial {i} ran out of time: {m:?}", system.as_str());
            assert!(m.completion_s > 20.0, "four parts take time: {m:?}");
        }
    }
}

#[test]
fn the_hit_systems_and_the_cooperation_baseline_assemble_the_parts() {
    for system in [System::Cooperation, System::HitIt, System::HitItvt] {
        let metrics = trials(system);
        let share = assembled_share(&metrics);
        assert!(share >= 0.8, "{}: {:.0}% of parts assembled", system.as_str(), 100.0 * share);
    }
}

#[test]
fn the_coexistence_baseline_pushes_each_part_once_and_never_recovers() {
    for m in trials(System::Coexistence) {
        assert!(m.pushes <= 4, "one push per part: {m:?}");
        assert_eq!(m.failure_recoveries, None);
        assert_eq!(m.failures, 4 - m.successful_pushes, "a failed push stays failed: {m:?}");
    }
}

#[test]
fn only_hit_itvt_verifies_cooperation() {
    // A verification accuracy exists once the VT tree has been active.
    let itvt = trials(System::HitItvt);
    assert!(itvt.iter().all(|m| m.abnormal_detected.is_some()));
    assert!(itvt.iter().any(|m| m.verification_accuracy.is_some()));
    let it = trials(System::HitIt);
    assert!(it.iter().all(|m| m.abnormal_detected.is_none() && m.verification_accuracy.is_none()));
}

/// Mean fusion error over a wrist moving through the workcell, with the
/// cameras given (by index into the default pair).
fn fusion_error(cameras: &[usize]) -> f64 {
    let configs = default_cameras();
    let mut sims: Vec<SimCamera> =
        cameras.iter().map(|&i| SimCamera::new(i, configs[i].clone(), 0.011 * i as f64)).collect();
    let mut fusion = WristFusion::new(FusionParams::default());
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let wrist = |t: f64| Point3::new(0.55 + 0.12 * (0.7 * t).cos(), 0.25 * (0.5 * t).sin(), 0.12 + 0.04 * t.sin());
    let (mut sum, mut n) = (0.0, 0);
    let mut points = Vec::new();
    for tick in 0..(60 * 500) {
        let t = tick as f64 / 500.0;
        for cam in &mut sims {
            cam.capture(t, &wrist(t), &[], &mut rng);
        }
        if tick % 17 == 0 {
            points.clear();
            for cam in &mut sims {
                cam.deliver(t, &mut points);
            }
            for p in &points {
                let cam = sims.iter().find(|c| c.index == p.camera).unwrap();
                fusion.add(to_detection(cam.pose(), &cam.config.covariance_camera(), p));
            }
            if let Some(e) = fusion.estimate(t)
                && t > 1.0
            {
                sum += (e.position - wrist(t)).norm();
                n += 1;
            }
        }
    }
    assert!(n > 1500, "the track kept going ({n} estimates)");
    sum / n as f64
}

#[test]
fn fusion_tracks_the_wrist_with_either_camera_missing() {
    let both = fusion_error(&[0, 1]);
    let top = fusion_error(&[0]);
    let side = fusion_error(&[1]);
    eprintln!("fusion error: both {both:.4} m, top only {top:.4} m, side only {side:.4} m");
    assert!(both < 0.015, "both cameras: {both}");
    assert!(top < 0.025 && side < 0.025, "one camera: top {top}, side {side}");
    assert!(both < top.min(side), "two views beat one");
}

#[test]
fn each_mode_changing_event_names_the_mode_the_flow_is_in_after_it() {
    use tandem_shared::sim::world::World;
    let spec = TrialSpec { system: System::HitItvt, seed: 3, index: 0, record: false };
    let mut world = World::new(&Workcell::default(), &Thresholds::default(), &spec).unwrap();
    let mut changes = 0;
    while !world.done() && world.t() < 120.0 {
        let last = world.step().iter().rev().find_map(|e| e.kind.mode_after());
        if let Some(mode) = last {
            changes += 1;
            assert_eq!(mode, world.itvt().unwrap().mode(), "at {} s", world.t());
        }
    }
    assert!(changes >= 3, "the trial should change modes ({changes})");
}
