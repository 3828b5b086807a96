//! Benchmark of `tandem serve`: the control loop's period jitter (how late
//! each 2 ms period starts: p50/p99/max) and the latency of state frames
//! from their creation in the loop to their receipt by a client (p50/p99),
//! with 1 and with 50 clients connected. Targets: jitter p99 < 0.2 ms,
//! latency p99 < 2 ms with 50 clients.
//!
//! Run: `cargo bench -p tandem-server --bench serve`. It starts the real
//! server process on loopback; latency uses the frames' `created_us` (the
//! server's wall clock) against this process's wall clock, the same clock.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use futures_util::StreamExt;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::Message;

const WARM_UP: Duration = Duration::from_secs(2);
const MEASURE: Duration = Duration::from_secs(6);

fn now_us() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_micros() as u64
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    sorted[((sorted.len() as f64 - 1.0) * p).round() as usize]
}

async fn health(address: &str) -> serde_json::Value {
    let mut stream = tokio::net::TcpStream::connect(address).await.unwrap();
    let request = format!("GET /api/health HTTP/1.1\r\nHost: {address}\r\nConnection: close\r\n\r\n");
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut response = String::new();
    stream.read_to_string(&mut response).await.unwrap();
    serde_json::from_str(response.split_once("\r\n\r\n").unwrap().1).unwrap()
}

async fn run(clients: usize) {
    let sessions = tempfile::tempdir().unwrap();
    let mut server = Command::new(env!("CARGO_BIN_EXE_tandem"))
        .args(["serve", "--bind", "127.0.0.1:0", "--sessions"])
        .arg(sessions.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let url = BufReader::new(server.stdout.take().unwrap()).lines().next().unwrap().unwrap();
    let address = url.trim_start_matches("http://").trim_end_matches('/').to_owned();

    let latencies = Arc::new(Mutex::new(Vec::new()));
    let measuring = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut tasks = Vec::new();
    for _ in 0..clients {
        let (mut socket, _) = tokio_tungstenite::connect_async(format!("ws://{address}/ws")).await.unwrap();
        let (latencies, measuring) = (latencies.clone(), measuring.clone());
        tasks.push(tokio::spawn(async move {
            while let Some(Ok(message)) = socket.next().await {
                let Message::Text(text) = message else { continue };
                let received = now_us();
                // Only the creation stamp is needed: find it without a full parse.
                let Some(at) = text.find("\"created_us\":") else { continue };
                let digits: String = text[at + 13..].chars().take_while(char::is_ascii_digit).collect();
                if let (Ok(created), true) =
                    (digits.parse::<u64>(), measuring.load(std::sync::atomic::Ordering::Relaxed))
                {
                    latencies.lock().unwrap().push((created, received.saturating_sub(created) as f64 / 1000.0));
                }
            }
        }));
    }
    tokio::time::sleep(WARM_UP).await;
    measuring.store(true, std::sync::atomic::Ordering::Relaxed);
    tokio::time::sleep(MEASURE).await;
    measuring.store(false, std::sync::atomic::Ordering::Relaxed);
    let lateness = health(&address).await["control_lateness_us"].clone();
    for task in tasks {
        task.abort();
    }
    let _ = server.kill();
    let _ = server.wait();

    // Per frame, the first and the last client to receive it: the gap is
    // the cost of the fan-out to every client.
    let samples = latencies.lock().unwrap().clone();
    let mut by_frame: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for &(created, latency) in &samples {
        by_frame.entry(created).or_default().push(latency);
    }
    let mut spreads: Vec<f64> = by_frame
        .values()
        .map(|l| l.iter().copied().fold(0.0, f64::max) - l.iter().copied().fold(f64::MAX, f64::min))
        .collect();
    spreads.sort_by(f64::total_cmp);
    let mut latencies: Vec<f64> = samples.iter().map(|&(_, latency)| latency).collect();
    latencies.sort_by(f64::total_cmp);
    let per_client_rate = latencies.len() as f64 / clients as f64 / MEASURE.as_secs_f64();
    println!(
        "{clients:>2} client(s): control period lateness p50 {} µs, p99 {} µs, max {} µs (over {} periods); \
         state latency p50 {:.3} ms, p99 {:.3} ms ({} frames, {per_client_rate:.1}/s per client; \
         first to last client p50 {:.3} ms)",
        lateness["p50"],
        lateness["p99"],
        lateness["max"],
        lateness["periods"],
        percentile(&latencies, 0.5),
        percentile(&latencies, 0.99),
        latencies.len(),
        percentile(&spreads, 0.5),
    );
}

/// What this machine allows at all: the control loop's own sleep-then-spin
/// wait at the same real-time priority, doing no work, for as long as one
/// measurement. The server's jitter cannot beat this.
fn machine_baseline() {
    use thread_priority::*;
    let measured = std::thread::spawn(|| {
        let policy = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
        let real_time = set_thread_priority_and_policy(
            thread_native_id(),
            ThreadPriority::Crossplatform(40.try_into().unwrap()),
            policy,
        )
        .is_ok();
        let (period, spin) = (Duration::from_millis(2), Duration::from_micros(300));
        let mut deadline = Instant::now();
        let mut lateness = Vec::new();
        while lateness.len() < (MEASURE.as_millis() / 2) as usize {
            deadline += period;
            if let Some(left) = deadline.checked_duration_since(Instant::now())
                && left > spin
            {
                std::thread::sleep(left - spin);
            }
            while Instant::now() < deadline {
                std::hint::spin_loop();
            }
            lateness.push(deadline.elapsed().as_micros() as f64);
        }
        lateness.sort_by(f64::total_cmp);
        (real_time, lateness)
    });
    let (real_time, lateness) = measured.join().unwrap();
    println!(
        "machine baseline (an idle 500 Hz loop, {}): lateness p50 {} µs, p99 {} µs, max {} µs",
        if real_time { "SCHED_FIFO" } else { "normal priority" },
        percentile(&lateness, 0.5),
        percentile(&lateness, 0.99),
        lateness.last().unwrap(),
    );
}

fn main() {
    machine_baseline();
    // `cargo bench` passes `--bench`; `cargo test --benches` passes nothing
    // useful either: this always runs the full benchmark.
    let runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    for clients in [1, 50] {
        runtime.block_on(run(clients));
    }
}
