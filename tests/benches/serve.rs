//! Benchmark of `tandem serve`: the control loop's period jitter (how late
//! each 2 ms period starts: p50/p99/max) and the latency of state frames
//! from their creation in the loop to their receipt by a client (p50/p99),
//! with 1 and with 50 clients connected. Targets: jitter p99 < 0.2 ms,
//! latency p99 < 2 ms with 50 clients.
//!
//! Run: `cargo bench -p tandem-server --bench serve`. It starts the real
//! server process on loopback; latency uses the frames' `created_us` (the
//! server's wall clock) against this machine's wall clock, at two points:
//! - **received**: when this benchmark's client has read and parsed the
//!   frame. All 50 clients share this process's one thread, so the last
//!   client's figure includes the reading of the other 49: a cost of
//!   putting 50 clients in one process on a 2-core machine, which 50
//!   browsers on their own machines would not pay.
//! - **at the socket**: the kernel's receive timestamp of the bytes
//!   (`SO_TIMESTAMPNS`): when the frame reached the client's socket,
//!   whatever this process was doing.
//!
//! The clients speak the websocket protocol themselves (a handshake, then
//! unmasked server frames), so that they read with `recvmsg` and get the
//! timestamp of each read.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use tokio::io::{AsyncReadExt, AsyncWriteExt, Interest};
use tokio::net::TcpStream;

const WARM_UP: Duration = Duration::from_secs(2);
const MEASURE: Duration = Duration::from_secs(6);

fn now_us() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).unwrap().as_micros() as u64
}

/// A websocket connection to `/ws`, past its handshake, with kernel receive
/// timestamps on; and whatever frame bytes came with the handshake.
async fn connect(address: &str) -> (TcpStream, Vec<u8>) {
    use std::os::fd::AsRawFd;
    let mut stream = TcpStream::connect(address).await.unwrap();
    let on: libc::c_int = 1;
    // SAFETY: a valid socket and a c_int option of the right size.
    let set = unsafe {
        libc::setsockopt(
            stream.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_TIMESTAMPNS,
            (&on as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    assert_eq!(set, 0, "SO_TIMESTAMPNS: {}", std::io::Error::last_os_error());
    let request = format!(
        "GET /ws HTTP/1.1\r\nHost: {address}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n\
         Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n\r\n"
    );
    stream.write_all(request.as_bytes()).await.unwrap();
    let mut response = Vec::new();
    let mut byte = [0u8; 4096];
    let end = loop {
        let n = stream.read(&mut byte).await.unwrap();
        assert!(n > 0, "the server closed during the handshake");
        response.extend_from_slice(&byte[..n]);
        if let Some(at) = response.windows(4).position(|w| w == b"\r\n\r\n") {
            break at + 4;
        }
    };
    assert!(response.starts_with(b"HTTP/1.1 101"), "{}", String::from_utf8_lossy(&response));
    let rest = response.split_off(end);
    (stream, rest)
}

/// One `recvmsg`: the bytes, and the kernel's receive time (µs since the
/// Unix epoch).
fn receive(fd: std::os::fd::RawFd, buffer: &mut [u8]) -> std::io::Result<(usize, Option<u64>)> {
    let mut iov = libc::iovec { iov_base: buffer.as_mut_ptr().cast(), iov_len: buffer.len() };
    let mut control = [0u8; 64];
    // SAFETY: msghdr is plain data; every pointer in it outlives the call.
    let mut message: libc::msghdr = unsafe { std::mem::zeroed() };
    message.msg_iov = &mut iov;
    message.msg_iovlen = 1;
    message.msg_control = control.as_mut_ptr().cast();
    message.msg_controllen = control.len() as _;
    // SAFETY: a valid socket and a msghdr set up above.
    let n = unsafe { libc::recvmsg(fd, &mut message, libc::MSG_DONTWAIT) };
    if n < 0 {
        return Err(std::io::Error::last_os_error());
    }
    let mut stamp = None;
    // SAFETY: the CMSG macros walk the control buffer the kernel filled.
    unsafe {
        let mut header = libc::CMSG_FIRSTHDR(&message);
        while !header.is_null() {
            if (*header).cmsg_level == libc::SOL_SOCKET && (*header).cmsg_type == libc::SCM_TIMESTAMPNS {
                let at: libc::timespec = std::ptr::read_unaligned(libc::CMSG_DATA(header).cast());
                stamp = Some(at.tv_sec as u64 * 1_000_000 + at.tv_nsec as u64 / 1000);
            }
            header = libc::CMSG_NXTHDR(&message, header);
        }
    }
    Ok((n as usize, stamp))
}

/// The complete server frames at the front of `buffer` (unmasked, as a
/// server sends them), taken off it.
fn frames(buffer: &mut Vec<u8>) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    loop {
        if buffer.len() < 2 {
            return out;
        }
        let (length, header) = match buffer[1] & 0x7f {
            126 if buffer.len() >= 4 => (u16::from_be_bytes([buffer[2], buffer[3]]) as usize, 4),
            127 if buffer.len() >= 10 => (u64::from_be_bytes(buffer[2..10].try_into().unwrap()) as usize, 10),
            126 | 127 => return out,
            n => (n as usize, 2),
        };
        if buffer.len() < header + length {
            return out;
        }
        let frame: Vec<u8> = buffer.drain(..header + length).skip(header).collect();
        out.push(frame);
    }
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
        let (stream, mut pending) = connect(&address).await;
        let (latencies, measuring) = (latencies.clone(), measuring.clone());
        tasks.push(tokio::spawn(async move {
            use std::os::fd::AsRawFd;
            let mut buffer = vec![0u8; 1 << 16];
            loop {
                if stream.readable().await.is_err() {
                    return;
                }
                let read = stream.try_io(Interest::READABLE, || receive(stream.as_raw_fd(), &mut buffer));
                let (n, at_socket) = match read {
                    Ok((0, _)) => return,
                    Ok(read) => read,
                    Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => continue,
                    Err(_) => return,
                };
                pending.extend_from_slice(&buffer[..n]);
                for frame in frames(&mut pending) {
                    let received = now_us();
                    let text = String::from_utf8_lossy(&frame);
                    // Only the creation stamp is needed: find it without a full parse.
                    let Some(at) = text.find("\"created_us\":") else { continue };
                    let digits: String = text[at + 13..].chars().take_while(char::is_ascii_digit).collect();
                    if let (Ok(created), true, Some(at_socket)) =
                        (digits.parse::<u64>(), measuring.load(std::sync::atomic::Ordering::Relaxed), at_socket)
                    {
                        let ms = |at: u64| at.saturating_sub(created) as f64 / 1000.0;
                        latencies.lock().unwrap().push((created, ms(received), ms(at_socket)));
                    }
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
    for &(created, latency, _) in &samples {
        by_frame.entry(created).or_default().push(latency);
    }
    let mut spreads: Vec<f64> = by_frame
        .values()
        .map(|l| l.iter().copied().fold(0.0, f64::max) - l.iter().copied().fold(f64::MAX, f64::min))
        .collect();
    spreads.sort_by(f64::total_cmp);
    let mut latencies: Vec<f64> = samples.iter().map(|&(_, latency, _)| latency).collect();
    latencies.sort_by(f64::total_cmp);
    let mut at_socket: Vec<f64> = samples.iter().map(|&(_, _, at)| at).collect();
    at_socket.sort_by(f64::total_cmp);
    let per_client_rate = latencies.len() as f64 / clients as f64 / MEASURE.as_secs_f64();
    println!(
        "{clients:>2} client(s): control period lateness p50 {} µs, p99 {} µs, max {} µs (over {} periods); \
         state latency received p50 {:.3} ms, p99 {:.3} ms, at the socket p50 {:.3} ms, p99 {:.3} ms \
         ({} frames, {per_client_rate:.1}/s per client; first to last client p50 {:.3} ms)",
        lateness["p50"],
        lateness["p99"],
        lateness["max"],
        lateness["periods"],
        percentile(&latencies, 0.5),
        percentile(&latencies, 0.99),
        percentile(&at_socket, 0.5),
        percentile(&at_socket, 0.99),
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
