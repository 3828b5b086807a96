//! Benchmark of `tandem serve --ros` against the rclpy peer
//! (`tests/ros_peer.py`, a fake UR5e driver and two cameras): the time from
//! a wrench message's header stamp (the peer's clock at publication) to the
//! publication of the first command Tandem computed with it (p50/p99/max),
//! and the message rates held both ways. The peer and Tandem share this
//! machine's clock. Inside a private network namespace where possible.
//!
//! Run: `cargo bench -p tandem-server --bench ros` (after `scripts/setup.sh`).

mod support;

use std::time::Duration;

use support::ros::{in_private_network, operator_resumes, report, run_peer};
use support::server::Server;

/// How long the peer runs: the robot moves for most of it.
const SECONDS: f64 = 20.0;
/// The rates are counted over this window, from 2 s after the resume.
const WINDOW: Duration = Duration::from_secs(12);

fn main() {
    in_private_network(&[], || {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        let server = Server::start_with(&["--ros"]);
        let peer = run_peer("quiet", SECONDS);
        let (first, ros) = runtime.block_on(async {
            let _operator = operator_resumes(&server).await;
            let snapshot = || async {
                let (status, ros) = server.http("GET", "/api/ros", &[], "").await;
                assert_eq!(status, 200, "{ros}");
                serde_json::from_str::<serde_json::Value>(&ros).unwrap()
            };
            tokio::time::sleep(Duration::from_secs(2)).await;
            let first = snapshot().await;
            tokio::time::sleep(WINDOW).await;
            (first, snapshot().await)
        });
        let peer = report(peer);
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
             intentions {:.1} Hz; lost {} inputs, {} publish failures",
            WINDOW.as_secs(),
            rate(["received", "joint_states"]),
            rate(["received", "wrench"]),
            rate(["received", "wrist"]),
            rate(["published", "commands"]),
            rate(["published", "intentions"]),
            ros["inputs_lost"],
            ros["publish_failures"],
        );
        println!(
            "peer: sent joint states at {:.1} Hz; received commands at {:.1} Hz (largest gap {:.1} ms), {} intentions",
            peer["joint_state_hz"].as_f64().unwrap_or(0.0),
            peer["command_hz"].as_f64().unwrap_or(0.0),
            peer["largest_command_gap_s"].as_f64().unwrap_or(f64::NAN) * 1e3,
            peer["intentions"],
        );
    });
}
