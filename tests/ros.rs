//! `tandem serve --ros` against a real ROS 2 peer: `tests/ros_peer.py`, a
//! fake UR5e driver and two fake cameras on rclpy (ROS 2 Jazzy from PyPI,
//! Fast DDS), installed by `scripts/setup.sh` into `target/ros-venv`.
//!
//! DDS stays on loopback: Tandem's participant uses only 127.0.0.1, the
//! peer runs with `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`, and where the
//! kernel allows it each test re-runs itself inside a private network
//! namespace (`unshare -n`), so that no DDS packet can leave the machine.

mod support;

use std::time::{Duration, Instant};

use serde_json::{Value, json};
use support::ros::{in_private_network, operator_resumes, report, run_peer, this_test};
use support::server::Server;

fn types(report: &Value, side: &str, topic: &str) -> Vec<String> {
    report["graph"][side][topic]
        .as_array()
        .map_or_else(Vec::new, |a| a.iter().map(|t| t.as_str().unwrap().to_owned()).collect())
}

#[test]
fn tandem_drives_a_ros_2_peer_tracks_its_wrist_guides_on_contact_and_stops_on_stale_joints() {
    in_private_network(
        &this_test("tandem_drives_a_ros_2_peer_tracks_its_wrist_guides_on_contact_and_stops_on_stale_joints"),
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

            // The peer heard the intentions (the protocol's state frames),
            // and rclpy decoded the markers (so their layout is Jazzy's): one
            // cube per region of the cell, then the wrist, in the base frame.
            assert!(report["intentions"].as_u64().unwrap() > 30, "{report}");
            assert!(report["marker_arrays"].as_u64().unwrap() > 30, "{report}");
            let regions = tandem_shared::sim::workcell::Workcell::default().region.len();
            let markers = report["last_markers"].as_array().unwrap();
            assert_eq!(markers.len(), regions + 1, "{markers:?}");
            let cube = |m: &Value| m[0] == "tandem/regions" && m[1] == 1 && m[3] == "base";
            assert!(markers[..regions].iter().all(cube), "{markers:?}");
            assert_eq!(markers[regions][0], "tandem/wrist");
            assert!(ros["received"]["joint_states"].as_u64().unwrap() > 1000, "{ros}");
            assert!(ros["wrench_to_command_us"]["samples"].as_u64().unwrap() > 100, "{ros}");
        },
    );
}

#[test]
fn no_control_publishes_nothing_on_the_command_topic() {
    in_private_network(&this_test("no_control_publishes_nothing_on_the_command_topic"), || {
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
