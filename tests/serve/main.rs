//! `tandem serve` end to end: the real server process, a real websocket
//! client (tokio-tungstenite) and plain HTTP, all on loopback.

mod hostile;
#[path = "../support/mod.rs"]
mod support;

use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::{Value, json};
use support::server::Server;
use tokio_tungstenite::tungstenite::Message;

#[tokio::test]
async fn hello_comes_first_then_at_least_29_states_a_second() {
    let server = Server::start();
    let mut client = server.connect().await;
    let hello = client.next().await;
    assert_eq!(hello["type"], "hello");
    assert_eq!(hello["protocol"], 1);
    assert_eq!(hello["role"], "observer");
    assert_eq!(hello["workcell"]["regions"].as_array().unwrap().len(), 5);
    assert_eq!(hello["trees"]["vt"]["name"], "vt");
    client.next_of("state").await;
    let start = Instant::now();
    let mut states = 0;
    while start.elapsed() < Duration::from_secs(5) {
        if client.next().await["type"] == "state" {
            states += 1;
        }
    }
    let rate = states as f64 / start.elapsed().as_secs_f64();
    eprintln!("state frames: {rate:.2} per second");
    assert!(rate >= 29.0, "{rate:.2} state frames per second");
}

#[tokio::test]
async fn an_observer_is_refused_and_the_operator_changes_thresholds() {
    let server = Server::start();
    let mut observer = server.connect().await;
    observer.next_of("hello").await;
    let reply =
        observer.command(json!({"type": "set_thresholds", "id": 1, "thresholds": {"align_dwell_s": 2.7}})).await;
    assert_eq!((reply["ok"].clone(), reply["error"]["code"].clone()), (json!(false), json!("forbidden")));
    assert_eq!(reply["id"], 1);

    let mut operator = server.connect().await;
    operator.next_of("hello").await;
    let reply = operator.command(json!({"type": "auth", "id": 2, "token": "wrong-token"})).await;
    assert_eq!(reply["error"]["code"], "bad_token");
    let reply = operator.command(json!({"type": "auth", "id": 3, "token": server.token})).await;
    assert_eq!(reply["ok"], true);
    let reply =
        operator.command(json!({"type": "set_thresholds", "id": 4, "thresholds": {"align_dwell_s": 2.7}})).await;
    assert_eq!(reply["ok"], true, "{reply}");
    // Broadcast to everyone, with who changed it.
    let change = observer.next_of("thresholds").await;
    assert_eq!(change["thresholds"]["align_dwell_s"], 2.7);
    assert!(change["changed_by"].as_str().unwrap().starts_with("operator@127.0.0.1"));
    let (status, body) = server.http("GET", "/api/thresholds", &[], "").await;
    assert_eq!(status, 200);
    assert_eq!(serde_json::from_str::<Value>(&body).unwrap()["align_dwell_s"], 2.7);
    // Out of range: the reply names the field and the range.
    let reply = operator.command(json!({"type": "set_thresholds", "id": 5, "thresholds": {"coop_enter": 3}})).await;
    assert_eq!(reply["error"]["field"], "coop_enter");
    assert_eq!(reply["error"]["allowed"], "a number in (0, 1]");
    // REST needs the token too.
    let (status, _) = server.http("PUT", "/api/thresholds", &[], r#"{"align_dwell_s": 3}"#).await;
    assert_eq!(status, 403);
    let bearer = format!("Bearer {}", server.token);
    let (status, body) =
        server.http("PUT", "/api/thresholds", &[("Authorization", &bearer)], r#"{"align_dwell_s": 3}"#).await;
    assert_eq!(status, 200, "{body}");
}

/// Reads state frames until some joint moves (bounded).
async fn wait_for_motion(client: &mut support::server::Client) {
    let start = Instant::now();
    loop {
        let state = client.next_of("state").await;
        if state["joints"]["velocity"].as_array().unwrap().iter().any(|v| v.as_f64().unwrap().abs() > 0.02) {
            return;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "the robot never moved");
    }
}

#[tokio::test]
async fn estop_stops_every_joint_and_resume_restores_motion() {
    let server = Server::start();
    let mut client = server.connect().await;
    client.next_of("hello").await;
    wait_for_motion(&mut client).await;
    // E-stop is allowed to an observer.
    let reply = client.command(json!({"type": "estop", "id": 1})).await;
    assert_eq!(reply["ok"], true);
    // The control thread applies it at its next period; the first frame it
    // publishes after the reply already shows every joint at 0.
    let state = client.next_of("state").await;
    assert_eq!(state["estopped"], true);
    assert!(state["joints"]["velocity"].as_array().unwrap().iter().all(|v| v == 0.0), "{state}");
    for _ in 0..15 {
        let state = client.next_of("state").await;
        assert!(state["joints"]["velocity"].as_array().unwrap().iter().all(|v| v == 0.0));
    }
    // Resume needs the operator.
    let reply = client.command(json!({"type": "resume", "id": 2})).await;
    assert_eq!(reply["error"]["code"], "forbidden");
    client.command(json!({"type": "auth", "id": 3, "token": server.token})).await;
    assert_eq!(client.command(json!({"type": "resume", "id": 4})).await["ok"], true);
    let start = Instant::now();
    loop {
        let state = client.next_of("state").await;
        if state["estopped"] == false
            && state["joints"]["velocity"].as_array().unwrap().iter().any(|v| v.as_f64().unwrap() != 0.0)
        {
            break;
        }
        assert!(start.elapsed() < Duration::from_secs(60), "no motion after resume");
    }
}

/// A small deterministic generator for junk frames.
struct Junk(u64);

impl Junk {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    fn frame(&mut self) -> String {
        // No sign-ins: a wrong token is slowed by a second after five a
        // minute (by design, `serve/sign_in.rs`; hostile.rs tests it), which
        // would make this test a wait of minutes.
        let valid = [
            r#"{"type":"set_thresholds","id":1,"thresholds":{"align_enter":0.7}}"#,
            r#"{"type":"sim_control","action":"speed","factor":2}"#,
            r#"{"type":"subscribe","state_rate_hz":30}"#,
            r#"{"type":"resume","id":7}"#,
        ];
        match self.next() % 6 {
            0 => "not json at all".into(),
            1 => format!("{{\"type\":\"{}\"}}", self.next()),
            2 => r#"{"type":"set_thresholds","thresholds":{"coop_enter":"x"}}"#.into(),
            3 => r#"{"type":"sim_control","action":"speed","factor":1e9}"#.into(),
            _ => {
                // A valid frame with a byte replaced.
                let mut bytes = valid[(self.next() % 4) as usize].as_bytes().to_vec();
                let at = (self.next() as usize) % bytes.len();
                bytes[at] = b"{}[]\":,x0 "[(self.next() % 10) as usize];
                String::from_utf8(bytes).unwrap()
            }
        }
    }
}

#[tokio::test]
async fn ten_thousand_bad_frames_leave_the_server_healthy() {
    let server = Server::start();
    let mut client = server.connect().await;
    client.next_of("hello").await;
    client.next_of("state").await;
    let rss_before = server.rss_kib();
    let mut junk = Junk(0x9E37_79B9_7F4A_7C15);
    let mut sent = 0;
    let mut replies = 0;
    let mut errors = 0;
    for i in 0..10_000 {
        let frame = if i % 1000 == 0 { "x".repeat(60 * 1024) } else { junk.frame() };
        client.send_text(frame).await;
        sent += 1;
        // Keep the reply queue short: read what has come.
        while replies < sent - 64 {
            let m = client.next().await;
            if m["type"] == "reply" {
                replies += 1;
                errors += (m["ok"] == false) as u32;
            }
        }
    }
    while replies < sent {
        let m = client.next().await;
        if m["type"] == "reply" {
            replies += 1;
            errors += (m["ok"] == false) as u32;
        }
    }
    assert_eq!(replies, 10_000, "one reply per frame");
    assert!(errors >= 9_000, "{errors} errors of 10,000 junk frames");
    // Still serving, and memory did not run away.
    let (status, body) = server.http("GET", "/api/health", &[], "").await;
    assert_eq!(status, 200);
    assert_eq!(serde_json::from_str::<Value>(&body).unwrap()["status"], "ok");
    client.next_of("state").await;
    let growth = server.rss_kib().saturating_sub(rss_before);
    assert!(growth < 64 * 1024, "RSS grew by {growth} KiB");
}

#[tokio::test]
async fn a_client_that_never_reads_does_not_delay_the_others() {
    let server = Server::start();
    // This one connects and does not read for 4 s.
    let mut stuck = server.connect_tiny_buffer().await;
    let mut client = server.connect().await;
    client.next_of("hello").await;
    client.next_of("state").await;
    let start = Instant::now();
    let mut states = 0;
    let mut last_t = 0.0;
    while start.elapsed() < Duration::from_secs(4) {
        let m = client.next().await;
        if m["type"] == "state" {
            states += 1;
            last_t = m["t"].as_f64().unwrap();
        }
    }
    let rate = states as f64 / start.elapsed().as_secs_f64();
    assert!(rate >= 29.0, "{rate:.1} frames per second next to a stuck client");
    assert!(last_t > 3.0, "simulated time went on: {last_t}");
    // The stuck client lost state frames, and is told so.
    let mut dropped = 0;
    for _ in 0..400 {
        let m = stuck.next().await;
        if m["type"] == "state" {
            dropped = dropped.max(m["dropped"].as_u64().unwrap());
        }
        if dropped > 0 {
            break;
        }
    }
    assert!(dropped > 0, "a client that fell behind is told how many frames it missed");
}

#[tokio::test]
async fn a_foreign_origin_is_refused_and_the_own_origin_accepted() {
    let server = Server::start();
    let request = |origin: &str| {
        let mut request = tokio_tungstenite::tungstenite::client::IntoClientRequest::into_client_request(format!(
            "ws://{}/ws",
            server.address
        ))
        .unwrap();
        request.headers_mut().insert("Origin", origin.parse().unwrap());
        request
    };
    let refused = tokio_tungstenite::connect_async(request("http://evil.example")).await;
    assert!(refused.is_err(), "a foreign origin gets no websocket");
    let own = format!("http://{}", server.address);
    let (mut socket, _) = tokio_tungstenite::connect_async(request(&own)).await.unwrap();
    let first = socket.next().await.unwrap().unwrap();
    assert!(first.to_text().unwrap().contains("\"type\":\"hello\""));
}

#[tokio::test]
async fn the_operator_pauses_steps_and_resets_the_simulation() {
    let server = Server::start();
    let mut client = server.connect().await;
    client.next_of("hello").await;
    let reply = client.command(json!({"type": "sim_control", "id": 1, "action": "pause"})).await;
    assert_eq!(reply["error"]["code"], "forbidden", "observers cannot");
    client.command(json!({"type": "auth", "id": 2, "token": server.token})).await;
    assert_eq!(client.command(json!({"type": "sim_control", "id": 3, "action": "pause"})).await["ok"], true);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let paused = server.http("GET", "/api/health", &[], "").await.1;
    let paused_t = serde_json::from_str::<Value>(&paused).unwrap()["t"].as_f64().unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let still = server.http("GET", "/api/health", &[], "").await.1;
    assert_eq!(serde_json::from_str::<Value>(&still).unwrap()["t"].as_f64().unwrap(), paused_t, "time holds");
    // One simulated second, in 500 steps of 2 ms.
    let reply = client.command(json!({"type": "sim_control", "id": 4, "action": "step", "periods": 500})).await;
    assert_eq!(reply["ok"], true);
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let stepped = server.http("GET", "/api/health", &[], "").await.1;
    let stepped_t = serde_json::from_str::<Value>(&stepped).unwrap()["t"].as_f64().unwrap();
    assert!((stepped_t - paused_t - 1.0).abs() < 0.05, "{paused_t} -> {stepped_t}");
    let reply = client.command(json!({"type": "sim_control", "id": 5, "action": "speed", "factor": 1000})).await;
    assert_eq!(reply["error"]["field"], "factor");
    // A reset starts the trial again from time 0.
    assert_eq!(client.command(json!({"type": "sim_control", "id": 6, "action": "play"})).await["ok"], true);
    assert_eq!(client.command(json!({"type": "reset_trial", "id": 7})).await["ok"], true);
    let state = client.next_of("state").await;
    assert!(state["t"].as_f64().unwrap() < stepped_t, "after a reset time starts again: {}", state["t"]);
}

#[tokio::test]
async fn a_client_may_subscribe_to_fewer_state_frames() {
    let server = Server::start();
    let mut client = server.connect().await;
    client.next_of("hello").await;
    let reply = client.command(json!({"type": "subscribe", "id": 1, "state_rate_hz": 10})).await;
    assert_eq!(reply["ok"], true, "observers may subscribe");
    client.next_of("state").await;
    let start = Instant::now();
    let mut states = 0;
    while start.elapsed() < Duration::from_secs(3) {
        if client.next().await["type"] == "state" {
            states += 1;
        }
    }
    let rate = states as f64 / start.elapsed().as_secs_f64();
    assert!((8.5..=11.5).contains(&rate), "{rate:.2} frames per second at a 10 Hz subscription");
}

#[tokio::test]
async fn ctrl_c_holds_the_robot_shows_it_and_exits_cleanly() {
    let mut server = Server::start();
    let mut client = server.connect().await;
    client.next_of("hello").await;
    wait_for_motion(&mut client).await;
    server.signal("INT");
    // The clients see the robot held before the server goes away.
    let mut last_state = None;
    while let Ok(Some(Ok(message))) = tokio::time::timeout(Duration::from_secs(10), client.socket.next()).await {
        if let Message::Text(text) = message {
            let message: Value = serde_json::from_str(&text).unwrap();
            if message["type"] == "state" {
                last_state = Some(message);
            }
        }
    }
    let last_state = last_state.expect("state frames until the end");
    assert_eq!(last_state["estopped"], true, "{last_state}");
    assert!(last_state["joints"]["velocity"].as_array().unwrap().iter().all(|v| v == 0.0), "{last_state}");
    let status = server.wait_for_exit(Duration::from_secs(10));
    assert!(status.success(), "exit status {status}");
}

#[tokio::test]
async fn a_missing_ui_bundle_is_a_clear_error_and_the_api_still_runs() {
    let empty = tempfile::tempdir().unwrap();
    let server = Server::start_with(&["--static-dir", empty.path().to_str().unwrap()]);
    let (status, page) = server.http("GET", "/", &[], "").await;
    assert_eq!(status, 503);
    assert!(page.contains("not built") && page.contains("scripts/build-web.sh"), "{page}");
    let (status, _) = server.http("GET", "/api/health", &[], "").await;
    assert_eq!(status, 200);
}

/// A websocket client of `--foxglove` that subscribes to every channel and
/// then never reads.
async fn foxglove_client_that_never_reads(
    address: &str,
) -> tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>> {
    use futures_util::SinkExt;
    use tokio_tungstenite::tungstenite::client::IntoClientRequest;
    let mut request = format!("ws://{address}").into_client_request().unwrap();
    request.headers_mut().insert("sec-websocket-protocol", "foxglove.sdk.v1".parse().unwrap());
    let (mut ws, _) = tokio_tungstenite::connect_async(request).await.unwrap();
    loop {
        let message = tokio::time::timeout(Duration::from_secs(10), ws.next()).await;
        let Ok(Some(Ok(message))) = message else { panic!("no advertisement from the Foxglove server: {message:?}") };
        let Message::Text(text) = message else { continue };
        let message: Value = serde_json::from_str(&text).unwrap();
        if message["op"] == "advertise" {
            let subscriptions: Vec<Value> = message["channels"]
                .as_array()
                .unwrap()
                .iter()
                .enumerate()
                .map(|(i, c)| json!({"id": i, "channelId": c["id"]}))
                .collect();
            let subscribe = json!({"op": "subscribe", "subscriptions": subscriptions}).to_string();
            ws.send(Message::Text(subscribe.into())).await.unwrap();
            return ws;
        }
    }
}

#[tokio::test]
async fn foxglove_s_own_client_gets_the_scene_and_posteriors_live_and_a_stalled_one_delays_nothing() {
    // Node and Python below take the CPU for seconds: not while an attack's lateness is measured.
    let _timing = support::TIMING.write().await;
    let server = Server::start_with(&["--foxglove", "127.0.0.1:0"]);
    let (_, health) = server.http("GET", "/api/health", &[], "").await;
    let health: Value = serde_json::from_str(&health).unwrap();
    let address = health["foxglove"]["address"].as_str().expect("/api/health names the Foxglove server").to_owned();
    let _stalled = foxglove_client_that_never_reads(&address).await;

    // Foxglove's own client library, under Node, for 4 s.
    let repo = support::repo();
    let node_modules = repo.join("target/npm/node_modules");
    let seen = tempfile::NamedTempFile::new().unwrap();
    // Blocking is fine: the stalled client is meant not to be polled.
    let node = std::process::Command::new("node")
        .arg(repo.join("tests/peers/foxglove_client.js"))
        .arg(format!("ws://{address}"))
        .arg("4")
        .env("NODE_PATH", &node_modules)
        .stdout(seen.reopen().unwrap())
        .output()
        .expect("node (scripts/setup.sh)");
    assert!(node.status.success(), "{}", String::from_utf8_lossy(&node.stderr));
    let python = std::process::Command::new(repo.join("target/venv/bin/python"))
        .arg(repo.join("tests/peers/read_live.py"))
        .arg(seen.path())
        .arg(&node_modules)
        .output()
        .expect("target/venv (scripts/setup.sh)");
    assert!(python.status.success(), "{}", String::from_utf8_lossy(&python.stderr));
    let live: Value = serde_json::from_slice(&python.stdout).unwrap();

    // Read-only: no publishing, parameters or services offered.
    assert_eq!(live["capabilities"], json!([]), "{}", live["capabilities"]);
    for (topic, schema) in [
        ("/foxglove/scene", "foxglove.SceneUpdate"),
        ("/foxglove/regions", "foxglove.SceneUpdate"),
        ("/foxglove/tf", "foxglove.FrameTransforms"),
        ("/foxglove/log", "foxglove.Log"),
        ("/tandem/intentions", "tandem.Intentions"),
        ("/tandem/wrench", "tandem.Wrench"),
    ] {
        assert_eq!(live["advertised"][topic][1], schema, "{topic}: {}", live["advertised"]);
    }
    // Live at 30 Hz, while the stalled client holds its subscriptions.
    for topic in ["/foxglove/scene", "/foxglove/tf", "/tandem/intentions"] {
        let hz = live["rates_hz"][topic].as_f64().unwrap_or(0.0);
        assert!((hz - 30.0).abs() < 6.0, "{topic}: {hz:.1} Hz ({})", live["counts"]);
    }
    // The force samples, all of them (the plant's 500 Hz).
    // A frame's in each message, as in a recording.
    let force_hz = live["rates_hz"]["/tandem/wrench"].as_f64().unwrap_or(0.0);
    let samples = live["force_samples"].as_f64().unwrap_or(0.0);
    let per_message = samples / live["counts"]["/tandem/wrench"].as_f64().unwrap_or(f64::INFINITY);
    assert!((force_hz - 30.0).abs() < 6.0, "/tandem/wrench: {force_hz:.1} Hz");
    assert!(force_hz * per_message > 400.0, "{samples} force samples at {force_hz:.1} Hz: {per_message:.1} a message");
    // The regions at least once a second.
    assert!(live["counts"]["/foxglove/regions"].as_u64().unwrap_or(0) >= 3, "{}", live["counts"]);
    // Every message valid against Foxglove's own schemas (and Tandem's for JSON).
    assert_eq!(live["invalid"], json!({}), "{}", live["invalid"]);
    assert!(live["validated"].as_u64().unwrap() > 300, "{}", live["validated"]);
    let scene = &live["first"]["/foxglove/scene"];
    assert_eq!(scene["entities"][0]["id"], "arm", "{scene}");
    assert_eq!(scene["entities"][0]["lines"][0]["points"].as_array().unwrap().len(), 7, "six links: {scene}");
    let posteriors = live["first"]["/tandem/intentions"]["posteriors"].as_object().unwrap();
    assert_eq!(posteriors.len(), 8, "{posteriors:?}");
    // Log times are the wall clock's (Unix epoch ns, not session time from
    // 0): every message arrives within seconds of its time, on a busy machine too.
    assert!(live["worst_lag_ms"].as_f64().unwrap() < 10_000.0, "{}", live["worst_lag_ms"]);

    // The cell never waited: no frame skipped by the server, and none old.
    let (_, health) = server.http("GET", "/api/health", &[], "").await;
    let health: Value = serde_json::from_str(&health).unwrap();
    assert_eq!(health["status"], "ok", "{health}");
    assert!(health["foxglove"]["clients"].as_u64().unwrap() >= 1, "{health}");
    assert_eq!(health["foxglove"]["following"], true, "{health}");
    eprintln!("foxglove: {} Hz, {} frames skipped", live["rates_hz"], health["foxglove"]["frames_skipped"]);
}

#[test]
fn a_foxglove_port_in_use_stops_the_server_before_the_cell_starts() {
    let taken = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let address = taken.local_addr().unwrap().to_string();
    let sessions = tempfile::tempdir().unwrap();
    let out = support::tandem(&[
        &"serve",
        &"--bind",
        &"127.0.0.1:0",
        &"--foxglove",
        &address,
        &"--sessions",
        &sessions.path(),
    ]);
    assert_ne!(out.code, 0);
    assert!(out.stderr.contains(&format!("cannot serve Foxglove on {address}")), "{}", out.stderr);
    // Nothing was recorded: the recorder had not started.
    assert_eq!(std::fs::read_dir(sessions.path()).unwrap().count(), 0);
}
