//! Benchmark of `tandem serve --ros` against the rclpy peer
//! (`tests/peers/ros_peer.py`, a fake UR5e driver and two cameras), in two parts:
//!
//! 1. **Rates and latency**: the time from a wrench message's header stamp
//!    (the peer's clock at publication) to the publication of the first
//!    command Tandem computed with it (p50/p99/max), and the message rates
//!    held both ways.
//! 2. **Faults**: for each fault, while the arm moves, the time from the
//!    fault to the hold at the peer, p50/p99 over `TANDEM_BENCH_REPS`
//!    repetitions (20 by default). The hold is when the peer's arm stops for
//!    good (kill -9, a panicking control step, a failed node thread,
//!    SIGTERM) or when the commands it hears become holds (a protective
//!    stop, which stops the arm by itself; stale joint states, where the
//!    100 ms staleness limit is part of the figure).
//!
//! The peer and Tandem share this machine's clock. Inside a private network
//! namespace where possible.
//!
//! Run: `cargo bench -p tandem-server --bench ros --features fault-injection`
//! (after `scripts/setup.sh`; without the feature the two injected faults
//! are left out).

#[path = "../support/mod.rs"]
mod support;

use std::time::Duration;

use support::ros::{
    Peer, hold_after, in_private_network, kick_until_moving, moved_between, ros_config, sign_in, still_after, wall_now,
};
use support::server::{Client, Server};

/// The rates are counted over this window, from 2 s after the resume.
const WINDOW: Duration = Duration::from_secs(12);

fn main() {
    in_private_network(&[], || {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        let scratch = support::Scratch::new();
        let config = ros_config(&scratch, "");
        let start = || Server::start_with(&["--ros", "--config", config.to_str().unwrap()]);
        let reps: usize = std::env::var("TANDEM_BENCH_REPS").ok().and_then(|r| r.parse().ok()).unwrap_or(20);

        let mut server = start();
        let mut peer = Peer::start("steady", 3600.0, &[]);
        rates(&runtime, &server, &mut peer);

        let mut faults: Vec<(&str, Vec<f64>)> = Vec::new();
        let mut injected = vec!["kill -9", "SIGTERM"];
        if cfg!(feature = "fault-injection") {
            injected.extend(["control step panic", "node thread failure"]);
        }
        // TANDEM_BENCH_FAULTS=panic,stop... runs only the faults whose names
        // contain one of the words.
        let only = std::env::var("TANDEM_BENCH_FAULTS").ok();
        let chosen = |name: &str| only.as_deref().is_none_or(|o| o.split(',').any(|w| name.contains(w)));
        injected.retain(|f| chosen(f));
        // Faults that end the server: a fresh one for each repetition.
        for fault in injected {
            let mut at = Vec::new();
            for rep in 0..reps {
                eprintln!("{fault}: repetition {}", rep + 1);
                let t = runtime.block_on(async {
                    let mut operator = resumed(&server).await;
                    moving(&mut peer, &mut operator).await;
                    let t = wall_now();
                    inject(&mut server, fault).await;
                    t
                });
                at.push(t);
                // The next rep starts once this one has settled.
                std::thread::sleep(Duration::from_millis(300));
                drop(server);
                server = start();
            }
            faults.push((fault, at));
        }
        // Faults the robot recovers from: one server, an operator's resume
        // after each.
        let mut peer_side = Vec::new();
        for (fault, clear) in [("protective_stop", "clear_protective_stop"), ("stop_joints", "start_joints")] {
            if !chosen(fault) {
                continue;
            }
            let times = runtime.block_on(async {
                let mut operator = resumed(&server).await;
                let mut times = Vec::new();
                for rep in 0..reps {
                    eprintln!("{fault}: repetition {}", rep + 1);
                    moving(&mut peer, &mut operator).await;
                    times.push(wall_now());
                    peer.say(fault);
                    tokio::time::sleep(Duration::from_millis(400)).await;
                    peer.say(clear);
                    resume(&mut operator).await;
                }
                times
            });
            peer_side.push((fault, times));
        }
        drop(server);
        peer.say("quit");
        let report = peer.report();

        println!("fault → hold at the peer, {reps} repetitions each, while the arm moves:");
        println!("| fault | p50 (ms) | p99 (ms) | max (ms) |");
        println!("|---|---|---|---|");
        for (fault, at) in faults {
            // A repetition whose arm had stopped by itself before the fault
            // measures nothing: it is left out, and counted.
            let (moving, still): (Vec<f64>, Vec<f64>) = at.iter().partition(|t| moved_between(&report, *t - 0.02, **t));
            if !still.is_empty() {
                println!("({fault}: {} repetitions left out, the arm had stopped before the fault)", still.len());
            }
            let latencies = moving.iter().filter_map(|t| still_after(&report, *t, 0.2).map(|s| s - t)).collect();
            row(fault, latencies, moving.len());
        }
        for (fault, times) in peer_side {
            let latencies = times
                .iter()
                .filter_map(|t| {
                    let applied = report["events"]
                        .as_array()?
                        .iter()
                        .find(|e| e[1] == fault && e[0].as_f64().is_some_and(|at| at >= *t))?;
                    let applied = applied[0].as_f64()?;
                    hold_after(&report, applied, 0.2).map(|h| h - applied)
                })
                .collect();
            let name = if fault == "stop_joints" { "stale joint states (limit 100 ms)" } else { "protective stop" };
            row(name, latencies, times.len());
        }
        println!("(MoveIt Servo halts after 100 ms without commands: incoming_command_timeout)");
    });
}

fn row(fault: &str, mut latencies: Vec<f64>, reps: usize) {
    latencies.sort_by(f64::total_cmp);
    let at =
        |p: f64| latencies.get(((latencies.len() as f64 - 1.0) * p).round() as usize).map_or(f64::NAN, |v| v * 1e3);
    let missing = reps - latencies.len();
    let note = if missing > 0 { format!(" ({missing} without a hold)") } else { String::new() };
    println!("| {fault}{note} | {:.1} | {:.1} | {:.1} |", at(0.5), at(0.99), at(1.0));
}

/// Signs in and resumes as soon as nothing holds the robot.
async fn resumed(server: &Server) -> Client {
    let mut operator = sign_in(server).await;
    resume(&mut operator).await;
    operator
}

async fn resume(operator: &mut Client) {
    let deadline = std::time::Instant::now() + Duration::from_secs(10);
    loop {
        let reply = operator.command(serde_json::json!({"type": "resume", "id": 7})).await;
        if reply["ok"] == true {
            return;
        }
        assert!(std::time::Instant::now() < deadline, "never resumed: {reply}");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

async fn moving(peer: &mut Peer, operator: &mut Client) {
    kick_until_moving(peer, operator).await;
}

async fn inject(server: &mut Server, fault: &str) {
    match fault {
        "kill -9" => {
            server.child.kill().unwrap();
            server.child.wait().unwrap();
        }
        // SAFETY: kill(2) on our own child's pid.
        "SIGTERM" => assert_eq!(unsafe { libc::kill(server.child.id() as i32, libc::SIGTERM) }, 0),
        _ => {
            let kind = if fault == "control step panic" { "control_panic" } else { "node_failure" };
            let auth = format!("Bearer {}", server.token);
            let (status, body) =
                server.http("POST", &format!("/api/faults/{kind}"), &[("Authorization", &auth)], "").await;
            assert_eq!(status, 200, "{body}");
        }
    }
}

/// Part 1: the rates both ways and the wrench-to-command latency.
fn rates(runtime: &tokio::runtime::Runtime, server: &Server, peer: &mut Peer) {
    let (first, ros) = runtime.block_on(async {
        let mut operator = resumed(server).await;
        moving(peer, &mut operator).await;
        let snapshot = || async {
            let (status, ros) = server.http("GET", "/api/ros", &[], "").await;
            assert_eq!(status, 200, "{ros}");
            serde_json::from_str::<serde_json::Value>(&ros).unwrap()
        };
        tokio::time::sleep(Duration::from_secs(2)).await;
        let first = snapshot().await;
        for _ in 0..WINDOW.as_secs() {
            peer.say("kick"); // the arm keeps moving
            tokio::time::sleep(Duration::from_secs(1)).await;
        }
        (first, snapshot().await)
    });
    let rate = |path: [&str; 2]| {
        let n = |v: &serde_json::Value| v[path[0]][path[1]].as_f64().unwrap_or(0.0);
        (n(&ros) - n(&first)) / WINDOW.as_secs_f64()
    };
    let latency = &ros["wrench_to_command_us"];
    let ms = |v: &serde_json::Value| v.as_f64().map_or(f64::NAN, |us| us / 1e3);
    println!(
        "wrench → command: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms ({} samples, the last 8 s)",
        ms(&latency["p50"]),
        ms(&latency["p99"]),
        ms(&latency["max"]),
        latency["samples"]
    );
    println!(
        "over {} s: tandem received: joint states {:.1} Hz, wrench {:.1} Hz, wrist points {:.1}/s; published: commands {:.1} Hz, \
         intentions {:.1} Hz; lost {} inputs, {} publish failures, {} watchdog holds",
        WINDOW.as_secs(),
        rate(["received", "joint_states"]),
        rate(["received", "wrench"]),
        rate(["received", "wrist"]),
        rate(["published", "commands"]),
        rate(["published", "intentions"]),
        ros["inputs_lost"],
        ros["publish_failures"],
        ros["watchdog_holds"],
    );
}
