//! Benchmark of a study at the paper's scale (Sec. V-A): 10 participants,
//! 4 systems, 6 trials each, every trial held open for 180 s of simulated
//! time (the paper's trials took about 3 minutes), recorded through
//! `tandem serve --study` by `tandem study simulate --trial-s 180`.
//! It prints:
//! - a 40-trial study (5 × 4 × 2), from plan to report, in wall time;
//! - the paper-scale study's recordings: their size and how long they took;
//! - `tandem study report` over them (target: under 10 s);
//! - the Study page's update after a trial's end: from `trial_end` sent to
//!   the operator's new `study_tables` (target: under 1 s), and the first
//!   tables after a server starts on the folder.
//!
//! Run: `cargo bench -p tandem-server --bench study`. Set
//! `TANDEM_BENCH_STUDY=DIR` to reuse a paper-scale folder made before.

#[path = "../support/mod.rs"]
mod support;

use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::json;
use support::server::Server;
use support::tandem;

const SYSTEMS: &str = "coexistence,cooperation,hit-it,hit-itvt";
const RUNS: usize = 3;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn timed(args: &[&dyn AsRef<std::ffi::OsStr>]) -> f64 {
    let started = Instant::now();
    let out = tandem(args);
    assert_eq!(out.code, 0, "{}", out.stderr);
    started.elapsed().as_secs_f64()
}

fn new_study(dir: &Path, participants: &str, trials: &str, order: &str) {
    timed(&[
        &"study",
        &"new",
        &dir,
        &"--participants",
        &participants,
        &"--trials",
        &trials,
        &"--systems",
        &SYSTEMS,
        &"--order",
        &order,
    ]);
}

fn folder_mb(dir: &Path) -> f64 {
    std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().metadata().unwrap().len() as f64).sum::<f64>() / 1e6
}

#[tokio::main(flavor = "current_thread")]
async fn main() {
    let scratch = tempfile::tempdir().unwrap();

    let small = scratch.path().join("forty");
    let started = Instant::now();
    new_study(&small, "5", "2", "balanced-latin");
    let simulated = timed(&[&"study", &"simulate", &small, &"--seed", &"1"]);
    let reported = timed(&[&"study", &"report", &small]);
    println!(
        "40-trial study, plan to report: {:.1} s (simulate {simulated:.1} s, report {reported:.2} s; {:.0} MB of sessions)",
        started.elapsed().as_secs_f64(),
        folder_mb(&small)
    );

    let paper = match std::env::var_os("TANDEM_BENCH_STUDY") {
        Some(dir) => std::path::PathBuf::from(dir),
        None => {
            let dir = scratch.path().join("paper");
            new_study(&dir, "10", "6", "paper");
            let took = timed(&[&"study", &"simulate", &dir, &"--seed", &"1", &"--trial-s", &"180"]);
            println!("paper scale (10 × 4 × 6 trials of 180 s): simulated and recorded in {took:.1} s");
            dir
        }
    };
    println!("paper scale: {:.0} MB of sessions", folder_mb(&paper));
    let reports: Vec<f64> = (0..RUNS).map(|_| timed(&[&"study", &"report", &paper, &"--format", &"json"])).collect();
    println!("tandem study report at the paper's scale: median {:.2} s of {RUNS} (target < 10 s)", median(reports));

    let server = Server::start_with(&["--study", paper.to_str().unwrap()]);
    let mut operator = server.connect().await;
    operator.next_of("hello").await;
    let signed_in = Instant::now();
    operator.command(json!({"type": "auth", "id": 1, "token": server.token})).await;
    let mut tables = operator.next_of("study_tables").await;
    while tables["trials"].as_u64().unwrap() < 240 {
        tables = operator.next_of("study_tables").await;
    }
    println!("the Study page's first tables after the server started: {:.2} s", signed_in.elapsed().as_secs_f64());
    let mut updates = Vec::new();
    for k in 0..RUNS as u64 {
        operator.command(json!({"type": "trial_start", "id": 10 + 2 * k})).await;
        tokio::time::sleep(Duration::from_millis(500)).await;
        let ended = Instant::now();
        operator.command(json!({"type": "trial_end", "id": 11 + 2 * k, "outcome": "completed"})).await;
        let wanted = 241 + k;
        while operator.next_of("study_tables").await["trials"].as_u64().unwrap() < wanted {}
        updates.push(ended.elapsed().as_secs_f64() * 1e3);
    }
    println!(
        "the Study page's tables after a trial's end at the paper's scale: median {:.0} ms of {RUNS}, each {updates:.0?} (target < 1000 ms)",
        median(updates.clone())
    );
}
