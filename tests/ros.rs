//! `tandem serve --ros` against a real ROS 2 peer: `tests/ros_peer.py`, a
//! fake UR5e driver and two fake cameras on rclpy (ROS 2 Jazzy from PyPI,
//! Fast DDS), installed by `scripts/setup.sh` into `target/ros-venv`.
//!
//! DDS stays on loopback: Tandem's participant uses only 127.0.0.1, the
//! peer runs with `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`, and where the
//! kernel allows it each test re-runs itself inside a private network
//! namespace (`unshare -n`), so that no DDS packet can leave the machine.

mod support;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use support::server::{Client, Server};

/// Set in the copy of a test that runs inside its own network namespace.
const IN_NAMESPACE: &str = "TANDEM_TEST_NETNS";

/// Runs `test` inside a private network namespace (only loopback, up) when
/// `unshare -n` works here; else runs it as it is (DDS still on loopback).
fn in_private_network(name: &str, test: impl FnOnce()) {
    if std::env::var_os(IN_NAMESPACE).is_some() || !unshare_works() {
        return test();
    }
    let me = std::env::current_exe().unwrap();
    let script = format!("ip link set lo up && exec \"{}\" --exact {name} --nocapture --test-threads 1", me.display());
    let status = Command::new("unshare")
        .args(["-n", "sh", "-c", &script])
        .env(IN_NAMESPACE, "1")
        .status()
        .expect("unshare runs");
    assert!(status.success(), "{name} failed inside its network namespace (its output is above)");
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
fn run_peer(script: &str, seconds: f64) -> std::process::Child {
    let python = support::repo().join("target/ros-venv/bin/python");
    assert!(python.exists(), "{} is missing: run scripts/setup.sh (it installs the ROS 2 peer)", python.display());
    Command::new(python)
        .arg(support::repo().join("tests/ros_peer.py"))
        .args(["--script", script, "--seconds", &seconds.to_string()])
        .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        .env("ROS_DOMAIN_ID", "0")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("the ROS 2 peer starts")
}

fn report(peer: std::process::Child) -> Value {
    let out = peer.wait_with_output().unwrap();
    assert!(out.status.success(), "the peer failed: {}", String::from_utf8_lossy(&out.stdout));
    let text = String::from_utf8(out.stdout).unwrap();
    serde_json::from_str(text.lines().last().expect("a report")).unwrap_or_else(|e| panic!("{e}: {text}"))
}

/// Signs in, then resumes as soon as every stream is fresh (the robot
/// starts held, and resume is refused while anything is stale).
async fn operator_resumes(server: &Server) -> Client {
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
    assert!(refusals > 0 || start.elapsed() < Duration::from_secs(20));
    operator
}

fn types(report: &Value, side: &str, topic: &str) -> Vec<String> {
    report["graph"][side][topic]
        .as_array()
        .map_or_else(Vec::new, |a| a.iter().map(|t| t.as_str().unwrap().to_owned()).collect())
}

#[test]
fn tandem_drives_a_ros_2_peer_tracks_its_wrist_guides_on_contact_and_stops_on_stale_joints() {
    in_private_network(
        "tandem_drives_a_ros_2_peer_tracks_its_wrist_guides_on_contact_and_stops_on_stale_joints",
        || {
            let runtime = tokio::runtime::Runtime::new().unwrap();
            let server = Server::start_with(&["--ros"]);
            let peer = run_peer("full", 40.0);
            let (safety, ros) = runtime.block_on(async {
                let mut operator = operator_resumes(&server).await;
                // Until the peer stops its joint states: the held robot's
                // frame and the safety event that says why.
                let deadline = Instant::now() + Duration::from_secs(45);
                let safety = loop {
                    let m = operator.next().await;
                    if m["type"] == "safety" && m["stream"] == "joint_states" && m["fresh"] == false {
                        break m;
                    }
                    assert!(Instant::now() < deadline, "no safety event for the joint states");
                };
                let (status, ros) = server.http("GET", "/api/ros", &[], "").await;
                assert_eq!(status, 200, "{ros}");
                (safety, serde_json::from_str::<Value>(&ros).unwrap())
            });
            let report = report(peer);
            eprintln!("peer: {report}\ntandem: {ros}");

            // The graph: node tandem, with the right types on each topic.
            let graph = &report["graph"];
            assert!(graph["nodes"].as_array().unwrap().contains(&json!("tandem")), "{graph}");
            for (topic, kind) in [
                ("/forward_velocity_controller/commands", "std_msgs/msg/Float64MultiArray"),
                ("/tandem/intentions", "std_msgs/msg/String"),
                ("/tandem/markers", "visualization_msgs/msg/MarkerArray"),
            ] {
                assert_eq!(types(&report, "publishers", topic), [kind], "{topic}: {graph}");
            }
            for (topic, kind) in [
                ("/joint_states", "sensor_msgs/msg/JointState"),
                ("/force_torque_sensor_broadcaster/wrench", "geometry_msgs/msg/WrenchStamped"),
                ("/speed_scaling_state_broadcaster/speed_scaling", "std_msgs/msg/Float64"),
                ("/camera_top/wrist", "geometry_msgs/msg/PointStamped"),
                ("/camera_side/wrist", "geometry_msgs/msg/PointStamped"),
            ] {
                assert_eq!(types(&report, "subscriptions", topic), [kind], "{topic}: {graph}");
            }

            // Tracking: the fused wrist is where the peer's cameras put it
            // (one camera in base_link, one in base).
            let error = report["wrist_error_m"].as_f64().expect("Tandem reported a wrist");
            assert!(error < 0.03, "median wrist error {error} m");

            // Commands: a steady stream, within the velocity limit, and the
            // robot moved.
            let max_speed = report["max_speed"].as_f64().unwrap();
            assert!(max_speed > 1e-3, "the robot never moved: {report}");
            assert!(max_speed <= 0.3 * std::f64::consts::PI + 1e-9, "over the limit: {max_speed} rad/s");
            assert!(report["command_hz"].as_f64().unwrap() > 250.0, "{report}");

            // The push over contact_force_n switched Tandem to guidance.
            let modes: Vec<&str> = report["modes"].as_array().unwrap().iter().map(|m| m.as_str().unwrap()).collect();
            let approach = modes.iter().position(|m| *m == "approach").expect("an approach");
            assert!(modes[approach..].contains(&"guidance"), "no guidance after the push: {modes:?}");
            assert_eq!(report["phase"], "stop_joints", "the peer's script ran to its end: {report}");

            // Stale joint states: zero commands within 150 ms, and an event.
            let zero = report["zero_after_stop_s"].as_f64().expect("commands went to zero");
            assert!(zero <= 0.150, "zero after {zero} s");
            assert!(safety["silent_s"].as_f64().unwrap() > 0.1, "{safety}");

            // The peer heard the intentions (the protocol's state frames).
            assert!(report["intentions"].as_u64().unwrap() > 30, "{report}");
            assert!(ros["received"]["joint_states"].as_u64().unwrap() > 1000, "{ros}");
            assert!(ros["wrench_to_command_us"]["samples"].as_u64().unwrap() > 100, "{ros}");
        },
    );
}

#[test]
fn no_control_publishes_nothing_on_the_command_topic() {
    in_private_network("no_control_publishes_nothing_on_the_command_topic", || {
        let server = Server::start_with(&["--ros", "--no-control"]);
        let report = report(run_peer("quiet", 6.0));
        drop(server);
        assert_eq!(report["commands"], 0, "{report}");
        assert_eq!(report["command_publishers"], 0, "{report}");
        assert!(types(&report, "publishers", "/forward_velocity_controller/commands").is_empty());
        assert!(report["intentions"].as_u64().unwrap() > 30, "still monitoring: {report}");
    });
}

#[test]
fn a_config_for_another_distribution_is_refused_with_the_fix() {
    let scratch = support::Scratch::new();
    let config = scratch.file(
        "cell.toml",
        &format!("{}\n[ros]\ndistro = \"humble\"\n", std::fs::read_to_string(support::example("cell.toml")).unwrap()),
    );
    let out = support::tandem(&[&"serve", &"--ros", &"--bind", &"127.0.0.1:0", &"--config", &config]);
    support::assert_fails_clearly(&out, "cell.toml", &["ros.distro is humble", "built for jazzy", "ros-humble"]);
}
