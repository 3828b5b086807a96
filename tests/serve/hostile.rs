//! A hostile client against a real `tandem serve` on loopback: each case
//! does what an attacker on the lab's network (or a web page a lab member
//! opens) could, and asserts that the server refuses it as designed while a
//! well-behaved client still gets its state frames and can e-stop.
//! Bounded in count and time: the whole module takes about 15 s.

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::json;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::Message;

use crate::support::server::{Client, Server};

/// A client that was there before the attack still gets frames at the full
/// rate, and its e-stop holds the robot.
async fn still_served(client: &mut Client, during: Duration) {
    let start = Instant::now();
    let mut states = 0;
    while start.elapsed() < during {
        if client.next().await["type"] == "state" {
            states += 1;
        }
    }
    let rate = states as f64 / start.elapsed().as_secs_f64();
    eprintln!("a well-behaved client during the attack: {rate:.1} state frames/s");
    assert!(rate >= 27.0, "{rate:.1} state frames per second during the attack");
    let reply = client.command(json!({"type": "estop", "id": 99})).await;
    assert_eq!(reply["ok"], true, "{reply}");
    for _ in 0..60 {
        let frame = client.next_of("state").await;
        if frame["estopped"] == true {
            return;
        }
    }
    panic!("the e-stop did not show in the frames");
}

/// The control loop was never stalled: its last 8 s of 500 Hz periods
/// started within [`STALL_US`] of their deadlines at the 99th percentile.
/// The figure is printed for the notes; how late periods start under load
/// is the serve benchmark's to measure (`tests/benches/serve.rs`).
async fn control_on_time(server: &Server, during: &str) {
    let (_, health) = server.http("GET", "/api/health", &[], "").await;
    let health: serde_json::Value = serde_json::from_str(&health).unwrap();
    let p99_us = health["control_lateness_us"]["p99"].as_f64().unwrap();
    eprintln!("{during}: control lateness p99 {p99_us} µs");
    assert!(p99_us < STALL_US, "the control loop stalled during {during}: p99 {p99_us} µs late");
}

/// A control loop whose periods start this late at the 99th percentile
/// (µs, ten periods) has been stalled. Not one period: the simulation
/// catches up after the host takes its CPU away (a 20 ms steal is ten late
/// periods in a row), and on this VM an idle server's p99 has been measured
/// from 0 to 7 ms with the host's steal alone. A loop that waited on a
/// request, a lock or a client would be hundreds of milliseconds late.
const STALL_US: f64 = 20_000.0;

/// A raw websocket to `server`, for a client that misbehaves.
type RawSocket = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

async fn raw_socket(server: &Server) -> RawSocket {
    tokio_tungstenite::connect_async(format!("ws://{}/ws", server.address)).await.unwrap().0
}

/// True when the server closes `socket` within `limit` (what it had sent
/// before is read and dropped).
async fn closed_within(socket: &mut RawSocket, limit: Duration) -> bool {
    tokio::time::timeout(limit, async { while let Some(Ok(_)) = socket.next().await {} }).await.is_ok()
}

#[tokio::test]
async fn a_dns_rebinding_page_is_refused_on_every_route() {
    let server = Server::start();
    let port = server.address.rsplit(':').next().unwrap().to_owned();
    let evil = format!("evil.test:{port}");
    let upgrade = "Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n";
    // What the rebinding page sends: Host and Origin agree, and both are the attacker's.
    let (status, response) =
        server.http_raw(&format!("GET /ws HTTP/1.1\r\nHost: {evil}\r\nOrigin: http://{evil}\r\n{upgrade}\r\n")).await;
    assert_eq!(status, 403, "{response}");
    assert!(response.contains("DNS-rebinding"), "the refusal says why: {response}");
    for path in ["/api/sessions", "/api/config", "/", "/api/health"] {
        let (status, response) =
            server.http_raw(&format!("GET {path} HTTP/1.1\r\nHost: {evil}\r\nConnection: close\r\n\r\n")).await;
        assert_eq!(status, 403, "GET {path}: {response}");
    }
    let (status, _) = server.http_raw("GET /api/health HTTP/1.1\r\nConnection: close\r\n\r\n").await;
    assert_eq!(status, 403, "a request without Host");
    // The names the server answers to.
    for host in [server.address.clone(), format!("localhost:{port}"), format!("LocalHost:{port}")] {
        let (status, response) =
            server.http_raw(&format!("GET /api/health HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n")).await;
        assert_eq!(status, 200, "Host {host}: {response}");
    }
    // A REST write from a foreign page is refused even with the token, as on
    // the websocket; the same write without Origin (a script) passes.
    let auth = format!("Bearer {}", server.token);
    let patch = r#"{"coop_dwell_s": 1.5}"#;
    let headers =
        [("Authorization", auth.as_str()), ("Origin", "http://evil.example"), ("Content-Type", "application/json")];
    let (status, body) = server.http("PUT", "/api/thresholds", &headers, patch).await;
    assert_eq!(status, 403, "{body}");
    assert!(body.contains("--allow-origin"), "{body}");
    let (status, body) = server.http("PUT", "/api/thresholds", &[headers[0], headers[2]], patch).await;
    assert_eq!(status, 200, "{body}");
}

#[tokio::test]
async fn an_allowed_host_is_answered() {
    let server = Server::start_with(&["--allow-host", "tandem.lab.example"]);
    let port = server.address.rsplit(':').next().unwrap().to_owned();
    let request = format!("GET /api/health HTTP/1.1\r\nHost: tandem.lab.example:{port}\r\nConnection: close\r\n\r\n");
    assert_eq!(server.http_raw(&request).await.0, 200);
}

/// Lets this test process open a few thousand sockets.
fn raise_descriptor_limit(wanted: u64) {
    let mut limit = libc::rlimit { rlim_cur: 0, rlim_max: 0 };
    // SAFETY: getrlimit/setrlimit with a valid pointer to an rlimit.
    unsafe {
        assert_eq!(libc::getrlimit(libc::RLIMIT_NOFILE, &mut limit), 0);
        limit.rlim_cur = limit.rlim_max.min(wanted.max(limit.rlim_cur));
        assert_eq!(libc::setrlimit(libc::RLIMIT_NOFILE, &limit), 0);
    }
}

#[tokio::test]
async fn two_thousand_half_open_connections_are_capped_then_timed_out_and_the_ui_gets_in() {
    let _timing = crate::support::TIMING.read().await;
    raise_descriptor_limit(8192);
    let server = Server::start_with(&["--max-connections", "256", "--header-timeout-s", "2"]);
    let mut client = server.connect().await;
    client.next_of("hello").await;
    // 2,000 sockets that send half a request header and wait.
    let mut half_open = Vec::new();
    let opening = Instant::now();
    for _ in 0..2000 {
        let mut tcp = tokio::net::TcpStream::connect(&server.address).await.unwrap();
        tcp.write_all(format!("GET / HTTP/1.1\r\nHost: {}\r\nX-Slow: ", server.address).as_bytes()).await.unwrap();
        half_open.push(tcp);
    }
    let opened_in = opening.elapsed();
    let flooded = Instant::now();
    // The client that was already connected is not disturbed.
    still_served(&mut client, Duration::from_secs(1)).await;
    // Every socket ends: refused at once over the cap (503), or closed when
    // its header deadline passes; none is left open.
    let (mut refused, mut closed) = (0u32, 0u32);
    for tcp in &mut half_open {
        let mut response = Vec::new();
        match tokio::time::timeout(Duration::from_secs(6), tcp.read_to_end(&mut response)).await {
            Ok(_) if response.starts_with(b"HTTP/1.1 503") => refused += 1,
            Ok(_) => closed += 1,
            Err(_) => panic!("a half-open connection is still open after {:?}", flooded.elapsed()),
        }
    }
    eprintln!(
        "2,000 half-open: {refused} refused with 503, {closed} closed by the header deadline, the last after {:?}",
        flooded.elapsed()
    );
    // At most the cap is open at once: each header deadline (2 s) frees at
    // most 256 slots while the 2,000 are still being opened.
    let slots = 256.0 * (opened_in.as_secs_f64() / 2.0 + 1.0);
    assert!(refused > 0 && f64::from(closed) <= slots, "{refused} refused, {closed} accepted, opened in {opened_in:?}");
    assert!(flooded.elapsed() < Duration::from_secs(8), "all ended within {:?}", flooded.elapsed());
    control_on_time(&server, "2,000 half-open connections").await;
    drop(half_open);
    // A new operator UI gets in and e-stops.
    let mut ui = server.connect().await;
    ui.next_of("hello").await;
    still_served(&mut ui, Duration::from_millis(500)).await;
}

#[tokio::test]
async fn a_megabyte_websocket_message_closes_only_its_own_connection() {
    let _timing = crate::support::TIMING.read().await;
    let server = Server::start();
    let mut bystander = server.connect().await;
    bystander.next_of("hello").await;
    let mut attacker = raw_socket(&server).await;
    let _ = attacker.send(Message::text("x".repeat(1 << 20))).await;
    assert!(
        closed_within(&mut attacker, Duration::from_secs(5)).await,
        "the server closed the connection that sent 1 MiB"
    );
    still_served(&mut bystander, Duration::from_secs(1)).await;
    control_on_time(&server, "a 1 MiB websocket message").await;
}

#[tokio::test]
async fn a_silent_websocket_is_closed_and_one_that_answers_pings_stays() {
    let server = Server::start_with(&["--ws-idle-timeout-s", "1.5"]);
    let mut silent = raw_socket(&server).await;
    let mut alive = server.connect().await;
    // `alive` reads (and so answers pings) for 3 s; `silent` is never polled.
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(3) {
        alive.next().await;
    }
    let closed = closed_within(&mut silent, Duration::from_secs(5)).await;
    assert!(closed, "a client silent for 3 s with a 1.5 s idle timeout was closed");
    still_served(&mut alive, Duration::from_millis(500)).await;
}

#[tokio::test]
async fn failed_sign_ins_are_logged_with_the_address_and_slowed_after_five() {
    let _timing = crate::support::TIMING.read().await;
    let log = tempfile::NamedTempFile::new().unwrap();
    let server = Server::start_with_stderr(&[], log.reopen().unwrap().into());
    let mut client = server.connect().await;
    client.next_of("hello").await;
    let mut took = Vec::new();
    for id in 0..7 {
        let start = Instant::now();
        let reply = client.command(json!({"type": "auth", "id": id, "token": "not-the-token"})).await;
        assert_eq!(reply["error"]["code"], "bad_token", "{reply}");
        took.push(start.elapsed());
    }
    eprintln!("wrong tokens answered after {took:?}");
    assert!(took[..5].iter().all(|t| *t < Duration::from_millis(500)), "the first five at once: {took:?}");
    assert!(took[5..].iter().all(|t| *t >= Duration::from_millis(950)), "then each waits: {took:?}");
    control_on_time(&server, "failed sign-ins").await;
    // REST counts too, from the same address.
    let start = Instant::now();
    let (status, _) = server.http("DELETE", "/api/sessions/x", &[("Authorization", "Bearer wrong-token")], "").await;
    assert_eq!(status, 403);
    assert!(start.elapsed() >= Duration::from_millis(950), "a wrong bearer is slowed as well");
    // The right token still signs in.
    let reply = client.command(json!({"type": "auth", "id": 9, "token": server.token})).await;
    assert_eq!(reply["ok"], true, "{reply}");
    tokio::time::sleep(Duration::from_millis(200)).await;
    let text = std::fs::read_to_string(log.path()).unwrap();
    let failures = text.lines().filter(|l| l.contains("failed sign-in") && l.contains("127.0.0.1")).count();
    assert_eq!(failures, 8, "each failure is logged with the peer address:\n{text}");
}

#[tokio::test]
async fn a_given_operator_token_is_never_printed() {
    let file = tempfile::NamedTempFile::new().unwrap();
    std::fs::write(file.path(), "a-token-from-a-file\n").unwrap();
    let server = Server::start_with(&["--operator-token-file", file.path().to_str().unwrap()]);
    assert_ne!(server.token, "a-token-from-a-file", "the second line does not show it");
    let mut client = server.connect().await;
    client.next_of("hello").await;
    let reply = client.command(json!({"type": "auth", "id": 1, "token": "a-token-from-a-file"})).await;
    assert_eq!(reply["ok"], true, "the file's token signs in: {reply}");
}

// The flooding clients on their own worker, so that the one measured is
// not starved by them inside the test process.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estop_flood_from_fifty_observers_leaves_control_on_time_and_the_operator_in_charge() {
    let _timing = crate::support::TIMING.read().await;
    let server = Server::start();
    let mut operator = server.connect().await;
    operator.next_of("hello").await;
    let reply = operator.command(json!({"type": "auth", "id": 1, "token": server.token})).await;
    assert_eq!(reply["ok"], true);
    let mut watcher = raw_socket(&server).await;
    let mut observers = Vec::new();
    for _ in 0..50 {
        observers.push(raw_socket(&server).await);
    }
    // Each sends 200 e-stops without waiting for a reply, and reads what comes.
    let flood: Vec<_> = observers
        .into_iter()
        .map(|socket| {
            tokio::spawn(async move {
                let (mut sink, mut stream) = socket.split();
                let reader = tokio::spawn(async move { while let Some(Ok(_)) = stream.next().await {} });
                for id in 0..200 {
                    let estop = json!({"type": "estop", "id": id}).to_string();
                    if sink.send(Message::text(estop)).await.is_err() {
                        break;
                    }
                }
                tokio::time::sleep(Duration::from_secs(2)).await;
                reader.abort();
            })
        })
        .collect();
    still_served(&mut operator, Duration::from_secs(2)).await;
    for task in flood {
        task.await.unwrap();
    }
    // The flood was announced once (the robot was held after the first
    // e-stop), not 10,000 times to every client: the watcher, which has not
    // read since before it, finds one or two notices in its backlog.
    let mut notices = 0;
    let draining = Instant::now();
    while draining.elapsed() < Duration::from_secs(1) {
        let Ok(Some(Ok(message))) = tokio::time::timeout(Duration::from_millis(300), watcher.next()).await else {
            break;
        };
        notices += message.into_text().unwrap_or_default().contains(r#""code":"action""#) as u32;
    }
    assert!((1..=3).contains(&notices), "{notices} action notices for 10,000 e-stops");
    control_on_time(&server, "10,000 e-stops from 50 observers").await;
    // The operator resumes, and the robot moves again.
    let reply = operator.command(json!({"type": "resume", "id": 2})).await;
    assert_eq!(reply["ok"], true, "{reply}");
    for _ in 0..90 {
        if operator.next_of("state").await["estopped"] == false {
            return;
        }
    }
    panic!("the robot stayed held after resume");
}

#[tokio::test]
async fn twenty_parallel_session_lists_read_no_file_whole() {
    let _timing = crate::support::TIMING.read().await;
    let sessions = tempfile::tempdir().unwrap();
    let dir = sessions.path().to_str().unwrap();
    let server = Server::start_with(&["--sessions", dir]);
    // The live session grows at ten times real time; a copy of it is a file
    // cut short (no summary), as a killed recording leaves.
    let mut operator = server.speed_up(10.0).await;
    tokio::time::sleep(Duration::from_secs(8)).await;
    let live = std::fs::read_dir(sessions.path()).unwrap().next().unwrap().unwrap().path();
    std::fs::copy(&live, sessions.path().join("session-0-cut-short.mcap")).unwrap();
    let size = std::fs::metadata(&live).unwrap().len();
    // Back to real time, and long enough for the lateness window (the last
    // 8 s) to hold only what follows.
    let speed = json!({"type": "sim_control", "id": 3, "action": "speed", "factor": 1.0});
    assert_eq!(operator.command(speed).await["ok"], true);
    drop(operator);
    tokio::time::sleep(Duration::from_millis(8500)).await;
    let mut client = server.connect().await;
    client.next_of("hello").await;
    let before = server.rss_kib();
    let peak = server.watch_peak_rss();
    let lists: Vec<_> = (0..20)
        .map(|_| {
            let (address, started) = (server.address.clone(), Instant::now());
            tokio::spawn(async move {
                let mut listed = Vec::new();
                for _ in 0..5 {
                    let (status, body) = support_http(&address, "/api/sessions").await;
                    assert_eq!(status, 200, "{body}");
                    listed.push(serde_json::from_str::<serde_json::Value>(&body).unwrap());
                }
                (listed, started.elapsed())
            })
        })
        .collect();
    still_served(&mut client, Duration::from_secs(2)).await;
    let mut slowest = Duration::ZERO;
    for list in lists {
        let (listed, took) = list.await.unwrap();
        slowest = slowest.max(took);
        for sessions in listed {
            let sessions = sessions.as_array().unwrap().clone();
            let live_info = sessions.iter().find(|s| s["complete"] == false && s["id"] != "session-0-cut-short");
            let cut = sessions.iter().find(|s| s["id"] == "session-0-cut-short").expect("the file cut short is listed");
            assert!(cut["counts"]["/tandem/state"].as_u64().unwrap() > 100, "{cut}");
            let live_info = live_info.expect("the live session is listed");
            assert!(live_info["counts"]["/tandem/state"].as_u64().unwrap() > 100, "{live_info}");
        }
    }
    let grew_kib = peak.peak_kib().saturating_sub(before);
    eprintln!(
        "20 × 5 session lists beside a {:.1} MB live session and its copy: the slowest 5 in {slowest:?}, RSS grew {:.1} MB",
        size as f64 / 1e6,
        grew_kib as f64 / 1024.0
    );
    // Reading the files whole would hold 20 × 2 × their size at once.
    assert!(grew_kib < 48 * 1024, "RSS grew {grew_kib} KiB while listing");
    control_on_time(&server, "20 parallel session lists").await;
}

/// One GET on its own connection, for tasks that cannot borrow the server.
async fn support_http(address: &str, path: &str) -> (u16, String) {
    let mut tcp = tokio::net::TcpStream::connect(address).await.unwrap();
    let request = format!("GET {path} HTTP/1.1\r\nHost: {address}\r\nConnection: close\r\n\r\n");
    tcp.write_all(request.as_bytes()).await.unwrap();
    let mut response = Vec::new();
    tcp.read_to_end(&mut response).await.unwrap();
    let text = String::from_utf8_lossy(&response).into_owned();
    let status = text.split_whitespace().nth(1).and_then(|s| s.parse().ok()).unwrap_or(0);
    let body = text.split_once("\r\n\r\n").map(|(_, b)| b.to_owned()).unwrap_or_default();
    // Chunked bodies: the JSON sits between the chunk sizes.
    let body = match (body.find('['), body.rfind(']')) {
        (Some(start), Some(end)) => body[start..=end].to_owned(),
        _ => body,
    };
    (status, body)
}

#[tokio::test]
async fn three_hundred_slow_range_readers_hold_no_memory_and_are_closed_when_they_stall() {
    let _timing = crate::support::TIMING.read().await;
    raise_descriptor_limit(4096);
    let sessions = tempfile::tempdir().unwrap();
    // A 16 MiB file: every other reader asks for 8 MiB of it (streamed),
    // the others for a megabyte (read whole when few are in flight), and
    // then each stops reading.
    let big: Vec<u8> = (0..16u32 << 20).map(|i| (i.wrapping_mul(2_654_435_761) >> 11) as u8).collect();
    std::fs::write(sessions.path().join("session-big.mcap"), &big).unwrap();
    let dir = sessions.path().to_str().unwrap();
    let server = Server::start_with(&["--sessions", dir, "--send-timeout-s", "3"]);
    stall_300_readers(&server, "session-big", [8388607, 1048575], "300 slow range readers").await;
}

#[tokio::test]
async fn three_hundred_slow_readers_of_the_live_view_hold_no_memory_either() {
    let _timing = crate::support::TIMING.read().await;
    raise_descriptor_limit(4096);
    let server = Server::start_with(&["--send-timeout-s", "3"]);
    // The session being recorded, grown past 2 MiB at ten times real time
    // (a reader that held a megabyte block each would hold 256 MB): every
    // reader asks for all of its live view, or its first megabyte, and
    // stops reading.
    let fast = server.speed_up(10.0).await;
    let (_, health) = server.http("GET", "/api/health", &[], "").await;
    let health: serde_json::Value = serde_json::from_str(&health).unwrap();
    let id = health["recording"]["session"].as_str().unwrap().to_owned();
    let deadline = Instant::now() + Duration::from_secs(30);
    let size = loop {
        assert!(Instant::now() < deadline, "the live view never grew past 2 MiB");
        let (_, head, _) =
            server.http_bytes("GET", &format!("/api/sessions/{id}/file"), &[("Range", "bytes=0-0")], "").await;
        let line = head.lines().find(|l| l.to_ascii_lowercase().starts_with("content-range:")).unwrap().to_owned();
        let size: u64 = line.rsplit('/').next().unwrap().trim().parse().unwrap();
        if size > 2 << 20 {
            break size;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
    };
    // Back to real time, and long enough for the lateness window (the last
    // 8 s) to hold only what follows, not a simulation ten times as heavy
    // catching up. (A new connection: the first fell behind its frames.)
    drop(fast);
    let _real_time = server.speed_up(1.0).await;
    tokio::time::sleep(Duration::from_millis(8500)).await;
    stall_300_readers(&server, &id, [size - 1, 1048575], "300 slow readers of the live view").await;
}

/// 300 readers ask for a range of session `id` (bytes 0 to each of `lasts`
/// in turn), read a kilobyte and stall: the server's memory stays bounded,
/// every one is answered and closed, and the loop stays on time.
async fn stall_300_readers(server: &Server, id: &str, lasts: [u64; 2], what: &str) {
    let mut client = server.connect().await;
    client.next_of("hello").await;
    let before = server.rss_kib();
    let peak = server.watch_peak_rss();
    let mut readers = Vec::new();
    for i in 0..300 {
        let mut tcp = tokio::net::TcpStream::connect(&server.address).await.unwrap();
        let last = lasts[i % 2];
        let request = format!(
            "GET /api/sessions/{id}/file HTTP/1.1\r\nHost: {}\r\nRange: bytes=0-{last}\r\n\r\n",
            server.address
        );
        tcp.write_all(request.as_bytes()).await.unwrap();
        readers.push(tcp);
    }
    let flooded = Instant::now();
    still_served(&mut client, Duration::from_secs(2)).await;
    // Each reader reads its first kilobyte, then nothing: the server closes
    // the stalled ones after the send timeout (3 s), or refused them (503).
    let (mut partial, mut refused, mut closed) = (0u32, 0u32, 0u32);
    for tcp in &mut readers {
        let mut head = [0u8; 1024];
        let n = tokio::time::timeout(Duration::from_secs(5), tcp.read(&mut head)).await.unwrap_or(Ok(0)).unwrap_or(0);
        let head = String::from_utf8_lossy(&head[..n]).into_owned();
        partial += head.starts_with("HTTP/1.1 206") as u32;
        refused += head.starts_with("HTTP/1.1 503") as u32;
    }
    let grew_kib = peak.peak_kib().saturating_sub(before);
    // By now each stalled connection has been stalled past the send timeout.
    tokio::time::sleep_until((flooded + Duration::from_secs(5)).into()).await;
    for tcp in &mut readers {
        // Drain what is left: the server must have closed every connection.
        let mut sink = Vec::new();
        let ended = tokio::time::timeout(Duration::from_secs(10), tcp.read_to_end(&mut sink)).await;
        closed += matches!(ended, Ok(Ok(_)) | Ok(Err(_))) as u32;
    }
    eprintln!(
        "{what}: {partial} answered 206, {refused} refused with 503, {closed} closed by {:?}; RSS grew {:.1} MB",
        flooded.elapsed(),
        grew_kib as f64 / 1024.0
    );
    assert!(partial >= 200, "{what}: {partial} readers got their range started");
    assert_eq!(partial + refused, 300, "{what}: every reader was answered");
    assert_eq!(closed, 300, "{what}: every connection ended");
    // 150 × 8 MiB + 150 × 1 MiB would be 1.4 GB held; streamed, each holds
    // a read buffer, and at most 16 megabyte ranges are held whole.
    assert!(grew_kib < 64 * 1024, "{what}: RSS grew {grew_kib} KiB");
    control_on_time(server, what).await;
    drop(readers);
    let mut ui = server.connect().await;
    ui.next_of("hello").await;
    still_served(&mut ui, Duration::from_millis(500)).await;
}

/// `curl` against the server, trusting `ca`; its status code, or 0 when
/// no HTTP answer came (a failed handshake).
fn curl(args: &[&str]) -> u16 {
    let out = std::process::Command::new("curl")
        .args(["--silent", "--output", "/dev/null", "--write-out", "%{http_code}", "--max-time", "5"])
        .args(args)
        .output()
        .expect("curl is installed");
    String::from_utf8_lossy(&out.stdout).trim().parse().unwrap_or(0)
}

#[tokio::test]
async fn with_a_certificate_it_serves_https_and_wss_and_nothing_in_clear() {
    let dir = tempfile::tempdir().unwrap();
    let (cert, key) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    let made = std::process::Command::new("openssl")
        .args(["req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-days", "1"])
        .args(["-subj", "/CN=localhost", "-addext", "subjectAltName=IP:127.0.0.1,DNS:localhost"])
        .arg("-keyout")
        .arg(&key)
        .arg("-out")
        .arg(&cert)
        .output()
        .expect("openssl is installed");
    assert!(made.status.success(), "{}", String::from_utf8_lossy(&made.stderr));
    let server = Server::start_with(&["--tls-cert", cert.to_str().unwrap(), "--tls-key", key.to_str().unwrap()]);
    let url = format!("https://{}", server.address);
    let ca = cert.to_str().unwrap();
    assert_eq!(curl(&["--cacert", ca, &format!("{url}/api/health")]), 200, "HTTPS with the certificate");
    // The websocket upgrade over TLS (wss://): 101, then the hello frame.
    let upgrade = ["-H", "Connection: Upgrade", "-H", "Upgrade: websocket", "-H", "Sec-WebSocket-Version: 13"];
    let key_header = ["-H", "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ=="];
    let status = curl(
        &[&["--http1.1", "--cacert", ca, "--max-time", "2"][..], &upgrade, &key_header, &[&format!("{url}/ws")]]
            .concat(),
    );
    assert_eq!(status, 101, "WSS upgrade");
    // Plain HTTP on the TLS port gets no answer, and nobody untrusting the
    // certificate gets one either.
    assert_eq!(curl(&[&format!("http://{}/api/health", server.address)]), 0, "nothing in clear");
    assert_eq!(curl(&[&format!("{url}/api/health")]), 0, "an unknown certificate is refused by the client");
    // A client that opens the connection and never says hello is closed by
    // the handshake deadline (the header timeout, 10 s by default): checked
    // in the half-open test for plain HTTP; here, the server still serves.
    assert_eq!(curl(&["--cacert", ca, &format!("{url}/api/health")]), 200);
    // A key that is not one is refused at start, and the error says which file.
    // Nothing has started by then: no session file is left behind.
    let sessions = dir.path().join("sessions");
    let out = crate::support::tandem(&[
        &"serve",
        &"--bind",
        &"127.0.0.1:0",
        &"--sessions",
        &sessions,
        &"--tls-cert",
        &cert,
        &"--tls-key",
        &cert,
    ]);
    assert_eq!(out.code, 1);
    assert!(out.stderr.contains("not a PEM private key") && out.stderr.contains("cert.pem"), "{}", out.stderr);
    assert!(!sessions.exists(), "a refused start records nothing");
}
