//! One simulated trial of the four-pair assembly (HIT-ITVT, 500 Hz control,
//! 30 Hz tracking, two cameras) on one core. Target: at least 100 times
//! faster than real time. Prints the real-time factor it measured, then
//! criterion's figures.
//!
//! Run: `cargo bench -p tandem-shared --bench trial`

use std::hint::black_box;
use std::time::Instant;

use criterion::{Criterion, criterion_group, criterion_main};
use tandem_shared::Thresholds;
use tandem_shared::robot::controller::System;
use tandem_shared::robot::workcell::Workcell;
use tandem_shared::sim::trial::TrialSpec;
use tandem_shared::sim::world::run_trial;

fn bench_trial(c: &mut Criterion) {
    let cell = Workcell::default();
    let thresholds = Thresholds::default();
    for system in [System::HitItvt, System::Cooperation] {
        // Real-time factor over a few different trials.
        let (mut simulated_s, mut wall_s) = (0.0, 0.0);
        for index in 0..5 {
            let spec = TrialSpec { system, seed: 42, index, record: false };
            let start = Instant::now();
            let trial = run_trial(&cell, &thresholds, &spec).unwrap();
            wall_s += start.elapsed().as_secs_f64();
            simulated_s += trial.metrics.completion_s;
        }
        println!(
            "{}: {simulated_s:.0} s simulated in {wall_s:.3} s wall: {:.0}x real time on one core",
            system.as_str(),
            simulated_s / wall_s
        );
        let spec = TrialSpec { system, seed: 42, index: 0, record: false };
        let mut group = c.benchmark_group("trial");
        group.sample_size(10);
        group.bench_function(system.as_str(), |b| b.iter(|| black_box(run_trial(&cell, &thresholds, &spec).unwrap())));
        group.finish();
    }
}

criterion_group!(benches, bench_trial);
criterion_main!(benches);
