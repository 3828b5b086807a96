//! `tandem serve --ros` against a real ROS 2 peer: `tests/peers/ros_peer.py`, a
//! fake UR5e driver and two fake cameras on rclpy (ROS 2 Jazzy from PyPI,
//! Fast DDS), with the controller manager and the robot's modes on Python
//! Cyclone DDS (`tests/peers/ros_driver.py`), installed by `scripts/setup.sh` into
//! `target/ros-venv`.
//!
//! The fail-safe tests each make one thing die or go wrong while the arm
//! moves (Tandem killed, a control step panicking, the node's thread
//! failing, a protective stop, the program stopping, a stale or NaN stream,
//! SIGTERM during a download, a stderr nobody reads) and check, on the
//! peer's own timeline, that the arm holds.
//!
//! DDS stays on loopback: Tandem's participant uses only 127.0.0.1, the
//! peer runs with `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` and Cyclone on
//! 127.0.0.1 without multicast, and where the kernel allows it each test
//! re-runs itself inside a private network namespace (`unshare -n`), so that
//! no DDS packet can leave the machine.

#[path = "../support/mod.rs"]
mod support;

use std::time::{Duration, Instant};

use serde_json::{Value, json};
use support::ros::{
    Peer, Services, event_at, hold_after, in_private_network, kick_until_moving, moved_between, operator_resumes,
    refusals_after, ros_config, ros_config_for, ros_workcell_config, still_after, this_test, wait_for_safety, wall_now,
};
use support::server::{Client, Server};

/// The longest a fault may take to reach the peer as a hold (s).
const HOLD_WITHIN_S: f64 = 0.020;

fn types(report: &Value, side: &str, topic: &str) -> Vec<String> {
    report["graph"][side][topic]
        .as_array()
        .map_or_else(Vec::new, |a| a.iter().map(|t| t.as_str().unwrap().to_owned()).collect())
}

/// A server on the peer's cell with `args`, a steady peer with `peer_args`,
/// and an operator who has resumed the robot.
fn cell(scratch: &support::Scratch, args: &[&str], peer_args: &[&str], seconds: f64) -> (Server, Peer) {
    let config = ros_config(scratch, "");
    let mut all = vec!["--ros", "--config", config.to_str().unwrap()];
    all.extend_from_slice(args);
    let server = Server::start_with(&all);
    let peer = Peer::start("steady", seconds, peer_args);
    (server, peer)
}

/// The peer kicks the arm and the test waits until Tandem moves it back.
async fn moving(peer: &mut Peer, operator: &mut Client) {
    kick_until_moving(peer, operator).await;
}

/// The window before a fault in which the arm must have moved (s).
const MOVED_BEFORE_S: f64 = 0.05;

/// When the arm stopped for good after a fault at `t` (wall s): the start
/// of its last still stretch, or `t` itself when that stretch began in the
/// [`MOVED_BEFORE_S`] before `t` (the peer counts a tick that brings no new
/// target as still, so a moving arm is "still" for a tick now and then).
/// The arm must have moved in that window.
fn held_at(report: &Value, t: f64) -> f64 {
    assert!(moved_between(report, t - MOVED_BEFORE_S, t), "the arm was not moving at the fault: {}", report["motion"]);
    let still = still_after(report, t - MOVED_BEFORE_S, f64::INFINITY);
    still.unwrap_or_else(|| panic!("the arm never held after the fault at {t}: {}", around(report, "motion", t))).max(t)
}

/// A peer timeline's entries from 100 ms before `t`, in ms from `t`:
/// `motion` and `holds` changes, or the `events` the test sent.
fn around(report: &Value, timeline: &str, t: f64) -> String {
    let entries = report[timeline].as_array().map_or(&[][..], |a| a.as_slice());
    let near = entries.iter().filter_map(|e| Some((e[0].as_f64()?, &e[1]))).filter(|(at, _)| *at > t - 0.1);
    near.map(|(at, state)| format!("{:+.1} {state}", (at - t) * 1e3)).collect::<Vec<_>>().join(", ")
}

/// The peer's three timelines around `t`, for a failure message.
fn timelines(report: &Value, t: f64) -> String {
    let [motion, holds, events] = ["motion", "holds", "events"].map(|timeline| around(report, timeline, t));
    format!("motion {motion}; holds {holds}; events {events}")
}

async fn health(server: &Server) -> (u16, Value) {
    let (status, body) = server.http("GET", "/api/health", &[], "").await;
    (status, serde_json::from_str(&body).unwrap())
}

#[test]
fn tandem_drives_a_ros_2_peer_tracks_its_wrist_guides_on_contact_and_stops_on_stale_joints() {
    in_private_network(
        &this_test("tandem_drives_a_ros_2_peer_tracks_its_wrist_guides_on_contact_and_stops_on_stale_joints"),
        || {
            let runtime = tokio::runtime::Runtime::new().unwrap();
            let scratch = support::Scratch::new();
            let config = ros_config(&scratch, "");
            let server = Server::start_with(&["--ros", "--config", config.to_str().unwrap()]);
            let peer = Peer::start("full", 40.0, &[]);
            let (safety, ros, refusals) = runtime.block_on(async {
                let (mut operator, refusals) = operator_resumes(&server).await;
                // Until the peer stops its joint states: the held robot's
                // frame and the safety event that says why.
                let safety = wait_for_safety_within(&mut operator, "joint_states", 45.0).await;
                let (status, ros) = server.http("GET", "/api/ros", &[], "").await;
                assert_eq!(status, 200, "{ros}");
                (safety, serde_json::from_str::<Value>(&ros).unwrap(), refusals)
            });
            let report = peer.report();
            eprintln!("peer: {report}\ntandem: {ros}\nrefusals: {refusals:?}");

            // The graph: node tandem, with the right types on each topic.
            let graph = &report["graph"];
            assert!(graph["nodes"].as_array().unwrap().contains(&json!("tandem")), "{graph}");
            for (topic, kind) in [
                ("/forward_position_controller/commands", "std_msgs/msg/Float64MultiArray"),
                ("/tandem/intentions", "std_msgs/msg/String"),
                ("/tandem/markers", "visualization_msgs/msg/MarkerArray"),
            ] {
                assert_eq!(types(&report, "publishers", topic), [kind], "{topic}: {graph}");
            }
            assert!(types(&report, "publishers", "/forward_velocity_controller/commands").is_empty());
            for (topic, kind) in [
                ("/joint_states", "sensor_msgs/msg/JointState"),
                ("/force_torque_sensor_broadcaster/wrench", "geometry_msgs/msg/WrenchStamped"),
                ("/speed_scaling_state_broadcaster/speed_scaling", "std_msgs/msg/Float64"),
                ("/io_and_status_controller/robot_program_running", "std_msgs/msg/Bool"),
                ("/io_and_status_controller/robot_mode", "ur_dashboard_msgs/msg/RobotMode"),
                ("/io_and_status_controller/safety_mode", "ur_dashboard_msgs/msg/SafetyMode"),
                ("/camera_top/wrist", "geometry_msgs/msg/PointStamped"),
                ("/camera_side/wrist", "geometry_msgs/msg/PointStamped"),
            ] {
                assert_eq!(types(&report, "subscriptions", topic), [kind], "{topic}: {graph}");
            }
            // The controller manager was asked (four times a second).
            assert!(report["list_requests"].as_u64().unwrap() > 10, "{report}");

            // Tracking: the fused wrist is where the peer's cameras put it
            // (one camera in base_link, one in base).
            let error = report["wrist_error_m"].as_f64().expect("Tandem reported a wrist");
            assert!(error < 0.03, "median wrist error {error} m");

            // Position targets: a steady stream, and the arm that follows
            // them moved, never faster than the velocity limit.
            let max_speed = report["max_speed"].as_f64().unwrap();
            assert!(max_speed > 1e-3, "the robot never moved: {report}");
            // Over the peer's 50 ms window; the target may lead the arm by
            // two 2 ms periods at the limit, which a late target lets the
            // arm make up within the window.
            let limit = 0.3 * std::f64::consts::PI * (1.0 + 2.0 * 0.002 / 0.05);
            assert!(max_speed <= limit + 1e-6, "over the limit: {max_speed} rad/s");
            assert!(report["command_hz"].as_f64().unwrap() > 250.0, "{report}");

            // The push over contact_force_n switched Tandem to guidance.
            let modes: Vec<&str> = report["modes"].as_array().unwrap().iter().map(|m| m.as_str().unwrap()).collect();
            let approach = modes.iter().position(|m| *m == "approach").expect("an approach");
            assert!(modes[approach..].contains(&"guidance"), "no guidance after the push: {modes:?}");
            assert_eq!(report["phase"], "stop_joints", "the peer's script ran to its end: {report}");

            // Stale joint states: a hold within 150 ms, and an event.
            let hold = report["hold_after_stop_s"].as_f64().expect("the commands became a hold");
            assert!(hold <= 0.150, "hold after {hold} s");
            assert!(safety["silent_s"].as_f64().unwrap() > 0.1, "{safety}");

            // The peer heard the intentions (the protocol's state frames),
            // and rclpy decoded the markers (so their layout is Jazzy's): one
            // cube per region of the cell, then the wrist, in the base frame.
            assert!(report["intentions"].as_u64().unwrap() > 30, "{report}");
            assert!(report["marker_arrays"].as_u64().unwrap() > 30, "{report}");
            let regions = tandem_shared::robot::workcell::Workcell::default().region.len();
            let markers = report["last_markers"].as_array().unwrap();
            assert_eq!(markers.len(), regions + 1, "{markers:?}");
            let cube = |m: &Value| m[0] == "tandem/regions" && m[1] == 1 && m[3] == "base";
            assert!(markers[..regions].iter().all(cube), "{markers:?}");
            assert_eq!(markers[regions][0], "tandem/wrist");
            assert!(ros["received"]["joint_states"].as_u64().unwrap() > 1000, "{ros}");
            assert!(ros["received"]["driver_state"].as_u64().unwrap() >= 3, "{ros}");
            assert!(ros["wrench_to_command_us"]["samples"].as_u64().unwrap() > 100, "{ros}");
        },
    );
}

async fn wait_for_safety_within(operator: &mut Client, stream: &str, seconds: f64) -> Value {
    let deadline = Instant::now() + Duration::from_secs_f64(seconds);
    loop {
        let m = operator.next().await;
        if m["type"] == "safety" && m["stream"] == stream && m["fresh"] == false {
            return m;
        }
        assert!(Instant::now() < deadline, "no safety event for {stream}");
    }
}

#[test]
fn no_control_publishes_nothing_on_the_command_topic() {
    in_private_network(&this_test("no_control_publishes_nothing_on_the_command_topic"), || {
        let scratch = support::Scratch::new();
        let config = ros_config(&scratch, "");
        let server = Server::start_with(&["--ros", "--no-control", "--config", config.to_str().unwrap()]);
        let report = Peer::start("quiet", 6.0, &[]).report();
        drop(server);
        assert_eq!(report["commands"], 0, "{report}");
        assert_eq!(
            report["command_publishers"],
            json!({"forward_velocity_controller": 0, "forward_position_controller": 0}),
            "{report}"
        );
        assert!(types(&report, "publishers", "/forward_position_controller/commands").is_empty());
        assert_eq!(report["list_requests"], 0, "a monitor asks no controller manager: {report}");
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

#[test]
fn velocity_streaming_needs_its_explicit_setting() {
    let scratch = support::Scratch::new();
    let cell = std::fs::read_to_string(support::example("cell.toml")).unwrap();
    // A config from before position streaming: velocities' topic, no interface.
    let config = scratch
        .file("cell.toml", &format!("{cell}\n[ros.topics]\ncommands = \"/forward_velocity_controller/commands\"\n"));
    let out = support::tandem(&[&"serve", &"--ros", &"--bind", &"127.0.0.1:0", &"--config", &config]);
    assert_eq!(out.code, 1, "{}", out.stderr);
    assert!(!out.stderr.contains("panicked"), "{}", out.stderr);
    for fragment in [
        "ros.command_interface is position",
        "forward_velocity_controller",
        "command_interface = \"velocity\"",
        "leaves the arm moving",
    ] {
        assert!(out.stderr.contains(fragment), "{fragment:?} in {}", out.stderr);
    }
    // Asked for by name, velocities start, with a warning that names the risk.
    let config = scratch.file("velocity.toml", &format!("{cell}\n[ros]\ncommand_interface = \"velocity\"\n"));
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["serve", "--ros", "--bind", "127.0.0.1:0", "--sessions"])
        .arg(scratch.file("x", "").with_file_name("sessions"))
        .arg("--config")
        .arg(&config)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    std::io::BufRead::read_line(&mut std::io::BufReader::new(child.stdout.take().unwrap()), &mut first).unwrap();
    assert!(first.starts_with("http://127.0.0.1:"), "{first}");
    // SAFETY: kill(2) on our own child's pid. SIGTERM: the log is flushed.
    assert_eq!(unsafe { libc::kill(child.id() as i32, libc::SIGTERM) }, 0);
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("keeps moving"), "{stderr}");
}

#[test]
fn a_default_driver_launch_refuses_resume_until_the_controller_is_switched() {
    in_private_network(&this_test("a_default_driver_launch_refuses_resume_until_the_controller_is_switched"), || {
        default_launch_then_switch(Services::Cyclone);
    });
}

/// The same, with the controller manager on rclpy and Fast DDS: Tandem's
/// calls under the "enhanced" service mapping (`rmw = "rmw_fastrtps_cpp"`)
/// against an rmw_fastrtps_cpp service server.
#[test]
fn a_default_driver_launch_under_fast_dds_refuses_resume_until_the_controller_is_switched() {
    in_private_network(
        &this_test("a_default_driver_launch_under_fast_dds_refuses_resume_until_the_controller_is_switched"),
        || default_launch_then_switch(Services::FastDds),
    );
}

fn default_launch_then_switch(services: Services) {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let scratch = support::Scratch::new();
    let config = ros_config_for(&scratch, services, "");
    let server = Server::start_with(&["--ros", "--config", config.to_str().unwrap()]);
    let mut peer_args = vec!["--controller", "scaled_joint_trajectory_controller"];
    peer_args.extend(services.peer_args());
    let mut peer = Peer::start("steady", 40.0, &peer_args);
    let refusals = runtime.block_on(refusals_after(&server, 2.0, 2.0));
    let last = refusals.last().unwrap();
    assert!(last.contains("forward_position_controller is inactive"), "{refusals:?}");
    assert!(last.contains("scaled_joint_trajectory_controller"), "it names what is active: {last}");
    assert!(last.contains("--switch-controller"), "{last}");
    drop(server);

    // With --switch-controller, Tandem switches (STRICT) and may resume.
    let server = Server::start_with(&["--ros", "--switch-controller", "--config", config.to_str().unwrap()]);
    runtime.block_on(async {
        let (mut operator, _) = operator_resumes(&server).await;
        moving(&mut peer, &mut operator).await;
        tokio::time::sleep(Duration::from_millis(300)).await;
    });
    peer.say("quit");
    let report = peer.report();
    let switches = report["switches"].as_array().unwrap();
    assert_eq!(switches.len(), 1, "{switches:?}");
    assert_eq!(switches[0]["activate"], json!(["forward_position_controller"]));
    assert_eq!(switches[0]["deactivate"], json!(["scaled_joint_trajectory_controller"]));
    assert_eq!(switches[0]["strictness"], 2, "STRICT");
    assert_eq!(switches[0]["ok"], true, "{switches:?}");
    assert_eq!(report["controllers"]["forward_position_controller"], "active");
    assert_eq!(report["controllers"]["scaled_joint_trajectory_controller"], "inactive");
    assert!(report["max_speed"].as_f64().unwrap() > 0.1, "the arm moved once switched: {report}");
    assert!(report["list_requests"].as_u64().unwrap() > 2, "Tandem kept checking: {report}");
}

#[test]
fn kill_9_while_moving_leaves_the_arm_at_its_last_target() {
    in_private_network(&this_test("kill_9_while_moving_leaves_the_arm_at_its_last_target"), || {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        let scratch = support::Scratch::new();
        let (mut server, mut peer) = cell(&scratch, &[], &[], 30.0);
        runtime.block_on(async {
            let (mut operator, _) = operator_resumes(&server).await;
            moving(&mut peer, &mut operator).await;
        });
        let killed_at = wall_now();
        server.child.kill().unwrap();
        server.child.wait().unwrap();
        std::thread::sleep(Duration::from_millis(500));
        peer.say("quit");
        let report = peer.report();
        let last_command = report["last_command_at"].as_f64().unwrap();
        let stop = held_at(&report, killed_at);
        eprintln!(
            "kill -9: last command {:.1} ms after the kill, the arm still {:.1} ms after it",
            (last_command - killed_at) * 1e3,
            (stop - last_command) * 1e3
        );
        // The arm reached its last target within a period or so: the target
        // never leads the arm by more than two periods at the limit.
        assert!(stop - last_command <= 0.010, "the arm moved on for {} s", stop - last_command);
    });
}

#[cfg(feature = "fault-injection")]
#[test]
fn a_panic_in_the_control_step_holds_the_arm_and_health_says_why() {
    in_private_network(&this_test("a_panic_in_the_control_step_holds_the_arm_and_health_says_why"), || {
        injected_fault_holds("control_panic", "control_loop", "a control step panicked");
    });
}

#[cfg(feature = "fault-injection")]
#[test]
fn a_failed_node_thread_holds_the_arm_and_health_says_why() {
    in_private_network(&this_test("a_failed_node_thread_holds_the_arm_and_health_says_why"), || {
        injected_fault_holds("node_failure", "ros_node", "the ROS 2 node failed");
    });
}

/// Injects `fault` while the arm moves: the arm holds within 20 ms, a
/// `safety` message names `stream`, and `/api/health` answers 503 with
/// `reason`; resume is refused from then on. The hold is timed from the
/// fault as the server saw it strike (`/api/health`).
#[cfg(feature = "fault-injection")]
fn injected_fault_holds(fault: &str, stream: &str, reason: &str) {
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let scratch = support::Scratch::new();
    let (server, mut peer) = cell(&scratch, &[], &[], 30.0);
    let faulted_at = runtime.block_on(async {
        let (mut operator, _) = operator_resumes(&server).await;
        moving(&mut peer, &mut operator).await;
        let asked_at = wall_now();
        let auth = format!("Bearer {}", server.token);
        let path = format!("/api/faults/{fault}");
        let (status, body) = server.http("POST", &path, &[("Authorization", &auth)], "").await;
        assert_eq!(status, 200, "{body}");
        let safety = wait_for_safety(&mut operator, stream, false).await;
        assert!(safety["detail"].as_str().unwrap().contains(reason), "{safety}");
        let (status, body) = health(&server).await;
        assert_eq!(status, 503, "{body}");
        assert!(body["problem"].as_str().unwrap().contains(reason), "{body}");
        // The hold is timed from the fault itself, not from the request
        // that injected it (which waits on the server's async workers).
        let faulted_at = body["problem_since_unix_s"].as_f64().unwrap_or_else(|| panic!("no fault time: {body}"));
        assert!(faulted_at >= asked_at && faulted_at <= wall_now(), "{faulted_at} vs asked at {asked_at}: {body}");
        let reply = operator.command(json!({"type": "resume", "id": 9})).await;
        assert_eq!(reply["ok"], false, "{reply}");
        faulted_at
    });
    std::thread::sleep(Duration::from_millis(300));
    peer.say("quit");
    let report = peer.report();
    let stop = held_at(&report, faulted_at);
    let hold = hold_after(&report, faulted_at, f64::INFINITY).map(|at| (at - faulted_at) * 1e3);
    eprintln!(
        "{fault}: the arm held {:.1} ms after the fault (the hold reached the peer after {hold:.1?} ms)",
        (stop - faulted_at) * 1e3
    );
    assert!(
        stop - faulted_at <= HOLD_WITHIN_S,
        "{fault}: held after {} s; {}",
        stop - faulted_at,
        timelines(&report, faulted_at)
    );
}

#[test]
fn protective_and_program_stops_hold_and_their_end_waits_for_the_operator() {
    in_private_network(&this_test("protective_and_program_stops_hold_and_their_end_waits_for_the_operator"), || {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        let scratch = support::Scratch::new();
        let (server, mut peer) = cell(&scratch, &[], &[], 60.0);
        let windows = runtime.block_on(async {
            let (mut operator, _) = operator_resumes(&server).await;
            let mut windows = Vec::new();
            for (stop, clear, stream) in [
                ("protective_stop", "clear_protective_stop", "safety_mode"),
                ("program_stop", "program_start", "robot_program"),
            ] {
                moving(&mut peer, &mut operator).await;
                let stopped_at = wall_now();
                peer.say(stop);
                let safety = wait_for_safety(&mut operator, stream, false).await;
                assert!(safety["detail"].is_string(), "{safety}");
                tokio::time::sleep(Duration::from_millis(300)).await;
                let cleared_at = wall_now();
                peer.say(clear);
                wait_for_safety(&mut operator, stream, true).await;
                // Cleared: the robot stays held until the operator resumes.
                tokio::time::sleep(Duration::from_secs(1)).await;
                let frame = operator.next_of("state").await;
                assert_eq!(frame["estopped"], true, "{frame}");
                windows.push((stop, stopped_at, cleared_at, wall_now()));
                let reply = operator.command(json!({"type": "resume", "id": 5})).await;
                assert_eq!(reply["ok"], true, "{reply}");
            }
            windows
        });
        peer.say("quit");
        let report = peer.report();
        for (stop, stopped_at, cleared_at, resumed_at) in windows {
            let applied = event_at(&report, stop, stopped_at);
            let hold = hold_after(&report, applied, 0.2).expect("a hold command");
            eprintln!("{stop}: the commands were a hold {:.1} ms after it", (hold - applied) * 1e3);
            assert!(hold - applied <= HOLD_WITHIN_S, "{stop}: hold after {} s", hold - applied);
            let cleared = event_at(
                &report,
                if stop == "protective_stop" { "clear_protective_stop" } else { "program_start" },
                cleared_at,
            );
            assert!(
                !moved_between(&report, cleared + 0.01, resumed_at),
                "{stop}: the arm moved before the operator resumed: {}",
                report["motion"]
            );
        }
    });
}

/// On a real cell the system switches only while the arm is held, and the
/// switch (a new flow and controller) releases nothing: the arm stays at
/// its hold until the operator resumes it, on the new system.
#[test]
fn a_real_cell_switches_its_system_only_while_held_and_stays_held_through_it() {
    in_private_network(&this_test("a_real_cell_switches_its_system_only_while_held_and_stays_held_through_it"), || {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        let scratch = support::Scratch::new();
        let (server, mut peer) = cell(&scratch, &["--system", "hit-it"], &[], 30.0);
        let (held_from, resumed_at) = runtime.block_on(async {
            let (mut operator, _) = operator_resumes(&server).await;
            moving(&mut peer, &mut operator).await;
            let reply = operator.command(json!({"type": "set_system", "id": 3, "system": "cooperation"})).await;
            assert!(reply["error"]["message"].as_str().unwrap().contains("held"), "refused while moving: {reply}");
            let held_from = wall_now();
            assert_eq!(operator.command(json!({"type": "estop", "id": 4})).await["ok"], true);
            let reply = operator.command(json!({"type": "set_system", "id": 5, "system": "cooperation"})).await;
            assert_eq!(reply["ok"], true, "{reply}");
            loop {
                let frame = operator.next_of("state").await;
                if frame["system"] == "cooperation" {
                    assert_eq!(frame["estopped"], true, "still held after the switch: {frame}");
                    break;
                }
            }
            tokio::time::sleep(Duration::from_secs(1)).await;
            let resumed_at = wall_now();
            assert_eq!(operator.command(json!({"type": "resume", "id": 6})).await["ok"], true);
            let frame = operator.next_of("state").await;
            assert_eq!((frame["system"].clone(), frame["estopped"].clone()), (json!("cooperation"), json!(false)));
            (held_from, resumed_at)
        });
        peer.say("quit");
        let report = peer.report();
        // The switch came after the hold: from then on nothing moved.
        let hold = hold_after(&report, held_from, 0.2).expect("a hold command after the e-stop");
        assert!(hold < resumed_at - 0.5, "held before the switch: {hold} vs {resumed_at}");
        assert!(
            !moved_between(&report, hold + 0.05, resumed_at),
            "the arm moved before the resume: {}",
            report["motion"]
        );
    });
}

#[test]
fn without_speed_scaling_resume_is_refused() {
    in_private_network(&this_test("without_speed_scaling_resume_is_refused"), || {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        let scratch = support::Scratch::new();
        let (server, peer) = cell(&scratch, &[], &["--no-speed-scaling"], 8.0);
        let refusals = runtime.block_on(refusals_after(&server, 2.0, 2.0));
        assert!(refusals.last().unwrap().contains("no speed_scaling yet"), "{refusals:?}");
        drop(peer);
    });
}

#[test]
fn nan_joint_velocities_are_rejected_and_hold() {
    in_private_network(&this_test("nan_joint_velocities_are_rejected_and_hold"), || {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        let scratch = support::Scratch::new();
        let (server, mut peer) = cell(&scratch, &[], &[], 30.0);
        let (started_at, ros) = runtime.block_on(async {
            let (mut operator, _) = operator_resumes(&server).await;
            moving(&mut peer, &mut operator).await;
            let started_at = wall_now();
            peer.say("nan_joints");
            let safety = wait_for_safety(&mut operator, "joint_states", false).await;
            assert!(safety["silent_s"].as_f64().unwrap() > 0.1, "{safety}");
            let (_, ros) = server.http("GET", "/api/ros", &[], "").await;
            (started_at, serde_json::from_str::<Value>(&ros).unwrap())
        });
        peer.say("quit");
        let report = peer.report();
        assert!(ros["rejected"]["joint_states"].as_u64().unwrap() > 20, "{ros}");
        let applied = event_at(&report, "nan_joints", started_at);
        let hold = hold_after(&report, applied, 0.2).expect("a hold");
        // Stale after the 100 ms limit, then held at once.
        assert!(hold - applied <= 0.150, "held after {} s", hold - applied);
    });
}

#[test]
fn sigterm_during_a_slow_download_holds_the_arm_at_once() {
    in_private_network(&this_test("sigterm_during_a_slow_download_holds_the_arm_at_once"), || {
        let runtime = tokio::runtime::Runtime::new().unwrap();
        let scratch = support::Scratch::new();
        let (mut server, mut peer) = cell(&scratch, &[], &[], 30.0);
        let signalled_at = runtime.block_on(async {
            let (mut operator, _) = operator_resumes(&server).await;
            tokio::time::sleep(Duration::from_secs(2)).await; // a session of a few MB
            let (_, list) = server.http("GET", "/api/sessions", &[], "").await;
            let list: Value = serde_json::from_str(&list).unwrap();
            let id = list[0]["id"].as_str().unwrap_or_else(|| panic!("{list}")).to_owned();
            // A reader that takes the first bytes, then reads no more.
            let mut slow = tokio::net::TcpStream::connect(&server.address).await.unwrap();
            use tokio::io::{AsyncReadExt, AsyncWriteExt};
            let request = format!("GET /api/sessions/{id}/file HTTP/1.1\r\nHost: {}\r\n\r\n", server.address);
            slow.write_all(request.as_bytes()).await.unwrap();
            let mut first = [0u8; 1024];
            let _ = slow.read(&mut first).await.unwrap();
            moving(&mut peer, &mut operator).await;
            let signalled_at = wall_now();
            // SAFETY: kill(2) on our own child's pid.
            assert_eq!(unsafe { libc::kill(server.child.id() as i32, libc::SIGTERM) }, 0);
            std::mem::forget(slow); // still open, unread, while the server stops
            signalled_at
        });
        let exited = {
            let start = Instant::now();
            loop {
                if let Some(status) = server.child.try_wait().unwrap() {
                    break Some((status, start.elapsed()));
                }
                if start.elapsed() > Duration::from_secs(8) {
                    break None;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
        };
        peer.say("quit");
        let report = peer.report();
        let stop = held_at(&report, signalled_at);
        eprintln!("SIGTERM: the arm held {:.1} ms after the signal; exit {exited:?}", (stop - signalled_at) * 1e3);
        assert!(
            stop - signalled_at <= 0.100,
            "held after {} s; {}",
            stop - signalled_at,
            timelines(&report, signalled_at)
        );
        let (status, after) = exited.expect("the server exits despite the open download");
        assert!(status.success(), "{status}");
        assert!(after < Duration::from_secs(5), "the stop took {after:?}");
    });
}

#[test]
fn a_stderr_nobody_reads_does_not_stall_control() {
    in_private_network(&this_test("a_stderr_nobody_reads_does_not_stall_control"), || {
        use std::os::fd::AsRawFd;
        let runtime = tokio::runtime::Runtime::new().unwrap();
        let scratch = support::Scratch::new();
        let (reader, writer) = std::io::pipe().unwrap();
        // The smallest pipe: a few dozen lines fill it.
        // SAFETY: fcntl on a pipe we own.
        unsafe { libc::fcntl(reader.as_raw_fd(), libc::F_SETPIPE_SZ, 4096) };
        let config = ros_config(&scratch, "");
        let server = Server::start_with_stderr(&["--ros", "--config", config.to_str().unwrap()], writer.into());
        let mut peer = Peer::start("steady", 30.0, &[]);
        let health = runtime.block_on(async {
            let (mut operator, _) = operator_resumes(&server).await;
            // The wrench stream flaps: every flap is two log lines.
            for _ in 0..25 {
                peer.say("stop_wrench");
                tokio::time::sleep(Duration::from_millis(150)).await;
                peer.say("start_wrench");
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            wait_for_safety(&mut operator, "wrench", true).await;
            health(&server).await
        });
        peer.say("quit");
        drop(peer.report());
        let mut unread: libc::c_int = 0;
        // SAFETY: FIONREAD into an int, on a pipe we own.
        assert_eq!(unsafe { libc::ioctl(reader.as_raw_fd(), libc::FIONREAD, &mut unread) }, 0);
        drop(reader);
        let (status, body) = health;
        eprintln!("with a blocked stderr ({unread} bytes unread): {body}");
        // Full: what room is left is less than a log line.
        assert!(unread > 4096 - 100, "stderr was never full: {unread} bytes in the pipe");
        assert_eq!(status, 200, "{body}");
        // A control thread that wrote to the full pipe would wait there for
        // good: its frames would stop and a period would start seconds
        // late. The loop is alive at the end, and no period waited on the
        // pipe. How late periods start under load (p99) is a figure of this
        // noisy 2-core machine, not of stderr: the serve benchmark reports
        // it (tests/benches/serve.rs), where a timing target belongs.
        let frame_age_ms = body["frame_age_ms"].as_f64().unwrap();
        assert!(frame_age_ms < 200.0, "no frame for {frame_age_ms} ms: the control loop stalled");
        let max = body["control_lateness_us"]["max"].as_u64().unwrap();
        assert!(max < 50_000, "a control period started {max} µs late: it waited on something");
    });
}

/// The camera detector (`detector/`, MediaPipe on a replayed sequence: the
/// photograph of a person sliding across the top camera's view, with
/// synthetic depth) feeds `tandem serve --ros`, beside the rest of the
/// peer (its fake driver; its own cameras off): Tandem's fused wrist
/// follows the points the detector publishes.
#[test]
fn the_camera_detector_drives_the_fused_wrist() {
    in_private_network(&this_test("the_camera_detector_drives_the_fused_wrist"), || {
        let venv = support::repo().join("target/detector-venv/bin");
        assert!(venv.join("tandem-detector").exists(), "run scripts/setup.sh: it installs the detector");
        let scratch = support::Scratch::new();
        // MediaPipe's wrist on this sequence moves by about 2 cm from one
        // point to the next where the photograph moves by 3 mm: the top
        // camera's noise model says so, as a lab's cell file should say
        // what its detector measures (with the shipped 4 mm the filter
        // takes that jitter for motion, and overshoots).
        let config = ros_workcell_config(&scratch);
        let cell = std::fs::read_to_string(&config).unwrap();
        let shipped = "noise_m = [0.004, 0.004, 0.01] # across the image (x, y) and in depth";
        assert!(cell.contains(shipped), "the top camera's noise line");
        std::fs::write(&config, cell.replacen(shipped, "noise_m = [0.02, 0.02, 0.03]", 1)).unwrap();
        let replay = scratch.path().join("replay");
        let made = std::process::Command::new(venv.join("python"))
            .arg(support::repo().join("detector/tests/sequences.py"))
            .arg(&replay)
            .status()
            .unwrap();
        assert!(made.success(), "the replayed sequence is written");
        let server = Server::start_with(&["--ros", "--config", config.to_str().unwrap()]);
        let mut detector = std::process::Command::new(venv.join("tandem-detector"))
            .args(["--camera", "top", "--config", config.to_str().unwrap(), "--replay"])
            .arg(&replay)
            .arg("--loop")
            .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
            .env("ROS_DOMAIN_ID", "0")
            .spawn()
            .expect("the detector starts");
        let report = Peer::start("steady", 20.0, &["--cameras", "detector"]).report();
        let _ = detector.kill();
        let _ = detector.wait();
        drop(server);
        let track = |name: &str| -> Vec<(f64, [f64; 3])> { serde_json::from_value(report[name].clone()).unwrap() };
        let (points, fused) = (track("detector_points"), track("fused_track"));
        // The detector published (several a second even on a busy machine)
        // and its points moved.
        assert!(points.len() > 60, "{} points from the detector in 20 s", points.len());
        // The axis along which the points moved most, and how far.
        let along = |t: &[(f64, [f64; 3])], axis: usize| {
            let v = t.iter().map(|(_, p)| p[axis]);
            v.clone().fold(f64::NEG_INFINITY, f64::max) - v.fold(f64::INFINITY, f64::min)
        };
        let axis = (0..3).max_by(|a, b| along(&points, *a).total_cmp(&along(&points, *b))).unwrap();
        let span = along(&points, axis);
        assert!(span > 0.08, "the detector's points spanned {span} m");
        // Tandem's wrist beside the detector's point of the same moment
        // (interpolated between the two around it).
        let pairs: Vec<([f64; 3], [f64; 3])> = fused
            .iter()
            .filter_map(|(t, w)| {
                let next = points.iter().position(|(at, _)| at > t)?;
                let ((t0, a), (t1, b)) = (points.get(next.checked_sub(1)?)?, points[next]);
                let k = (t - t0) / (t1 - t0);
                Some((*w, std::array::from_fn(|i| a[i] + k * (b[i] - a[i]))))
            })
            .collect();
        assert!(pairs.len() > 100, "{} of Tandem's wrists beside the detector's points", pairs.len());
        let distance = |(w, p): &([f64; 3], [f64; 3])| (0..3).map(|i| (w[i] - p[i]).powi(2)).sum::<f64>().sqrt();
        let median = support::median(&pairs.iter().map(distance).collect::<Vec<_>>());
        let correlation = support::correlation(&pairs.iter().map(|(w, p)| (w[axis], p[axis])).collect::<Vec<_>>());
        eprintln!(
            "detector: {} points over {span:.3} m; Tandem: {} wrists, a median {median:.4} m from them, \
             correlation {correlation:.3} along their motion",
            points.len(),
            fused.len(),
        );
        // MediaPipe's wrist jitters by 1-2 cm from point to point, which the
        // filter smooths: Tandem's wrist within 3 cm of the points, and
        // moving with them.
        assert!(median < 0.03, "Tandem's wrist is a median {median} m from the detector's points");
        assert!(correlation > 0.8, "Tandem's wrist does not move with the points: correlation {correlation}");
    });
}
