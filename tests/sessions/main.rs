//! Session recording end to end: a real `tandem serve` records, a second,
//! independent reader (Python's `mcap` package) reads the file back, a
//! SIGKILL mid-run is repaired, and the sessions API serves ranges and
//! refuses observers.

#[path = "../support/mod.rs"]
mod support;

mod questionnaires;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use serde_json::{Value, json};
use support::server::Server;
use support::{NewStudy, repo, tandem};

/// The one `.mcap` file in `dir`.
fn session_file(dir: &Path) -> PathBuf {
    let files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    assert_eq!(files.len(), 1, "one session per run: {files:?}");
    files[0].clone()
}

fn show(file: &Path) -> Value {
    let out = tandem(&[&"sessions", &"show", &file]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    serde_json::from_str(&out.stdout).unwrap()
}

/// The JSON a Python reader in `tests/` prints about `path`, run in
/// target/venv (scripts/setup.sh installs its packages).
fn python_reader(script: &str, path: &Path) -> Value {
    python_reader_with(script, path, &[])
}

fn python_reader_with(script: &str, path: &Path, args: &[&Path]) -> Value {
    let python = Command::new(repo().join("target/venv/bin/python"))
        .arg(repo().join("tests/peers").join(script))
        .arg(path)
        .args(args)
        .output()
        .expect("target/venv (scripts/setup.sh)");
    assert!(python.status.success(), "{script}: {}", String::from_utf8_lossy(&python.stderr));
    serde_json::from_slice(&python.stdout).unwrap()
}

/// What the independent reader (`tests/peers/read_session.py`, Python's `mcap`)
/// finds in `file`, the Foxglove channels checked against Foxglove's own
/// JSON Schemas (npm `@foxglove/schemas`, target/npm: scripts/setup.sh).
fn independent_reader(file: &Path) -> Value {
    python_reader_with("read_session.py", file, &[&repo().join("target/npm/node_modules")])
}

async fn sim_time(server: &Server) -> f64 {
    let (_, health) = server.http("GET", "/api/health", &[], "").await;
    serde_json::from_str::<Value>(&health).unwrap()["t"].as_f64().unwrap_or(0.0)
}

#[tokio::test]
async fn a_recorded_session_reads_back_in_an_independent_reader() {
    let before_ns = unix_ns();
    let mut server = Server::start();
    tokio::time::sleep(Duration::from_secs(2)).await;
    let bearer = format!("Bearer {}", server.token);
    let (status, body) =
        server.http("PUT", "/api/thresholds", &[("Authorization", &bearer)], r#"{"coop_enter": 0.85}"#).await;
    assert_eq!(status, 200, "{body}");
    tokio::time::sleep(Duration::from_secs(1)).await;
    server.signal("INT");
    server.wait_for_exit(Duration::from_secs(15));

    let file = session_file(&server.sessions);
    let ours = show(&file);
    assert_eq!(ours["complete"], true, "a clean stop writes the summary: {ours}");
    let theirs = independent_reader(&file);
    assert_eq!(theirs["counts"], ours["counts"], "both readers count the same messages per channel");
    assert_eq!(theirs["chunk_compressions"], json!(["zstd"]), "every chunk compressed");
    // Every message is what its channel's schema says.
    let total: u64 = ours["counts"].as_object().unwrap().values().map(|n| n.as_u64().unwrap()).sum();
    assert_eq!(theirs["validated"], total, "every message checked against its schema");
    assert_eq!(theirs["invalid"], json!({}), "every message matches its schema");
    for topic in [
        "/tandem/config",
        "/tandem/state",
        "/tandem/intentions",
        "/tandem/wrist",
        "/tandem/camera/detections",
        "/tandem/joint_states",
        "/tandem/wrench",
        "/tandem/end_effector",
        "/tandem/robot_status",
        "/tandem/thresholds",
    ] {
        assert!(theirs["counts"][topic].as_u64().unwrap_or(0) > 0, "{topic} recorded: {theirs}");
        assert_eq!(theirs["encodings"][topic], serde_json::json!(["json", "jsonschema"]), "{topic}");
    }
    // Foxglove's channels: its own types, protobuf, one scene and one tool
    // pose per frame, the regions when they change; each message valid under
    // Foxglove's JSON Schema for its type.
    let states = theirs["counts"]["/tandem/state"].as_u64().unwrap();
    for topic in ["/foxglove/scene", "/foxglove/tf"] {
        assert_eq!(theirs["counts"][topic].as_u64(), Some(states), "{topic}: one per frame");
    }
    let regions = theirs["counts"]["/foxglove/regions"].as_u64().unwrap();
    assert!((3..states).contains(&regions), "at least once a second, not every frame: {regions} for {states}");
    for topic in ["/foxglove/scene", "/foxglove/regions", "/foxglove/tf"] {
        assert_eq!(theirs["encodings"][topic], json!(["protobuf", "protobuf"]), "{topic}");
    }
    // The flow's call log: protobuf by column, its descriptor in the file;
    // a force call for each 500 Hz sample, a track for each fresh fused
    // wrist (a frame's wrist also coasts a moment after the last one).
    assert_eq!(theirs["encodings"]["/tandem/flow_inputs"], json!(["protobuf", "protobuf"]));
    let calls = &theirs["flow_calls"];
    assert_eq!((&calls["start"], &calls["thresholds"]), (&json!(1), &json!(1)), "{calls}");
    assert_eq!(calls["force"], theirs["wrench_samples"], "every force sample recorded, and fed to the flow: {calls}");
    let tracks = calls["track"].as_u64().unwrap_or(0) + calls["track_with_end_effector"].as_u64().unwrap_or(0);
    let wrists = theirs["counts"]["/tandem/wrist"].as_u64().unwrap();
    assert!(tracks <= wrists && tracks + wrists / 10 >= wrists, "{tracks} tracks for {wrists} wrists: {calls}");
    let arm = &theirs["first"]["/foxglove/scene"]["entities"][0];
    assert_eq!(arm["id"], "arm");
    assert_eq!(arm["frame_id"], "base");
    assert_eq!(arm["lines"][0]["points"].as_array().unwrap().len(), 7, "six links: {arm}");
    let sec = arm["timestamp"]["sec"].as_u64().unwrap();
    assert!(sec * 1_000_000_000 + 60_000_000_000 > before_ns, "stamped with the Unix time: {sec}");
    let cubes = theirs["first"]["/foxglove/regions"]["entities"].as_array().unwrap();
    assert!(cubes.len() >= 2 && cubes.iter().all(|e| e["cubes"].as_array().unwrap().len() == 1), "{cubes:?}");
    let tool = &theirs["first"]["/foxglove/tf"]["transforms"][0];
    assert_eq!((&tool["parent_frame_id"], &tool["child_frame_id"]), (&json!("base"), &json!("tool0")));
    assert!(states >= 75, "about 3 s at 30 Hz, got {states}");
    let wrench = theirs["wrench_samples"].as_u64().unwrap();
    assert!(wrench >= states * 15, "500 Hz force samples: {wrench} for {states} frames");
    // A frame's samples in one message: not one message per sample.
    let wrench_messages = theirs["counts"]["/tandem/wrench"].as_u64().unwrap();
    assert!(wrench_messages <= states + 1, "{wrench_messages} wrench messages for {states} frames");
    assert_eq!(theirs["thresholds"].as_array().unwrap().len(), 1);
    assert_eq!(theirs["thresholds"][0]["thresholds"]["coop_enter"], 0.85);
    let by = theirs["thresholds"][0]["changed_by"].as_str().unwrap();
    assert!(by.starts_with("operator@127.0.0.1:") && by.ends_with("(REST)"), "who changed it: {by}");
    // Log times are Unix epoch ns, when it happened: the config message
    // first, at the session's start.
    let log_times = &theirs["log_times"];
    let (first, last) = (log_times["first"].as_u64().unwrap(), log_times["last"].as_u64().unwrap());
    assert_eq!(log_times["config"].as_u64(), Some(first), "the config opens the session clock: {log_times}");
    let after_ns = unix_ns();
    let minute = 60_000_000_000;
    assert!(first + minute > before_ns && first < after_ns, "{first} ns: not between {before_ns} and {after_ns}");
    assert!(last >= first + 2_000_000_000 && last < after_ns + minute, "{first}..{last} ns for a 3 s run");

    foxglove_scene_as_drawn(&file);
}

/// Foxglove's scene of `file` as an independent reader draws it
/// (`tests/peers/render_scene.py`, from the protobuf on `/foxglove/scene` and
/// `/foxglove/regions` alone), held against Tandem's own channels at that
/// moment, and screenshot by Chromium into
/// `target/screenshots/foxglove-scene.png`.
fn foxglove_scene_as_drawn(file: &Path) {
    let folder = repo().join("target/screenshots");
    std::fs::create_dir_all(&folder).unwrap();
    let svg = folder.join("foxglove-scene.svg");
    let drawn = python_reader_with("render_scene.py", file, &[&svg]);
    let entities = drawn["entities"].as_array().unwrap();
    assert!(entities.iter().all(|e| e["frame_id"] == "base"), "{drawn}");
    let entity = |id: &str| entities.iter().find(|e| e["id"] == id).unwrap_or_else(|| panic!("{id} in {drawn}"));
    // The arm: six links from the base, the tool on to the tool point,
    // which is where the session's end effector was at that moment.
    let arm = entity("arm");
    let links = arm["lines"][0].as_array().unwrap();
    assert_eq!((links.len(), &links[0]), (7, &json!([0.0, 0.0, 0.0])), "{arm}");
    assert_eq!(arm["lines"][1], json!([links[6], drawn["end_effector"]]), "the tool: {arm}");
    assert_eq!(arm["spheres"][0]["at"], drawn["end_effector"], "{arm}");
    // Every region of the config, a cube at its centre, labelled.
    for region in drawn["regions"].as_array().unwrap() {
        let cube = entity(&format!("region/{}", region["name"].as_str().unwrap()));
        assert_eq!((&cube["cubes"][0]["at"], &cube["texts"][0]), (&region["center"], &region["name"]), "{cube}");
    }
    let png = folder.join("foxglove-scene.png");
    let shot = Command::new("chromium")
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--window-size=900,480"])
        .arg(format!("--screenshot={}", png.display()))
        .arg(format!("file://{}", svg.display()))
        .output()
        .expect("chromium (scripts/setup.sh)");
    assert!(shot.status.success() && png.metadata().unwrap().len() > 5000, "{}", String::from_utf8_lossy(&shot.stderr));
}

fn unix_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64
}

/// A session written before log times became Unix epoch times (they
/// counted from 0), kept as written then (`tandem serve --seed 3`, about
/// 12 s with a threshold change): it still lists, shows and replays.
const FIXTURE_FROM_ZERO: &str = "tests/fixtures/session-log-times-from-zero.mcap";

#[test]
fn a_session_from_before_unix_log_times_still_shows_and_replays_the_same() {
    let file = repo().join(FIXTURE_FROM_ZERO);
    let info = show(&file);
    assert_eq!(info["complete"], true, "{info}");
    assert_eq!(info["started_unix_ms"], 1797508335636u64, "{info}");
    assert!((info["duration_s"].as_f64().unwrap() - 12.178).abs() < 1e-3, "{info}");
    assert_eq!(info["counts"]["/tandem/state"], 247, "{info}");
    assert_eq!(info["indexed_decisions"], 3, "{info}");
    let (events, differences, summary) = replay(&file, &[]);
    let at: Vec<(f64, &str)> =
        events.iter().map(|e| (e["session_s"].as_f64().unwrap(), e["event"].as_str().unwrap())).collect();
    assert_eq!(at, [(4.734, "alignment_started"), (8.1, "alignment_ended"), (8.1, "task_queued")], "{summary}");
    assert!(differences.is_empty() && summary["trials"] == 1, "{summary}");
}

/// A session whose flow inputs are protobuf by column (`tandem.FlowInputs`),
/// kept as written by the first Tandem that wrote them (`tandem serve
/// --seed 3`, about 19 s, `align_dwell_s` set to 2.5 at about 6 s): what a
/// later change of the format must still read the same.
const FIXTURE_PROTOBUF_CALLS: &str = "tests/fixtures/session-protobuf-call-log.mcap";

#[test]
fn a_session_with_the_protobuf_call_log_shows_replays_and_reads_the_same() {
    let file = repo().join(FIXTURE_PROTOBUF_CALLS);
    let info = show(&file);
    assert_eq!((&info["complete"], &info["started_unix_ms"]), (&json!(true), &json!(1797597492871u64)), "{info}");
    assert_eq!(
        (&info["counts"]["/tandem/flow_inputs"], &info["counts"]["/tandem/wrench"]),
        (&json!(399), &json!(6586))
    );
    let (events, differences, summary) = replay(&file, &[]);
    let at: Vec<(f64, &str)> =
        events.iter().map(|e| (e["session_s"].as_f64().unwrap(), e["event"].as_str().unwrap())).collect();
    assert_eq!(at, [(4.734, "alignment_started"), (8.1, "alignment_ended"), (8.1, "task_queued")], "{summary}");
    assert!(differences.is_empty() && summary["trials"] == 1, "{summary}");
    // Every call came back: a longer dwell than the trial's 3.4 s of
    // alignment loses all three decisions.
    let dir = tempfile::tempdir().unwrap();
    let longer = dir.path().join("longer.toml");
    std::fs::write(&longer, "align_dwell_s = 6.0\n").unwrap();
    let (_, differences, summary) = replay(&file, &["--thresholds", longer.to_str().unwrap()]);
    assert_eq!((differences.len(), &summary["lost"]), (3, &json!(3)), "{summary}");
    // And the independent reader decodes them with the file's descriptor.
    let theirs = independent_reader(&file);
    assert_eq!(theirs["invalid"], json!({}));
    let calls = json!({"start": 1, "force": 6586, "track_with_end_effector": 389, "thresholds": 1, "pop_task": 1});
    assert_eq!(theirs["flow_calls"], calls);
}

#[tokio::test]
async fn a_session_killed_mid_run_is_repaired_losing_at_most_a_second() {
    let mut server = Server::start();
    tokio::time::sleep(Duration::from_millis(3500)).await;
    let t_before_kill = sim_time(&server).await;
    server.signal("KILL");
    server.wait_for_exit(Duration::from_secs(15));

    let file = session_file(&server.sessions);
    assert_eq!(show(&file)["complete"], false, "a killed recording has no summary");
    let repaired = file.with_extension("repaired.mcap");
    let out = tandem(&[&"sessions", &"repair", &file, &"--out", &repaired]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let info = show(&repaired);
    assert_eq!(info["complete"], true);
    assert!(info["indexed_decisions"].is_u64(), "repair writes the session index: {info}");
    // The session clock starts at 0 with the config: the duration is the
    // time of the last message kept.
    let kept_until = info["duration_s"].as_f64().unwrap();
    assert!(
        kept_until >= t_before_kill - 1.0,
        "kept {kept_until} s of a session killed after {t_before_kill} s (at most 1 s may be lost)"
    );
    assert!(info["counts"]["/tandem/state"].as_u64().unwrap() as f64 >= (t_before_kill - 1.0) * 29.0);
}

/// The total in a `Content-Range: bytes a-b/TOTAL` response head.
fn total_of(head: &str) -> u64 {
    let line = head.lines().find(|l| l.to_ascii_lowercase().starts_with("content-range:")).expect(head);
    line.rsplit('/').next().unwrap().trim().parse().unwrap()
}

#[tokio::test]
async fn the_session_in_progress_is_served_as_a_complete_file_that_any_reader_opens() {
    let server = Server::start_with(&[]);
    tokio::time::sleep(Duration::from_secs(3)).await;
    let (_, list) = server.http("GET", "/api/sessions", &[], "").await;
    let list: Value = serde_json::from_str(&list).unwrap();
    let id = list[0]["id"].as_str().unwrap().to_owned();
    assert_eq!(list[0]["complete"], false, "{list}");
    let url = format!("/api/sessions/{id}/file");

    // The size a reader first sees names the view it reads from then on.
    let (status, head, _) = server.http_bytes("GET", &url, &[("Range", "bytes=0-0")], "").await;
    assert_eq!(status, 206, "{head}");
    assert!(head.to_ascii_lowercase().contains("x-tandem-live: 1"), "the page is told it is live: {head}");
    let size = total_of(&head);
    tokio::time::sleep(Duration::from_millis(2500)).await; // two more chunks closed
    let (status, head, _) = server.http_bytes("GET", &url, &[("Range", "bytes=0-0")], "").await;
    assert_eq!(status, 206);
    assert!(total_of(&head) > size, "the view grows with the recording");
    let (status, head, view) = server.http_bytes("GET", &format!("{url}?size={size}"), &[], "").await;
    assert_eq!(status, 200, "the view of {size} bytes is still kept: {head}");
    assert_eq!(view.len() as u64, size);
    // A range of the pinned view is the same bytes as the whole.
    let range = format!("bytes={}-{}", size - 5000, size - 1);
    let (status, _, tail) = server.http_bytes("GET", &format!("{url}?size={size}"), &[("Range", &range)], "").await;
    assert_eq!((status, tail.as_slice()), (206, &view[view.len() - 5000..]));
    // Its chunks are the file's own bytes, written before.
    let on_disk = std::fs::read(server.sessions.join(format!("{id}.mcap"))).unwrap();
    let common = view.iter().zip(&on_disk).take_while(|(a, b)| a == b).count();
    assert!(common > view.len() / 2 && common < view.len(), "{common} of {} bytes shared", view.len());
    let (status, body) = server.http("GET", &format!("{url}?size=12345"), &[], "").await;
    assert_eq!(status, 412, "a view that is gone is refused, not mixed with another: {body}");
    assert!(body.contains("open it again"), "{body}");

    // The view is a complete, indexed file: ours and the independent reader
    // agree on every count (ours from the summary, theirs from the messages).
    let copy = tempfile::tempdir().unwrap();
    let file = copy.path().join("live.mcap");
    std::fs::write(&file, &view).unwrap();
    let ours = show(&file);
    assert_eq!(ours["complete"], true, "{ours}");
    let theirs = independent_reader(&file);
    assert_eq!(theirs["counts"], ours["counts"], "the summary's counts are the messages'");
    assert_eq!(theirs["invalid"], json!({}));
    assert_eq!(theirs["chunk_compressions"], json!(["zstd"]));
    assert!(ours["counts"]["/tandem/state"].as_u64().unwrap() >= 30, "{ours}");
    assert!(ours["duration_s"].as_f64().unwrap() >= 1.0, "{ours}");
    // And it replays, as the file will once finished.
    let (_, _, summary) = replay(&file, &[]);
    assert_eq!(summary["trials"], 1, "{summary}");
}

#[tokio::test]
async fn the_sessions_api_lists_serves_ranges_and_refuses_observers() {
    let server = Server::start();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let (status, list) = server.http("GET", "/api/sessions", &[], "").await;
    assert_eq!(status, 200);
    let list: Value = serde_json::from_str(&list).unwrap();
    let id = list[0]["id"].as_str().unwrap().to_owned();
    assert!(list[0]["size_bytes"].as_u64().unwrap() > 0);

    let (status, head, body) =
        server.http_bytes("GET", &format!("/api/sessions/{id}/file"), &[("Range", "bytes=0-7")], "").await;
    assert_eq!(status, 206, "{head}");
    assert_eq!(body, b"\x89MCAP0\r\n", "the first 8 bytes: MCAP's magic");
    assert!(head.to_ascii_lowercase().contains("content-range: bytes 0-7/"), "{head}");

    // Every refusal has the protocol's error shape, and says what to do.
    let error_of = |body: &str| -> serde_json::Value { serde_json::from_str(body).unwrap() };
    let (status, body) = server.http("DELETE", &format!("/api/sessions/{id}"), &[], "").await;
    assert_eq!(status, 403, "an observer cannot delete");
    let refusal = error_of(&body);
    assert_eq!((refusal["ok"].clone(), refusal["error"]["code"].clone()), (json!(false), json!("forbidden")));
    let message = refusal["error"]["message"].as_str().unwrap();
    assert!(message.contains("DELETE /api/sessions/{id} needs the operator token"), "{message}");
    let bearer = format!("Bearer {}", server.token);
    let (status, body) = server.http("DELETE", &format!("/api/sessions/{id}"), &[("Authorization", &bearer)], "").await;
    assert_eq!(status, 409, "not the session being recorded: {body}");
    assert_eq!(error_of(&body)["error"]["code"], "unavailable", "{body}");
    let (status, body) = server.http("GET", "/api/sessions/..%2F..%2Fetc%2Fpasswd", &[], "").await;
    assert_eq!(status, 404);
    assert_eq!(error_of(&body)["error"]["code"], "not_found", "{body}");
    let (status, body) = server.http("GET", "/api/ros", &[], "").await;
    assert_eq!(status, 404, "no ROS 2 bridge in simulation");
    assert!(error_of(&body)["error"]["message"].as_str().unwrap().contains("--ros"), "{body}");

    // An older session, finished, is the operator's to delete.
    let old = server.sessions.join("session-1.mcap");
    std::fs::copy(server.sessions.join(format!("{id}.mcap")), &old).unwrap();
    let (status, _) = server.http("DELETE", "/api/sessions/session-1", &[("Authorization", &bearer)], "").await;
    assert_eq!(status, 204);
    assert!(!old.exists());
}

/// The replay's JSON lines, split into events, differences and the summary.
fn replay(file: &Path, options: &[&str]) -> (Vec<Value>, Vec<Value>, Value) {
    let mut args: Vec<&dyn AsRef<std::ffi::OsStr>> = vec![&"replay", &file];
    args.extend(options.iter().map(|o| o as &dyn AsRef<std::ffi::OsStr>));
    let out = tandem(&args);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let lines: Vec<Value> = out.stdout.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    let (summary, rest) = lines.split_last().expect("a summary line");
    assert_eq!(summary["event"], "summary");
    let (differences, events) = rest.iter().cloned().partition(|l| l["event"] == "difference");
    (events, differences, summary.clone())
}

#[tokio::test]
async fn an_unchanged_replay_reproduces_the_recorded_decisions_and_a_changed_one_marks_differences() {
    let mut server = Server::start();
    // Ten times real time: a minute of the workcell in six seconds, with a
    // threshold change in the middle that the replay must follow.
    let mut operator = server.speed_up(10.0).await;
    tokio::time::sleep(Duration::from_secs(3)).await;
    let reply = operator.command(json!({"type": "set_thresholds", "id": 3, "thresholds": {"align_enter": 0.75}})).await;
    assert_eq!(reply["ok"], true, "{reply}");
    tokio::time::sleep(Duration::from_secs(3)).await;
    server.signal("INT");
    server.wait_for_exit(Duration::from_secs(15));
    let file = session_file(&server.sessions);

    let (events, differences, summary) = replay(&file, &[]);
    assert!(events.len() >= 5, "a minute of work decides things: {summary}");
    assert_eq!(summary["recorded_events"], events.len(), "{summary}");
    assert!(differences.is_empty(), "the same inputs and thresholds give the same decisions: {differences:#?}");
    assert_eq!(summary["differences"], 0);
    assert_eq!(show(&file)["indexed_decisions"], summary["recorded_events"], "the index lists every decision");

    let stricter = server.sessions.join("stricter.toml");
    std::fs::write(&stricter, "align_dwell_s = 4.0\ncoop_dwell_s = 3.0\n").unwrap();
    let (_, differences, summary) = replay(&file, &["--thresholds", stricter.to_str().unwrap()]);
    assert!(!differences.is_empty(), "longer dwells change the decisions: {summary}");
    for d in &differences {
        assert!(["gained", "lost", "earlier", "later"].contains(&d["change"].as_str().unwrap()), "{d}");
        assert!(!d["summary"].as_str().unwrap().is_empty());
    }

    // Other trees: the task layer alone never decides on cooperation.
    let (events, _, _) = replay(&file, &["--flow", "task-only"]);
    assert!(events.iter().all(|e| e["event"] != "cooperation_detected" && e["event"] != "abnormal_detected"));
    let out = tandem(&[&"replay", &file, &"--flow", &"it-only"]);
    assert_eq!(out.code, 2);
    assert!(out.stderr.contains("hit-itvt, hit-it or task-only"), "{}", out.stderr);
    let out = tandem(&[&"replay", &file, &"--kappa", &"1.5"]);
    assert_eq!(out.code, 1);
    assert!(out.stderr.contains("kappa"), "{}", out.stderr);
}

/// A rosbag2 file from an independent writer (`tests/peers/write_rosbag.py`).
fn write_rosbag(bag: &Path, options: &[&str]) {
    let target = tandem_shared::flow::cell::default_regions().into_iter().find(|r| r.name == "1").unwrap().center;
    let python = Command::new(repo().join("target/venv/bin/python"))
        .arg(repo().join("tests/peers/write_rosbag.py"))
        .arg(bag)
        .args([target.x, target.y, target.z].map(|v| v.to_string()))
        .args(options)
        .output()
        .expect("target/venv has mcap-ros2-support (scripts/setup.sh)");
    assert!(python.status.success(), "{}", String::from_utf8_lossy(&python.stderr));
}

#[test]
fn a_rosbag2_recording_imports_as_a_session_that_replays() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("ur5e_trial.mcap");
    write_rosbag(&bag, &[]);

    let session = dir.path().join("session-imported.mcap");
    let out = tandem(&[&"sessions", &"import", &bag, &"--out", &session]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let info = show(&session);
    assert_eq!(info["complete"], true, "{info}");
    let states = info["counts"]["/tandem/state"].as_u64().unwrap();
    assert!((400..=425).contains(&states), "14 s at 30 Hz: {states} frames");
    let theirs = python_reader("read_session.py", &session);
    assert_eq!(theirs["wrench_samples"], 7000, "every 500 Hz wrench sample");

    // The wrist dwelt over region 1: an alignment there, and the replay
    // re-runs the imported decisions exactly.
    let (events, differences, summary) = replay(&session, &[]);
    assert!(events.iter().any(|e| e["event"] == "alignment_started" && e["region"] == "1"), "{events:#?}");
    assert!(differences.is_empty() && summary["recorded_events"] == events.len(), "{summary}");
    // Its log times are the bag's own (the writer stamps from 1.7e9 s).
    let theirs = independent_reader(&session);
    let first = theirs["log_times"]["first"].as_u64().unwrap();
    assert!((1_700_000_000_000_000_000..1_700_000_001_000_000_000).contains(&first), "{first} ns");
    assert_eq!(theirs["invalid"], json!({}), "every imported message matches its schema");

    let wrong = dir.path().join("topics.toml");
    std::fs::write(&wrong, "joint_states = \"/nothing\"\nwrench = \"/nothing\"\nwrist = \"/nothing/{camera}\"\n")
        .unwrap();
    let out = tandem(&[&"sessions", &"import", &bag, &"--topics", &wrong, &"--out", &session]);
    assert_eq!(out.code, 1);
    assert!(out.stderr.contains("none of the topics"), "{}", out.stderr);
}

/// A rosbag2 bag as the independent reader (`tests/peers/read_rosbag.py`, the
/// `rosbags` package) sees it.
fn read_rosbag(bag: &Path) -> Value {
    python_reader("read_rosbag.py", bag)
}

#[test]
fn an_exported_session_is_a_rosbag2_bag_whose_import_makes_the_same_decisions() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("ur5e_trial.mcap");
    write_rosbag(&bag, &[]);
    let first = dir.path().join("session-first.mcap");
    assert_eq!(tandem(&[&"sessions", &"import", &bag, &"--out", &first]).code, 0);

    let exported = dir.path().join("bags").join("trial_export");
    let out = tandem(&[&"sessions", &"export", &first, &"--rosbag2", &exported]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert!(out.stdout.contains("/force_torque_sensor_broadcaster/wrench: 7000"), "{}", out.stdout);
    assert!(exported.join("metadata.yaml").is_file() && exported.join("trial_export_0.mcap").is_file());

    // rosbag2's layout, read by an independent reader: every message
    // decodes against Jazzy's own types, the stored definitions declare
    // Jazzy's fields, and the stamps are the bag's.
    let theirs = read_rosbag(&exported);
    assert_eq!(theirs["failures"], json!({}), "{theirs}");
    assert_eq!(theirs["decoded"], theirs["info"]["message_count"]);
    for ros_type in ["sensor_msgs/msg/JointState", "geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/PointStamped"]
    {
        assert_eq!(theirs["definitions_match_jazzy"][ros_type], true, "{ros_type}: {theirs}");
    }
    let topics = &theirs["topics"];
    assert_eq!(topics["/force_torque_sensor_broadcaster/wrench"]["count"], 7000, "every force sample");
    for camera in ["top", "side"] {
        let wrist = &topics[format!("/camera_{camera}/wrist")];
        assert!(wrist["count"].as_u64().unwrap() > 300, "{camera}: {wrist}");
        assert_eq!(theirs["wrist_frames"][format!("/camera_{camera}/wrist")], json!(["base"]));
    }
    let joints = topics["/joint_states"]["count"].as_u64().unwrap();
    assert!((415..=425).contains(&joints), "a joint state per 30 Hz frame: {joints}");
    for (topic, t) in topics.as_object().unwrap() {
        assert_eq!(t["stamps_are_log_times"], true, "{topic}");
        let first = t["first_stamp"].as_u64().unwrap();
        assert!((1_700_000_000_000_000_000..1_700_000_001_000_000_000).contains(&first), "{topic}: {first} ns");
    }
    assert_eq!(theirs["first_joints"]["name"][0], "shoulder_pan_joint");
    assert!((theirs["first_joints"]["position"][0].as_f64().unwrap() - std::f64::consts::PI).abs() < 1e-12);
    assert!((0.5..2.0).contains(&theirs["max_force_n"].as_f64().unwrap()), "about 1 N: {theirs}");

    // Imported again, the bag gives the same decisions at the same times,
    // and that session replays them exactly.
    let again = dir.path().join("session-again.mcap");
    let out = tandem(&[&"sessions", &"import", &exported, &"--out", &again]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let (before, _, _) = replay(&first, &[]);
    let (after, differences, summary) = replay(&again, &[]);
    assert!(before.iter().any(|e| e["event"] == "alignment_started" && e["region"] == "1"), "{before:#?}");
    assert_eq!(after.len(), before.len(), "{after:#?}");
    for (a, b) in after.iter().zip(&before) {
        assert_eq!((&a["event"], &a["region"]), (&b["event"], &b["region"]));
        assert!((a["t"].as_f64().unwrap() - b["t"].as_f64().unwrap()).abs() < 1e-6, "{a} against {b}");
    }
    assert!(differences.is_empty() && summary["recorded_events"] == after.len(), "{summary}");

    // Nothing is overwritten; a session cut short is refused, and leaves no bag.
    let out = tandem(&[&"sessions", &"export", &again, &"--rosbag2", &exported]);
    assert_eq!(out.code, 1);
    assert!(out.stderr.contains("already exists; it is not overwritten"), "{}", out.stderr);
    assert_eq!(read_rosbag(&exported)["decoded"], theirs["decoded"], "the first export is intact");
    let bytes = std::fs::read(&first).unwrap();
    let cut = dir.path().join("session-cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let partial = dir.path().join("partial");
    let out = tandem(&[&"sessions", &"export", &cut, &"--rosbag2", &partial]);
    assert_eq!(out.code, 1);
    assert!(out.stderr.contains("tandem sessions repair"), "{}", out.stderr);
    assert!(!partial.exists(), "no half-written bag is left");
}

#[test]
fn stamps_a_bag_cannot_mean_are_skipped_and_counted_and_the_length_is_capped() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bad_stamps.mcap");
    write_rosbag(&bag, &["--bad-stamps"]);

    // One message stamped 0 once meant a session from 1970 onwards: tens of
    // billions of 30 Hz frames. Now it is 14 s, as the bag.
    let session = dir.path().join("session-bad-stamps.mcap");
    let started = std::time::Instant::now();
    let out = tandem(&[&"sessions", &"import", &bag, &"--out", &session]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert!(started.elapsed() < Duration::from_secs(60), "took {:?}", started.elapsed());
    assert!(
        out.stdout.contains("skipped 3 messages: 2 stamped more than 60 s outside the bag's receive times")
            && out.stdout.contains("1 more than 1 s out of order"),
        "{}",
        out.stdout
    );
    let info = show(&session);
    let states = info["counts"]["/tandem/state"].as_u64().unwrap();
    assert!((400..=425).contains(&states), "14 s at 30 Hz: {states} frames");
    let theirs = python_reader("read_session.py", &session);
    assert_eq!(theirs["wrench_samples"], 7000, "the good samples, none of the bad");

    // --max-duration cuts the session, and says how much it left out.
    let short = dir.path().join("session-short.mcap");
    let out = tandem(&[&"sessions", &"import", &bag, &"--out", &short, &"--max-duration", &"5"]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    assert!(out.stdout.contains("beyond --max-duration 5 s"), "{}", out.stdout);
    let states = show(&short)["counts"]["/tandem/state"].as_u64().unwrap();
    assert!((145..=160).contains(&states), "5 s at 30 Hz: {states} frames");
}

#[tokio::test]
async fn no_file_is_overwritten_followed_through_a_link_or_named_by_its_path() {
    let dir = tempfile::tempdir().unwrap();
    let sessions = dir.path().join("sessions");
    let mut server = Server::start_with(&["--sessions", sessions.to_str().unwrap()]);
    tokio::time::sleep(Duration::from_millis(1500)).await;
    server.signal("KILL");
    server.wait_for_exit(Duration::from_secs(10));
    drop(server);
    let damaged = session_file(&sessions);
    let before = std::fs::read(&damaged).unwrap();

    // A repair never writes over its input, however the path is spelt.
    let spelt = sessions.join(".").join(damaged.file_name().unwrap());
    let out = tandem(&[&"sessions", &"repair", &damaged, &"--out", &spelt]);
    assert_ne!(out.code, 0);
    assert!(out.stderr.contains("never writes over its input"), "{}", out.stderr);
    // Nor over another existing file.
    let existing = dir.path().join("notes.mcap");
    std::fs::write(&existing, b"precious").unwrap();
    let out = tandem(&[&"sessions", &"repair", &damaged, &"--out", &existing]);
    assert_ne!(out.code, 0);
    assert!(out.stderr.contains("already exists"), "{}", out.stderr);
    assert_eq!(std::fs::read(&existing).unwrap(), b"precious");
    assert_eq!(std::fs::read(&damaged).unwrap(), before, "the damaged file is untouched");
    // The default repair lands beside it, whole, and the API can address it.
    let out = tandem(&[&"sessions", &"repair", &damaged]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    // A symlink in the folder (here to a file outside it) is not followed.
    std::os::unix::fs::symlink(&existing, sessions.join("link.mcap")).unwrap();

    let server = Server::start_with(&["--sessions", sessions.to_str().unwrap()]);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let (status, list) = server.http("GET", "/api/sessions", &[], "").await;
    assert_eq!(status, 200);
    let list: Value = serde_json::from_str(&list).unwrap();
    let ids: Vec<&str> = list.as_array().unwrap().iter().map(|s| s["id"].as_str().unwrap()).collect();
    let stem = damaged.file_stem().unwrap().to_str().unwrap();
    let repaired_id = format!("{stem}.repaired");
    assert!(ids.contains(&repaired_id.as_str()), "the repaired file is listed: {ids:?}");
    assert!(!ids.contains(&"link"), "a symlink is not listed: {ids:?}");
    assert!(list.as_array().unwrap().iter().all(|s| s.get("path").is_none()), "ids, not paths: {list}");
    let (status, _) = server.http("GET", &format!("/api/sessions/{repaired_id}"), &[], "").await;
    assert_eq!(status, 200, "the repaired file is addressable");
    let (status, _) = server.http("GET", "/api/sessions/link/file", &[], "").await;
    assert_eq!(status, 404, "a symlink is not served");
    // A Range header of 30,000 ranges is refused at once, before it is
    // parsed (431: longer than the 64 KiB a connection may buffer), and the
    // server serves on; one of more than 8 short ranges gets 416.
    let ranges = format!("bytes={}", (0..30_000).map(|i| format!("{}-{}", i * 2, i * 2)).collect::<Vec<_>>().join(","));
    let started = std::time::Instant::now();
    let (status, head, _) =
        server.http_bytes("GET", &format!("/api/sessions/{repaired_id}/file"), &[("Range", &ranges)], "").await;
    assert_eq!(status, 431, "{head}");
    eprintln!("30,000 ranges refused in {:?}", started.elapsed());
    let nine = format!("bytes={}", (0..9).map(|i| format!("{}-{}", i * 2, i * 2)).collect::<Vec<_>>().join(","));
    let (status, head, _) =
        server.http_bytes("GET", &format!("/api/sessions/{repaired_id}/file"), &[("Range", &nine)], "").await;
    assert_eq!(status, 416, "{head}");
    let (status, _) = server.http("GET", "/api/health", &[], "").await;
    assert_eq!(status, 200);
}

#[tokio::test]
async fn who_sent_each_estop_resume_and_threshold_change_is_recorded_and_told() {
    let mut server = Server::start();
    let mut observer = server.connect().await;
    observer.next_of("hello").await;
    let reply = observer.command(json!({"type": "estop", "id": 1})).await;
    assert_eq!(reply["ok"], true);
    let notice = observer.next_of("notice").await;
    let message = notice["message"].as_str().unwrap();
    assert!(message.starts_with("estop by observer@127.0.0.1:"), "{notice}");
    let mut operator = server.connect().await;
    operator.next_of("hello").await;
    operator.command(json!({"type": "auth", "id": 1, "token": server.token})).await;
    let reply = operator.command(json!({"type": "resume", "id": 2})).await;
    assert_eq!(reply["ok"], true);
    let bearer = format!("Bearer {}", server.token);
    let (status, _) =
        server.http("PUT", "/api/thresholds", &[("Authorization", &bearer)], r#"{"coop_dwell_s": 1.2}"#).await;
    assert_eq!(status, 200);
    tokio::time::sleep(Duration::from_millis(1200)).await;
    server.signal("INT");
    server.wait_for_exit(Duration::from_secs(15));
    let info = show(&session_file(&server.sessions));
    assert_eq!(info["counts"]["/tandem/actions"], 2, "the e-stop and the resume: {info}");
    // The REST change names its sender, not "rest".
    let theirs = independent_reader(&session_file(&server.sessions));
    let text = theirs.to_string();
    assert!(text.contains("operator@127.0.0.1:"), "the threshold change names its sender: {text}");
    // The session's index lists them, for the replay's event log.
    let actions = theirs["index_actions"].as_array().unwrap();
    let said: Vec<String> =
        actions.iter().map(|a| format!("{} {}", a["action"]["command"], a["action"]["by"])).collect();
    assert!(
        said.len() == 2
            && said[0].starts_with("\"estop\" \"observer@")
            && said[1].starts_with("\"resume\" \"operator@"),
        "{said:?}"
    );
}

/// The `/tandem/config` message a session file opens with.
fn first_config(file: &Path) -> Value {
    let bytes = std::fs::read(file).unwrap();
    let (messages, damage) = tandem_shared::session::file::messages_in(&bytes);
    assert!(damage.is_none(), "{damage:?}");
    let config = messages.iter().find(|m| m.channel.topic == "/tandem/config").expect("a config");
    serde_json::from_slice(&config.data).unwrap()
}

/// The `.mcap` files in `dir`, by name.
fn session_files(dir: &Path) -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "mcap"))
        .collect();
    files.sort();
    files
}

#[tokio::test]
async fn a_session_that_rolls_over_is_parts_each_complete_and_a_later_one_replays_from_the_start() {
    // A minute of the workcell at ten times real time, a part every 15 s.
    let mut server = Server::start_with(&["--session-part-s", "15"]);
    let mut operator = server.speed_up(10.0).await;
    // A threshold change in the first part, which the later ones begin with.
    tokio::time::sleep(Duration::from_millis(800)).await;
    let reply = operator.command(json!({"type": "set_thresholds", "id": 3, "thresholds": {"align_enter": 0.75}})).await;
    assert_eq!(reply["ok"], true, "{reply}");
    tokio::time::sleep(Duration::from_millis(5200)).await;
    // The session list names each file's part (the last one is being recorded).
    let (status, listed) = server.http("GET", "/api/sessions", &[], "").await;
    assert_eq!(status, 200, "{listed}");
    let listed: Vec<Value> = serde_json::from_str(&listed).unwrap();
    server.signal("INT");
    server.wait_for_exit(Duration::from_secs(15));

    let mut files = session_files(&server.sessions);
    // `session-1797…-part10` sorts before `-part2`: order by the part's number.
    let infos: Vec<Value> = files.iter().map(|f| show(f)).collect();
    let mut by_number: Vec<(u64, PathBuf, Value)> = files
        .drain(..)
        .zip(infos)
        .map(|(f, i)| (i["part"]["number"].as_u64().unwrap_or_else(|| panic!("a part: {i}")), f, i))
        .collect();
    by_number.sort_by_key(|(n, _, _)| *n);
    let numbers: Vec<u64> = by_number.iter().map(|(n, _, _)| *n).collect();
    assert!(numbers.len() >= 3 && numbers == (1..=numbers.len() as u64).collect::<Vec<_>>(), "{numbers:?}");
    assert!(listed.len() >= numbers.len() - 1 && listed.iter().all(|s| s["part"]["number"].is_u64()), "{listed:?}");
    let session = by_number[0].1.file_stem().unwrap().to_str().unwrap().to_owned();
    let mut decisions = 0;
    let mut last_log_ns = 0;
    for (n, file, info) in &by_number {
        // Each part complete, named for its session, on the session's clock.
        let part = &info["part"];
        assert_eq!(info["complete"], true, "{info}");
        assert_eq!(part["session"], session.as_str());
        if *n > 1 {
            assert_eq!(file.file_stem().unwrap().to_str().unwrap(), format!("{session}-part{n}"));
            assert_eq!(part["previous"], by_number[*n as usize - 2].1.file_stem().unwrap().to_str().unwrap());
            let from_s = part["from_s"].as_f64().unwrap();
            assert!((from_s - 15.0 * (*n - 1) as f64).abs() < 0.05 * *n as f64, "part {n} from {from_s} s");
        }
        assert!(info["duration_s"].as_f64().unwrap() <= 15.1, "{info}");
        // Every message valid, every log time after the part before's.
        let theirs = python_reader("read_session.py", file);
        assert_eq!(theirs["invalid"], json!({}), "part {n}");
        let (first, last) =
            (theirs["log_times"]["first"].as_u64().unwrap(), theirs["log_times"]["last"].as_u64().unwrap());
        assert_eq!(theirs["log_times"]["config"].as_u64(), Some(first), "each part opens with the config");
        assert!(first >= last_log_ns, "part {n} starts at {first} ns, before {last_log_ns}");
        last_log_ns = last;
        decisions += info["indexed_decisions"].as_u64().unwrap();
        let config = first_config(file);
        let changed = theirs["thresholds"].as_array().unwrap().len();
        assert_eq!(
            (*n, changed, config["thresholds"]["align_enter"].as_f64()),
            (*n, usize::from(*n == 1), Some(if *n == 1 { 0.8 } else { 0.75 })),
            "part {n}"
        );
        // A part re-runs from the session's start: every decision through it.
        let (events, differences, summary) = replay(file, &[]);
        assert_eq!(summary["recorded_events"], decisions, "part {n}: {summary}");
        assert_eq!(events.len() as u64, decisions, "part {n}: {summary}");
        assert!(differences.is_empty(), "part {n}: {differences:?}");
    }
    assert!(decisions >= 5, "a minute of work decides things: {decisions}");
    let last = &by_number.last().unwrap().1;

    // The what-if goes through every part: longer dwells change decisions.
    let stricter = server.sessions.join("stricter.toml");
    std::fs::write(&stricter, "align_dwell_s = 4.0\ncoop_dwell_s = 3.0\n").unwrap();
    let (_, differences, summary) = replay(last, &["--thresholds", stricter.to_str().unwrap()]);
    assert!(!differences.is_empty(), "{summary}");

    // A part cut short (a crash in its hour) keeps its place: its config
    // says where it lies, which the scan of it and its repair carry.
    let cut = tempfile::tempdir().unwrap();
    for (_, file, _) in &by_number[..2] {
        std::fs::copy(file, cut.path().join(file.file_name().unwrap())).unwrap();
    }
    let third = &by_number[2].1;
    let bytes = std::fs::read(third).unwrap();
    let damaged = cut.path().join(third.file_name().unwrap());
    std::fs::write(&damaged, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let info = show(&damaged);
    assert_eq!((&info["complete"], &info["part"]["number"]), (&json!(false), &json!(3)), "{info}");
    let repaired = cut.path().join("repaired.mcap");
    let out = tandem(&[&"sessions", &"repair", &damaged, &"--out", &repaired]);
    assert_eq!(out.code, 0, "{}", out.stderr);
    let info = show(&repaired);
    assert_eq!(info["part"], by_number[2].2["part"], "{info}");
    let before: u64 = by_number[..2].iter().map(|(_, _, i)| i["indexed_decisions"].as_u64().unwrap()).sum();
    let (events, differences, summary) = replay(&repaired, &[]);
    assert_eq!(summary["recorded_events"], before + info["indexed_decisions"].as_u64().unwrap(), "{summary}");
    assert!(events.len() as u64 >= before, "{summary}");
    // Only where the cut fell may a decision lack the calls behind it (the
    // calls of a second follow that second's chunk).
    let end_s = info["part"]["from_s"].as_f64().unwrap() + info["duration_s"].as_f64().unwrap();
    for d in &differences {
        let at = d["recorded_s"].as_f64().or(d["rerun_s"].as_f64()).unwrap();
        assert!(d["change"] == "lost" && at > end_s - 1.5, "{d} in a part cut at {end_s} s");
    }

    // Without the parts before it, a part says which one it needs.
    let alone = tempfile::tempdir().unwrap();
    let copy = alone.path().join(last.file_name().unwrap());
    std::fs::copy(last, &copy).unwrap();
    let out = tandem(&[&"replay", &copy]);
    assert_eq!(out.code, 1, "{}", out.stdout);
    let previous = by_number[by_number.len() - 2].1.file_name().unwrap().to_str().unwrap().to_owned();
    assert!(out.stderr.contains("its flow goes on from part") && out.stderr.contains(&previous), "{}", out.stderr);
}

/// The system and the trials, over the websocket as the UI sends them:
/// each refusal says why and records nothing; what is done is told to
/// every client, recorded, and read back by an independent reader.
#[tokio::test]
async fn the_system_and_the_trials_are_refused_with_reasons_or_recorded() {
    let scratch = support::Scratch::new();
    let dir = scratch.path().to_str().unwrap().to_owned();
    let mut server = Server::start_with(&["--sessions", &dir, "--system", "hit-it"]);
    let mut observer = server.connect().await;
    let hello = observer.next_of("hello").await;
    assert_eq!(hello["system"], "hit-it", "{}", hello["system"]);
    let task =
        hello["workcell"]["regions"].as_array().unwrap().iter().find(|r| r["kind"] != "prep").unwrap()["name"].clone();
    let mut operator = server.connect().await;
    operator.next_of("hello").await;
    operator.command(json!({"type": "auth", "id": 1, "token": server.token})).await;
    let refused = |reply: &Value, code: &str, words: &str| {
        assert_eq!(reply["ok"], false, "{reply}");
        assert_eq!(reply["error"]["code"], code, "{reply}");
        assert!(reply["error"]["message"].as_str().unwrap().contains(words), "{reply}");
    };
    let reply = operator.command(json!({"type": "set_system", "id": 2, "system": "cooperation"})).await;
    refused(&reply, "unavailable", "held");
    let reply = operator.command(json!({"type": "set_system", "id": 3, "system": "hit-itv"})).await;
    assert_eq!(
        (reply["error"]["code"].clone(), reply["error"]["field"].clone()),
        (json!("bad_field"), json!("system")),
        "{reply}"
    );
    refused(
        &operator.command(json!({"type": "trial_end", "id": 4, "outcome": "completed"})).await,
        "unavailable",
        "no trial is open",
    );
    refused(&operator.command(json!({"type": "mark_failure", "id": 5})).await, "unavailable", "no trial is open");
    assert_eq!(operator.command(json!({"type": "estop", "id": 6})).await["ok"], true);
    assert_eq!(operator.command(json!({"type": "set_system", "id": 7, "system": "cooperation"})).await["ok"], true);
    loop {
        let frame = observer.next_of("state").await;
        if frame["system"] == "cooperation" {
            assert_eq!(frame["posteriors"], json!({}), "the Cooperation baseline tracks nothing");
            break;
        }
    }
    let participant = json!({"type": "set_study", "id": 20, "study": {"participant": "P01"}});
    assert_eq!(operator.command(participant).await["ok"], true);
    assert_eq!(operator.command(json!({"type": "trial_start", "id": 8})).await["ok"], true);
    let start = observer.next_of("trial").await;
    assert_eq!(start["mark"], "start", "{start}");
    assert!(start["by"].as_str().unwrap().starts_with("operator@127.0.0.1:"), "{start}");
    refused(
        &operator.command(json!({"type": "set_system", "id": 9, "system": "hit-itvt"})).await,
        "unavailable",
        "trial",
    );
    refused(&operator.command(json!({"type": "trial_start", "id": 10})).await, "unavailable", "open");
    refused(&operator.command(json!({"type": "reset_trial", "id": 11})).await, "unavailable", "invalid");
    let reply = operator.command(json!({"type": "mark_failure", "id": 12, "part": "nowhere"})).await;
    assert_eq!(
        (reply["error"]["field"].clone(), reply["error"]["code"].clone()),
        (json!("part"), json!("bad_field")),
        "{reply}"
    );
    assert_eq!(operator.command(json!({"type": "mark_failure", "id": 13, "part": task})).await["ok"], true);
    assert_eq!(observer.next_of("trial").await["part"], task);
    let reply = operator.command(json!({"type": "trial_end", "id": 14, "outcome": "invalid"})).await;
    assert_eq!(reply["error"]["field"], "reason", "an invalid trial says why: {reply}");
    let end = json!({"type": "trial_end", "id": 15, "outcome": "invalid", "reason": "the sensor fell off"});
    assert_eq!(operator.command(end).await["ok"], true);
    let ended = observer.next_of("trial").await;
    assert_eq!((ended["outcome"].clone(), ended["reason"].clone()), (json!("invalid"), json!("the sensor fell off")));
    tokio::time::sleep(Duration::from_millis(1200)).await;
    server.signal("INT");
    server.wait_for_exit(Duration::from_secs(15));
    drop(server);

    let theirs = independent_reader(&session_file(scratch.path()));
    assert_eq!(theirs["invalid"], json!({}), "every message fits its schema: {}", theirs["invalid"]);
    let marks: Vec<&str> = theirs["trials"].as_array().unwrap().iter().map(|m| m["mark"].as_str().unwrap()).collect();
    assert_eq!(marks, ["start", "failure", "end"], "only what was done: {}", theirs["trials"]);
    let indexed: Vec<&str> =
        theirs["index_trials"].as_array().unwrap().iter().map(|m| m["mark"]["mark"].as_str().unwrap()).collect();
    assert_eq!(indexed, marks);
    assert_eq!(theirs["config_system"], "hit-it");
    assert_eq!(theirs["frame_systems"], json!(["hit-it", "cooperation"]));
    let switch = theirs["index_actions"].as_array().unwrap().iter().find(|a| a["action"]["command"] == "set_system");
    assert_eq!(switch.expect("the switch is in the audit")["action"]["detail"], "cooperation");

    // Where a study of these sessions stands: P01's one trial (invalid, so
    // it counts as done) was under Cooperation, which the switch set.
    let plan = |dir: &Path, systems: &str| {
        support::new_study(dir, NewStudy { id: "dry-run", participants: 2, trials: 1, systems, order: "fixed" });
    };
    plan(scratch.path(), "cooperation,hit-it");
    let status = tandem(&[&"study", &"status", &scratch.path()]);
    assert_eq!(status.code, 0, "{}", status.stderr);
    assert!(status.stdout.starts_with("study dry-run: 1 of 4 trials ended\n"), "{}", status.stdout);
    assert!(status.stdout.contains("next: P01 · 2nd of 2 systems: HIT-IT · trial 1 of 1\n"), "{}", status.stdout);
    assert!(!status.stdout.contains("deviation") && !status.stdout.contains("skipped"), "{}", status.stdout);
    // The same session against a plan that had HIT-IT first: out of order.
    let other = support::Scratch::new();
    std::fs::copy(session_file(scratch.path()), other.path().join("session.mcap")).unwrap();
    plan(other.path(), "hit-it,cooperation");
    let status = tandem(&[&"study", &"status", &other.path()]);
    assert_eq!(status.code, 0, "{}", status.stderr);
    for line in [
        "next: P01 · 1st of 2 systems: HIT-IT · trial 1 of 1\n",
        "deviation: P01 did Cooperation out of order: the plan had HIT-IT next (session session, trial at ",
        "skipped: 1 trials of P01's HIT-IT block, when it moved on\n",
    ] {
        assert!(status.stdout.contains(line), "{line}: {}", status.stdout);
    }
}

/// A study run through its plan by `tandem serve --study`, as the UI
/// drives it: the plan sets each trial's system and study, every client
/// sees where it stands, a refusal says why, a restart reads the trials
/// back from the recordings, and `tandem study status` reads the same
/// trials (two participants in one session among them).
#[tokio::test]
async fn a_study_runs_through_its_plan_and_its_recordings_say_the_same() {
    let scratch = support::Scratch::new();
    let dir = scratch.path().to_str().unwrap().to_owned();
    let plan =
        NewStudy { id: "dry-run", participants: 2, trials: 1, systems: "cooperation,hit-it", order: "balanced-latin" };
    support::new_study(scratch.path(), plan);
    // A damaged plan stops the server before it starts, naming the field.
    let plan_file = scratch.path().join("study.toml");
    let plan = std::fs::read_to_string(&plan_file).unwrap();
    std::fs::write(&plan_file, plan.replacen("system = \"hit-it\"", "system = \"hit-itv\"", 1)).unwrap();
    let refused = tandem(&[&"serve", &"--bind", &"127.0.0.1:0", &"--study", &dir]);
    assert_eq!(refused.code, 1, "{}", refused.stderr);
    assert!(refused.stderr.contains("study.toml:") && refused.stderr.contains("].system: "), "{}", refused.stderr);
    assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1, "nothing recorded");
    std::fs::write(&plan_file, &plan).unwrap();

    let mut server = Server::start_with(&["--study", &dir]);
    let mut observer = server.connect().await;
    let hello = observer.next_of("hello").await;
    assert_eq!(hello["system"], "cooperation", "the plan's first system: {}", hello["system"]);
    let progress = &hello["study_progress"];
    assert_eq!((progress["ended"].clone(), progress["planned"].clone()), (json!(0), json!(4)), "{progress}");
    assert_eq!(progress["next"]["label"], "P01 · 1st of 2 systems: Cooperation · trial 1 of 1");
    let reply = observer.command(json!({"type": "study_next", "id": 1})).await;
    assert_eq!(reply["error"]["code"], "forbidden", "{reply}");
    let mut operator = server.connect().await;
    operator.next_of("hello").await;
    operator.command(json!({"type": "auth", "id": 1, "token": server.token})).await;
    let refused = |reply: &Value, words: &str| {
        assert_eq!(
            (reply["ok"].clone(), reply["error"]["code"].clone()),
            (json!(false), json!("unavailable")),
            "{reply}"
        );
        assert!(reply["error"]["message"].as_str().unwrap().contains(words), "{words}: {reply}");
    };
    // P01's first trial: the system is already the plan's.
    assert_eq!(operator.command(json!({"type": "study_next", "id": 2})).await["ok"], true);
    let study = observer.next_of("study").await;
    assert_eq!(study["study"], json!({"participant": "P01", "condition": "cooperation", "trial": 1}), "{study}");
    assert_eq!(observer.next_of("trial").await["mark"], "start");
    let now = observer.next_of("study_progress").await;
    assert_eq!((now["ended"].clone(), now["next"]["participant"].clone()), (json!(0), json!("P01")), "{now}");
    refused(&operator.command(json!({"type": "study_next", "id": 3})).await, "a trial is open");
    let end = json!({"type": "trial_end", "id": 4, "outcome": "completed"});
    assert_eq!(operator.command(end).await["ok"], true);
    let after = observer.next_of("study_progress").await;
    assert_eq!(after["ended"], 1, "{after}");
    assert_eq!(after["next"]["label"], "P01 · 2nd of 2 systems: HIT-IT · trial 1 of 1");
    // The next trial needs another system: only with the robot held.
    let reply = operator.command(json!({"type": "study_next", "id": 5})).await;
    refused(&reply, "the plan's next trial is P01 · 2nd of 2 systems: HIT-IT");
    refused(&reply, "held");
    assert_eq!(operator.command(json!({"type": "estop", "id": 6})).await["ok"], true);
    assert_eq!(operator.command(json!({"type": "study_next", "id": 7})).await["ok"], true);
    assert_eq!(observer.next_of("study").await["study"]["condition"], "hit-it");
    assert_eq!(observer.next_of("study_progress").await["ended"], 1, "the start's");
    let end = json!({"type": "trial_end", "id": 8, "outcome": "invalid", "reason": "the sensor fell off"});
    assert_eq!(operator.command(end).await["ok"], true);
    let after = observer.next_of("study_progress").await;
    assert_eq!(
        (after["ended"].clone(), after["next"]["label"].clone()),
        (json!(2), json!("P02 · 1st of 2 systems: HIT-IT · trial 1 of 1"))
    );
    tokio::time::sleep(Duration::from_millis(300)).await;
    server.signal("INT");
    server.wait_for_exit(Duration::from_secs(15));
    drop(server);

    // A restart reads the two trials back, and starts with the plan's next system.
    let mut server = Server::start_with(&["--study", &dir]);
    let mut observer = server.connect().await;
    let hello = observer.next_of("hello").await;
    assert_eq!((hello["system"].clone(), hello["study_progress"]["ended"].clone()), (json!("hit-it"), json!(2)));
    assert_eq!(hello["study_progress"]["next"]["participant"], "P02");
    // The operator's replies skip what comes between them: the observer
    // reads the progress.
    let mut operator = server.connect().await;
    operator.next_of("hello").await;
    operator.command(json!({"type": "auth", "id": 1, "token": server.token})).await;
    assert_eq!(operator.command(json!({"type": "study_next", "id": 2})).await["ok"], true);
    let end = json!({"type": "trial_end", "id": 3, "outcome": "completed"});
    assert_eq!(operator.command(end).await["ok"], true);
    // P01 again under HIT-IT, by hand: a repeat, which the plan says is one.
    let again = json!({"type": "set_study", "id": 4, "study": {"participant": "P01", "condition": "hit-it"}});
    assert_eq!(operator.command(again).await["ok"], true);
    assert_eq!(operator.command(json!({"type": "trial_start", "id": 5})).await["ok"], true);
    assert_eq!(operator.command(json!({"type": "trial_end", "id": 6, "outcome": "completed"})).await["ok"], true);
    let after = loop {
        let progress = observer.next_of("study_progress").await;
        if progress["deviations"] != json!([]) {
            break progress;
        }
    };
    assert_eq!(after["ended"], 3, "a repeat fills nothing: {after}");
    assert_eq!(after["deviations"], json!(["P01's HIT-IT block already had its trials: done again"]));
    assert_eq!(after["next"]["label"], "P02 · 2nd of 2 systems: Cooperation · trial 1 of 1");
    tokio::time::sleep(Duration::from_millis(300)).await;
    server.signal("INT");
    server.wait_for_exit(Duration::from_secs(15));
    drop(server);

    let status = tandem(&[&"study", &"status", &dir]);
    assert_eq!(status.code, 0, "{}", status.stderr);
    for line in [
        "study dry-run: 3 of 4 trials ended\n",
        "next: P02 · 2nd of 2 systems: Cooperation · trial 1 of 1\n",
        "deviation: P01's HIT-IT block already had its trials: done again (session ",
    ] {
        assert!(status.stdout.contains(line), "{line}: {}", status.stdout);
    }
    assert!(!status.stdout.contains("left out"), "{}", status.stdout);
}

/// A study set and notes made while recording, told to every client,
/// recorded in the file, listed after a restart, and corrected after the
/// fact in a sidecar that leaves the recording untouched.
#[tokio::test]
async fn the_study_and_notes_are_told_recorded_listed_after_a_restart_and_corrected_after_the_fact() {
    let scratch = support::Scratch::new();
    let dir = scratch.path().to_str().unwrap().to_owned();
    let mut server = Server::start_with(&["--sessions", &dir]);
    let mut observer = server.connect().await;
    observer.next_of("hello").await;
    let study = json!({"participant": " P07 ", "condition": "hit_itvt", "trial": 3});
    for (id, command) in [
        (1, json!({"type": "set_study", "id": 1, "study": study})),
        (2, json!({"type": "note", "id": 2, "text": "part dropped"})),
    ] {
        let reply = observer.command(command).await;
        assert_eq!((reply["id"].clone(), reply["error"]["code"].clone()), (json!(id), json!("forbidden")));
    }
    let mut operator = server.connect().await;
    operator.next_of("hello").await;
    operator.command(json!({"type": "auth", "id": 1, "token": server.token})).await;
    let reply = operator.command(json!({"type": "set_study", "id": 2, "study": study})).await;
    assert_eq!(reply["ok"], true, "{reply}");
    let told = observer.next_of("study").await;
    assert_eq!(told["study"], json!({"participant": "P07", "condition": "hit_itvt", "trial": 3}), "trimmed: {told}");
    assert!(told["changed_by"].as_str().unwrap().starts_with("operator@127.0.0.1:"), "{told}");
    // Bad ones are refused with the field named.
    let reply = operator.command(json!({"type": "note", "id": 3, "text": "  "})).await;
    assert_eq!((reply["error"]["code"].clone(), reply["error"]["field"].clone()), (json!("bad_field"), json!("text")));
    let reply = operator.command(json!({"type": "set_study", "id": 4, "study": {"trial": 0}})).await;
    assert_eq!(reply["error"]["field"], "trial", "{reply}");
    // A note about a moment a second back keeps that moment.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let now = sim_time(&server).await;
    let at = now - 1.0;
    let reply = operator.command(json!({"type": "note", "id": 5, "text": "participant paused", "t": at})).await;
    assert_eq!(reply["ok"], true, "{reply}");
    let note = observer.next_of("note").await;
    assert_eq!((note["text"].clone(), note["t"].as_f64()), (json!("participant paused"), Some(at)), "{note}");
    let reply = operator.command(json!({"type": "note", "id": 6, "text": "part dropped"})).await;
    assert_eq!(reply["ok"], true);
    assert!(observer.next_of("note").await["t"].as_f64().unwrap() >= now, "no t: the newest frame's");
    // A client that connects later is told the study in its hello.
    let mut late = server.connect().await;
    assert_eq!(late.next_of("hello").await["study"]["study"]["participant"], "P07");
    let (_, list) = server.http("GET", "/api/sessions", &[], "").await;
    let list: Value = serde_json::from_str(&list).unwrap();
    assert_eq!(list[0]["study"]["participant"], "P07", "the session being recorded: {list}");
    tokio::time::sleep(Duration::from_millis(1200)).await;
    server.signal("INT");
    server.wait_for_exit(Duration::from_secs(15));
    drop(server);

    let file = session_file(scratch.path());
    let id = file.file_stem().unwrap().to_str().unwrap().to_owned();
    let theirs = independent_reader(&file);
    assert_eq!(
        (theirs["counts"]["/tandem/study"].clone(), theirs["counts"]["/tandem/notes"].clone()),
        (json!(1), json!(2))
    );
    assert_eq!(theirs["invalid"], json!({}), "every message fits its schema: {}", theirs["invalid"]);
    assert_eq!(theirs["metadata"]["study"], json!({"participant": "P07", "condition": "hit_itvt", "trial": "3"}));
    assert_eq!(theirs["index_study"]["participant"], "P07");
    let notes = theirs["index_notes"].as_array().unwrap();
    let texts: Vec<&str> = notes.iter().map(|n| n["note"]["text"].as_str().unwrap()).collect();
    assert_eq!(texts, ["participant paused", "part dropped"], "in session-time order");
    assert!((notes[0]["session_s"].as_f64().unwrap() - at).abs() < 1e-6, "at its moment: {notes:?}");
    let recorded = std::fs::read(&file).unwrap();

    // After a restart the old session lists its study; it is corrected
    // after the fact by an operator only, and the recording is untouched.
    let server = Server::start_with(&["--sessions", &dir]);
    let (_, list) = server.http("GET", "/api/sessions", &[], "").await;
    let list: Vec<Value> = serde_json::from_str(&list).unwrap();
    let old = list.iter().find(|s| s["id"] == id.as_str()).expect("listed");
    assert_eq!(old["study"], json!({"participant": "P07", "condition": "hit_itvt", "trial": 3}), "{old}");
    let path = format!("/api/sessions/{id}/study");
    let correction = r#"{"participant": "P08", "condition": "baseline", "trial": 3}"#;
    assert_eq!(server.http("PUT", &path, &[], correction).await.0, 403);
    let bearer = format!("Bearer {}", server.token);
    let (status, body) = server.http("PUT", &path, &[("Authorization", &bearer)], correction).await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(serde_json::from_str::<Value>(&body).unwrap()["study"]["participant"], "P08");
    let (status, body) = server.http("PUT", &path, &[("Authorization", &bearer)], r#"{"trial": -1}"#).await;
    assert_eq!(status, 400, "{body}");
    let (_, shown) = server.http("GET", &format!("/api/sessions/{id}"), &[], "").await;
    assert_eq!(serde_json::from_str::<Value>(&shown).unwrap()["study"]["condition"], "baseline");
    // Over the websocket too, naming the session; an unknown one is not found.
    let mut operator = server.connect().await;
    operator.next_of("hello").await;
    operator.command(json!({"type": "auth", "id": 1, "token": server.token})).await;
    let fix = json!({"type": "set_study", "id": 2, "session": id, "study": {"participant": "P09"}});
    assert_eq!(operator.command(fix).await["ok"], true);
    let missing = json!({"type": "set_study", "id": 3, "session": "no-such", "study": {}});
    assert_eq!(operator.command(missing).await["error"]["code"], "not_found");
    let sidecar: Value = serde_json::from_slice(&std::fs::read(file.with_extension("study.json")).unwrap()).unwrap();
    let edits: Vec<&str> =
        sidecar["edits"].as_array().unwrap().iter().map(|e| e["study"]["participant"].as_str().unwrap()).collect();
    assert_eq!(edits, ["P08", "P09"], "every correction kept: {sidecar}");
    assert_eq!(std::fs::read(&file).unwrap(), recorded, "the recording is never rewritten");
    // Deleting the session takes its corrections with it.
    let (status, _) = server.http("DELETE", &format!("/api/sessions/{id}"), &[("Authorization", &bearer)], "").await;
    assert_eq!(status, 204);
    assert!(!file.exists() && !file.with_extension("study.json").exists());
}

/// `tandem study report` on a study run partly live (one trial, ended
/// invalid) and the rest simulated, through `tandem serve --study`: an
/// independent reader (`tests/peers/study_report_check.py`: Python's
/// `mcap`, its own kinematics) recomputes every trial's figures from the
/// recordings and finds the report's CSV (read by pandas) and Table I the
/// same, the invalid trial listed and out of every figure, and every paired
/// t, Wilcoxon and mixed model the same as scipy's and lmerTest's.
#[tokio::test]
async fn a_studys_report_equals_its_recordings_recomputed_and_its_statistics_the_oracles() {
    let scratch = support::Scratch::new();
    let dir = scratch.path().join("report");
    // The issue's study: 4 participants, the 4 systems, 2 trials each, a
    // balanced Latin square.
    let systems = "coexistence,cooperation,hit-it,hit-itvt";
    support::new_study(&dir, NewStudy { id: "report", participants: 4, trials: 2, systems, order: "balanced-latin" });
    // A questionnaire added to the plan by hand, with a reverse-coded item.
    let plan = std::fs::read_to_string(dir.join("study.toml")).unwrap() + questionnaires::EXTRA;
    std::fs::write(dir.join("study.toml"), plan).unwrap();
    let mut server = Server::start_with(&["--study", dir.to_str().unwrap()]);
    let mut operator = server.connect().await;
    operator.next_of("hello").await;
    operator.command(json!({"type": "auth", "id": 1, "token": server.token})).await;
    assert_eq!(operator.command(json!({"type": "study_next", "id": 2})).await["ok"], true);
    tokio::time::sleep(Duration::from_millis(500)).await;
    let reason = "the participant was called away";
    let end = json!({"type": "trial_end", "id": 3, "outcome": "invalid", "reason": reason});
    assert_eq!(operator.command(end).await["ok"], true);
    // The Study page's tables, to the operator: made again once the
    // trial's part of the session is a finished file.
    let tables = loop {
        let tables = operator.next_of("study_tables").await;
        if tables["trials"] == 1 {
            break tables;
        }
    };
    assert_eq!(tables["valid"], 0, "{tables}");
    let exclusions = tables["tables"].as_array().unwrap().iter().find(|t| t["title"] == "Exclusions").unwrap();
    let cells: Vec<&str> =
        exclusions["rows"][0]["cells"].as_array().unwrap().iter().map(|c| c.as_str().unwrap()).collect();
    let live_exclusion = format!("| {} |", cells.join(" | "));
    assert!(live_exclusion.starts_with("| P01 | Coexistence | 1 | session-"), "{live_exclusion}");
    assert!(live_exclusion.ends_with(&format!("| {reason} |")), "{live_exclusion}");
    let trial = &tables["trial_list"]["rows"][0]["trial"];
    assert!(dir.join(format!("{}.mcap", trial["file"].as_str().unwrap())).is_file(), "{trial}");
    let participants = ["P01", "P02", "P03", "P04"];
    let mut observer = server.connect().await;
    observer.next_of("hello").await;
    let entries = questionnaires::answer_all(&server, &participants, &systems.split(',').collect::<Vec<_>>()).await;
    // The links' and the correction's notices reach observers without the
    // participant, and the tables do not reach them at all.
    let mut told = Vec::new();
    let until = std::time::Instant::now() + Duration::from_secs(1);
    while std::time::Instant::now() < until {
        let message = observer.next().await;
        assert_ne!(message["type"], "study_tables", "an observer is sent no tables");
        if message["type"] == "notice" && message["code"] == "action" {
            told.push(message["message"].as_str().unwrap().to_owned());
        }
    }
    // The answers are in the operator's tables: Table III has scores.
    let scored =
        |tables: &Value| {
            tables["tables"].as_array().unwrap().iter().any(|t| {
                t["title"].as_str().unwrap().starts_with("Table III") && t["rows"].to_string().contains("(n = 4)")
            })
        };
    while !scored(&operator.next_of("study_tables").await) {}
    assert!(told.iter().any(|m| m.contains("questionnaire_link post after hit-it")), "{told:?}");
    assert!(told.iter().any(|m| m.contains("correct_answer post trust after hit-it")), "{told:?}");
    assert!(!told.iter().any(|m| participants.iter().any(|p| m.contains(p))), "{told:?}");
    let answers_file = std::fs::read_to_string(dir.join("answers.jsonl")).unwrap();
    assert_eq!(answers_file.lines().count(), entries, "every answer and the correction, appended");
    tokio::time::sleep(Duration::from_millis(300)).await;
    server.signal("INT");
    server.wait_for_exit(Duration::from_secs(15));
    drop(server);
    let simulated = tandem(&[&"study", &"simulate", &dir, &"--seed", &"4"]);
    assert_eq!(simulated.code, 0, "{}", simulated.stderr);

    let csv_dir = scratch.path().join("tables");
    let csv = tandem(&[&"study", &"report", &dir, &"--format", &"csv", &"--out", &csv_dir]);
    assert_eq!(csv.code, 0, "{}", csv.stderr);
    for file in ["trials.csv", "participants.csv", "answers.csv", "datapackage.json"] {
        assert!(csv.stdout.contains(file), "{file}: {}", csv.stdout);
    }
    let package: Value =
        serde_json::from_str(&std::fs::read_to_string(csv_dir.join("datapackage.json")).unwrap()).unwrap();
    assert_eq!(package["resources"][0]["schema"]["missingValues"], json!(["NA"]));
    for (i, table) in ["trials", "participants", "answers"].into_iter().enumerate() {
        let resource = &package["resources"][i];
        let header =
            std::fs::read_to_string(csv_dir.join(format!("{table}.csv"))).unwrap().lines().next().unwrap().to_owned();
        let fields = resource["schema"]["fields"].as_array().unwrap();
        let names: Vec<&str> = fields.iter().map(|f| f["name"].as_str().unwrap()).collect();
        assert_eq!((resource["name"].as_str(), names.join(",")), (Some(table), header), "{table}: every column");
    }
    let parquet_dir = scratch.path().join("parquet");
    let parquet = tandem(&[&"study", &"report", &dir, &"--format", &"parquet", &"--out", &parquet_dir]);
    assert_eq!(parquet.code, 0, "{}", parquet.stderr);
    for file in ["trials.parquet", "participants.parquet", "answers.parquet", "datapackage.json"] {
        assert!(parquet.stdout.contains(file), "{file}: {}", parquet.stdout);
    }
    let json_report = tandem(&[&"study", &"report", &dir, &"--format", &"json"]);
    assert_eq!(json_report.code, 0, "{}", json_report.stderr);
    let report_path = scratch.path().join("report.json");
    std::fs::write(&report_path, &json_report.stdout).unwrap();
    let markdown = tandem(&[&"study", &"report", &dir]);
    assert_eq!(markdown.code, 0, "{}", markdown.stderr);
    assert!(markdown.stdout.contains(&live_exclusion), "the live tables' row: {}", markdown.stdout);
    assert!(markdown.stdout.contains(reason), "{}", markdown.stdout);
    assert!(markdown.stdout.contains("32 trials recorded, 31 valid, 1 excluded."), "{}", markdown.stdout);
    assert!(markdown.stdout.contains("## Table III: After working with this system (post)"), "{}", markdown.stdout);
    assert!(markdown.stdout.contains("## Presurvey (presurvey)"), "{}", markdown.stdout);
    assert!(!markdown.stdout.contains("paper (n = "), "the paper's figures only with --paper");
    let beside = tandem(&[&"study", &"report", &dir, &"--paper"]);
    assert_eq!(beside.code, 0, "{}", beside.stderr);
    for cell in [
        "| Coexistence (n = 7) | paper (n = 60) | Cooperation (n = 8) | paper (n = 60) |",
        "| 64.47 ± 11.73 |",
        " paper (n = 21) |",
        "| Cooperation | paper (n = 10) |",
        "| 3.90 ± 0.30 |",
    ] {
        assert!(beside.stdout.contains(cell), "{cell}: {}", beside.stdout);
    }

    let oracle = repo().join("tests/peers/lmm_oracle.R");
    let check = python_reader_with("study_report_check.py", &dir, &[&csv_dir, &report_path, &oracle, &parquet_dir]);
    assert_eq!(check["failures"], json!([]), "{check}");
    assert_eq!((check["trials"].clone(), check["valid"].clone()), (json!(32), json!(31)), "{check}");
    assert!(check["checked"].as_u64().unwrap() > 300, "{check}");
    assert_eq!(check["answers"], json!(entries - 1), "one row per item answered: {check}");
    assert!(check["answer_checks"].as_u64().unwrap() > 200, "{check}");
    assert_eq!(check["parquet_tables"], json!(3), "{check}");

    // A damaged answers file: the report refuses it by its line, and the
    // file is left as it was.
    let damaged = answers_file + "{\"participant\": \"P01\", \"val\n";
    std::fs::write(dir.join("answers.jsonl"), &damaged).unwrap();
    let refused = tandem(&[&"study", &"report", &dir]);
    let line = format!("answers.jsonl:{}: an answer does not read", entries + 1);
    assert!(refused.code == 1 && refused.stderr.contains(&line), "{}", refused.stderr);
    assert_eq!(std::fs::read_to_string(dir.join("answers.jsonl")).unwrap(), damaged);
}
