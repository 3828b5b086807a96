//! The ROS 2 side of the tests and the benchmark: a private network
//! namespace, the rclpy peer (`tests/peers/ros_peer.py`) and its report, and an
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

/// How ROS 2 services map onto DDS: the peer's controller manager serves
/// under one mapping, and Tandem's `[ros] rmw` must name the same.
#[derive(Clone, Copy, Debug)]
pub enum Services {
    /// Python Cyclone DDS, rmw_cyclonedds_cpp's mapping (the header in the payload).
    Cyclone,
    /// rclpy on rmw_fastrtps_cpp ("enhanced": the request's identity in the
    /// RTPS sample), with the types scripts/ros-types.sh builds.
    FastDds,
}

impl Services {
    fn rmw(self) -> &'static str {
        match self {
            Services::Cyclone => "rmw_cyclonedds_cpp",
            Services::FastDds => "rmw_fastrtps_cpp",
        }
    }

    /// The peer's arguments that select this mapping.
    pub fn peer_args(self) -> [&'static str; 2] {
        match self {
            Services::Cyclone => ["--services", "cyclone"],
            Services::FastDds => ["--services", "fastdds"],
        }
    }
}

/// A workcell file for the peer: the example cell, the services mapped as
/// the peer's Cyclone DDS controller manager serves them, and `extra` (TOML
/// lines for the `[ros]` table).
pub fn ros_config(scratch: &super::Scratch, extra: &str) -> std::path::PathBuf {
    ros_config_for(scratch, Services::Cyclone, extra)
}

/// [`ros_config`] for the peer's controller manager under `services`.
pub fn ros_config_for(scratch: &super::Scratch, services: Services, extra: &str) -> std::path::PathBuf {
    ros_config_of(scratch, "cell.toml", services, extra)
}

/// [`ros_config`] on the full example workcell, whose camera tables the
/// camera detector (`tandem-detector`) reads too.
pub fn ros_workcell_config(scratch: &super::Scratch) -> std::path::PathBuf {
    ros_config_of(scratch, "workcell.toml", Services::Cyclone, "")
}

fn ros_config_of(scratch: &super::Scratch, example: &str, services: Services, extra: &str) -> std::path::PathBuf {
    let cell = std::fs::read_to_string(super::example(example)).unwrap();
    let rmw = services.rmw();
    scratch.file(example, &format!("{cell}\n[ros]\nrmw = \"{rmw}\"\n{extra}\n"))
}

/// The rclpy peer (`tests/peers/ros_peer.py`): a fake UR driver and cameras.
pub struct Peer {
    child: std::process::Child,
    stdin: Option<std::process::ChildStdin>,
    stdout: Option<std::io::BufReader<std::process::ChildStdout>>,
}

impl Peer {
    /// Runs the peer for `seconds` with `script` and its extra arguments;
    /// returns once it has seen node `tandem` (or given up waiting).
    pub fn start(script: &str, seconds: f64, args: &[&str]) -> Peer {
        let python = super::repo().join("target/ros-venv/bin/python");
        assert!(python.exists(), "{} is missing: run scripts/setup.sh (it installs the ROS 2 peer)", python.display());
        let mut child = Command::new(python)
            .arg(super::repo().join("tests/peers/ros_peer.py"))
            .args(["--script", script, "--seconds", &seconds.to_string()])
            .args(args)
            .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
            .env("ROS_DOMAIN_ID", "0")
            // The interface packages PyPI lacks (scripts/ros-types.sh).
            .env("PYTHONPATH", super::repo().join("target/ros-types/python"))
            .env("LD_LIBRARY_PATH", super::repo().join("target/ros-types/lib"))
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("the ROS 2 peer starts");
        let stdin = child.stdin.take();
        let mut stdout = std::io::BufReader::new(child.stdout.take().unwrap());
        let mut ready = String::new();
        std::io::BufRead::read_line(&mut stdout, &mut ready).unwrap();
        assert!(ready.contains("ready"), "the peer did not start: {ready:?}");
        Peer { child, stdin, stdout: Some(stdout) }
    }

    /// Tells the peer (`--script steady`) one word: a fault or its end.
    pub fn say(&mut self, word: &str) {
        use std::io::Write;
        let stdin = self.stdin.as_mut().expect("the peer's stdin");
        writeln!(stdin, "{word}").and_then(|()| stdin.flush()).expect("the peer hears");
    }

    /// Waits for the peer's JSON report (after `quit`, or its time).
    pub fn report(mut self) -> Value {
        drop(self.stdin.take());
        let mut text = String::new();
        std::io::Read::read_to_string(&mut self.stdout.take().unwrap(), &mut text).unwrap();
        let status = self.child.wait().unwrap();
        assert!(status.success(), "the peer failed ({status}): {text}");
        serde_json::from_str(text.lines().last().expect("a report")).unwrap_or_else(|e| panic!("{e}: {text}"))
    }
}

impl Drop for Peer {
    /// A peer whose report nobody waits for is stopped with the test.
    fn drop(&mut self) {
        if self.stdout.is_some() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Wall-clock seconds since the Unix epoch (the peer's clock).
pub fn wall_now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_secs_f64()
}

/// When the peer's `timeline` turned to `state` after `t` and then stayed
/// so for at least `settle` seconds (or to the end of the report): a servo
/// waiting one tick for a late target stops for a tick too, which is no
/// hold.
pub fn steady_after(report: &Value, timeline: &str, t: f64, state: bool, settle: f64) -> Option<f64> {
    let changes: Vec<(f64, bool)> =
        report[timeline].as_array()?.iter().map(|e| (e[0].as_f64().unwrap(), e[1].as_bool().unwrap())).collect();
    changes.iter().enumerate().find_map(|(i, (at, s))| {
        let next_change = changes[i + 1..].iter().find(|(_, other)| *other != state).map(|(at, _)| *at);
        (*at >= t && *s == state && next_change.is_none_or(|next| next - at >= settle)).then_some(*at)
    })
}

/// When the arm stopped after `t` and stayed still for `settle` seconds.
pub fn still_after(report: &Value, t: f64, settle: f64) -> Option<f64> {
    steady_after(report, "motion", t, false, settle)
}

/// When the commands became holds after `t` and stayed so for `settle`.
pub fn hold_after(report: &Value, t: f64, settle: f64) -> Option<f64> {
    steady_after(report, "holds", t, true, settle)
}

/// Whether the arm moved at all between `from` and `to` (wall seconds).
pub fn moved_between(report: &Value, from: f64, to: f64) -> bool {
    let motion: Vec<(f64, bool)> = report["motion"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| (e[0].as_f64().unwrap(), e[1].as_bool().unwrap()))
        .collect();
    let moving_at_from = motion.iter().rev().find(|(at, _)| *at <= from).is_some_and(|(_, m)| *m);
    moving_at_from || motion.iter().any(|(at, m)| *at > from && *at < to && *m)
}

/// The wall time the peer applied its first `word` after `t`.
pub fn event_at(report: &Value, word: &str, t: f64) -> f64 {
    report["events"]
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e[1] == word && e[0].as_f64().unwrap() >= t)
        .and_then(|e| e[0].as_f64())
        .unwrap_or_else(|| panic!("the peer never applied {word}: {}", report["events"]))
}

/// Signs in, checks that the robot starts held, then resumes as soon as
/// nothing holds it (resume is refused while anything does). The refusals
/// seen (none if everything was ready by the first try).
pub async fn operator_resumes(server: &Server) -> (Client, Vec<String>) {
    let mut operator = sign_in(server).await;
    // The robot starts held: nobody has resumed it yet.
    let first = operator.next_of("state").await;
    assert_eq!(first["estopped"], true, "a robot that no operator resumed moves: {first}");
    let start = Instant::now();
    let mut refusals = Vec::new();
    loop {
        let reply = operator.command(json!({"type": "resume", "id": 2})).await;
        if reply["ok"] == true {
            break;
        }
        let message = reply["error"]["message"].as_str().unwrap_or_default().to_owned();
        assert!(message.starts_with("cannot resume: "), "a refusal names its cause: {reply}");
        assert!(start.elapsed() < Duration::from_secs(20), "never ready: {reply}");
        refusals.push(message);
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    (operator, refusals)
}

/// An operator on a new websocket to a real robot's server.
pub async fn sign_in(server: &Server) -> Client {
    let mut operator = server.connect().await;
    let hello = operator.next_of("hello").await;
    assert_eq!(hello["simulated"], false);
    let reply = operator.command(json!({"type": "auth", "id": 1, "token": server.token})).await;
    assert_eq!(reply["ok"], true, "{reply}");
    operator
}

/// An operator's resumes refused for `seconds`, after `settle` seconds for
/// the streams to arrive: every one of them.
pub async fn refusals_after(server: &Server, settle: f64, seconds: f64) -> Vec<String> {
    let mut operator = sign_in(server).await;
    tokio::time::sleep(Duration::from_secs_f64(settle)).await;
    resume_refusals(&mut operator, seconds).await
}

/// Resume refusals for `seconds`: every one, none accepted.
pub async fn resume_refusals(operator: &mut Client, seconds: f64) -> Vec<String> {
    let start = Instant::now();
    let mut refusals = Vec::new();
    while start.elapsed().as_secs_f64() < seconds {
        let reply = operator.command(json!({"type": "resume", "id": 3})).await;
        assert_eq!(reply["ok"], false, "resumed: {reply}");
        refusals.push(reply["error"]["message"].as_str().unwrap_or_default().to_owned());
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    refusals
}

/// Kicks the arm (the peer pushes it half a radian about its base) until
/// Tandem moves it back: a kick that leaves the tool where the controller
/// would keep it anyway is tried again, three times at most.
pub async fn kick_until_moving(peer: &mut Peer, operator: &mut Client) {
    for attempt in 1..=3 {
        peer.say("kick");
        // Only frames made after the peer's next tick can show the kick.
        let after_us = (wall_now() * 1e6) as u64 + 4_000;
        match wait_until_moving(operator, after_us, Duration::from_secs(3)).await {
            Ok(()) => return,
            Err(seen) => eprintln!("kick {attempt}: {seen}"),
        }
    }
    panic!("the arm never moved after three kicks");
}

/// Frames in a row, made after the kick reached the peer, whose joints move
/// before the arm counts as moving. The arm runs back from a kick for 40 to
/// 150 ms; a fault sent on the second such frame (at 30 Hz, 33 to 67 ms
/// in) lands in that run more often than on the third, and always after
/// Tandem has seen the kick (before, its commands still aim at the arm's
/// place before the kick, and pull it back at full speed).
const MOVING_FRAMES: usize = 2;

/// Waits (at most `limit`) for [`MOVING_FRAMES`] frames in a row, made
/// from `after_us` on (µs since the Unix epoch), whose measured joints
/// move; what it saw instead if they never came.
pub async fn wait_until_moving(operator: &mut Client, after_us: u64, limit: Duration) -> Result<(), String> {
    let deadline = Instant::now() + limit;
    let mut last_frame = Value::Null;
    let mut safety = Vec::new();
    let mut moving = 0;
    loop {
        let m = operator.next().await;
        if m["type"] == "state" && m["created_us"].as_u64().is_some_and(|created| created >= after_us) {
            let moves = m["joints"]["velocity"].as_array().unwrap().iter().any(|v| v.as_f64().unwrap().abs() > 0.1);
            moving = if moves { moving + 1 } else { 0 };
            if moving >= MOVING_FRAMES {
                return Ok(());
            }
            last_frame = m;
        } else if m["type"] == "safety" {
            safety.push(m);
        }
        if Instant::now() > deadline {
            return Err(format!(
                "the arm never moved; safety messages {safety:?}; last frame estopped {} stale {} joints {}",
                last_frame["estopped"], last_frame["stale"], last_frame["joints"]
            ));
        }
    }
}

/// Waits (bounded) for a `safety` message about `stream` (`fresh` or not).
pub async fn wait_for_safety(operator: &mut Client, stream: &str, fresh: bool) -> Value {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let m = operator.next().await;
        if m["type"] == "safety" && m["stream"] == stream && m["fresh"] == fresh {
            return m;
        }
        assert!(Instant::now() < deadline, "no safety message for {stream} (fresh: {fresh})");
    }
}
