//! `tandem serve` end to end: the real server process, a real websocket
//! client (tokio-tungstenite) and plain HTTP, all on loopback.

mod hostile;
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
