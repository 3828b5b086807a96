//! The ROS 2 side of the tests and the benchmark: a private network
//! namespace, the rclpy peer (`tests/ros_peer.py`) and its report, and an
//! operator who resumes the held robot.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

use super::server::{Client, Server};

static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Set in the copy of a test that runs inside its own network namespace.
pub const IN_NAMESPACE: &str = "TANDEM_TEST_NETNS";

/// Runs `test` inside a private network namespace (only loopback, up) when
/// `unshare -n` works here, by running this executable again there with
/// `rerun_args` (which must select the same test); else runs it as it is
/// (DDS still stays on loopback).
pub fn in_private_network(rerun_args: &[&str], test: impl FnOnce()) {
    if std::env::var_os(IN_NAMESPACE).is_some() || !unshare_works() {
        return test();
    }
    // One namespace at a time: each holds a 500 Hz server and a 500 Hz
    // peer, and two at once on a small machine would measure the machine.
    let _turn = ONE_AT_A_TIME.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
    let me = std::env::current_exe().unwrap();
    let quoted: Vec<String> = rerun_args.iter().map(|a| format!("'{a}'")).collect();
    let script = format!("ip link set lo up && exec '{}' {}", me.display(), quoted.join(" "));
    let status = Command::new("unshare")
        .args(["-n", "sh", "-c", &script])
        .env(IN_NAMESPACE, "1")
        .status()
        .expect("unshare runs");
    assert!(status.success(), "{rerun_args:?} failed inside its network namespace (its output is above)");
}

/// The arguments that re-run exactly one test of a test binary.
pub fn this_test(name: &str) -> [&str; 5] {
    ["--exact", name, "--nocapture", "--test-threads", "1"]
}

fn unshare_works() -> bool {
    Command::new("unshare")
        .args(["-n", "sh", "-c", "ip link set lo up"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// Runs the peer for `seconds` with `script`; its JSON report.
pub fn run_peer(script: &str, seconds: f64) -> std::process::Child {
    let python = super::repo().join("target/ros-venv/bin/python");
    assert!(python.exists(), "{} is missing: run scripts/setup.sh (it installs the ROS 2 peer)", python.display());
    Command::new(python)
        .arg(super::repo().join("tests/ros_peer.py"))
        .args(["--script", script, "--seconds", &seconds.to_string()])
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("ROS_DOMAIN_ID", "0")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("the ROS 2 peer starts")
}

pub fn report(peer: std::process::Child) -> Value {
    let out = peer.wait_with_output().unwrap();
    assert!(out.status.success(), "the peer failed ({}): {}", out.status, String::from_utf8_lossy(&out.stdout));
    let text = String::from_utf8(out.stdout).unwrap();
    serde_json::from_str(text.lines().last().expect("a report")).unwrap_or_else(|e| panic!("{e}: {text}"))
}

/// Signs in, then resumes as soon as every stream is fresh (the robot
/// starts held, and resume is refused while anything is stale).
pub async fn operator_resumes(server: &Server) -> Client {
    let mut operator = server.connect().await;
    let hello = operator.next_of("hello").await;
    assert_eq!(hello["simulated"], false);
    let reply = operator.command(json!({"type": "auth", "id": 1, "token": server.token})).await;
    assert_eq!(reply["ok"], true, "{reply}");
    let start = Instant::now();
    let mut refusals = 0;
    loop {
        let reply = operator.command(json!({"type": "resume", "id": 2})).await;
        if reply["ok"] == true {
            break;
        }
        refusals += 1;
        let message = reply["error"]["message"].as_str().unwrap_or_default().to_owned();
        assert!(message.contains("stale"), "a refusal names the stale stream: {reply}");
        assert!(start.elapsed() < Duration::from_secs(20), "never fresh: {reply}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // The robot starts held: the first resume comes before the peer's data.
    assert!(refusals > 0, "resume was never refused");
    operator
}
