//! A real `tandem serve` process on loopback, and a websocket client for it.

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio_tungstenite::tungstenite::Message;

/// One server at a time: each runs a 500 Hz control thread, and several at
/// once on a 2-core machine would measure the machine, not the server.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// A running server, killed when dropped.
pub struct Server {
    pub child: Child,
    pub address: String,
    pub token: String,
    /// Where this server records its session (a fresh folder, unless given).
    pub sessions: std::path::PathBuf,
    _sessions_dir: Option<tempfile::TempDir>,
    _turn: std::sync::MutexGuard<'static, ()>,
}

impl Server {
    pub fn start() -> Server {
        Server::start_with(&[])
    }

    /// With extra arguments for `tandem serve` (a free port unless `--bind`).
    pub fn start_with(args: &[&str]) -> Server {
        Server::start_with_stderr(args, Stdio::null())
    }

    /// Likewise, with the server's stderr going to `stderr`.
    pub fn start_with_stderr(args: &[&str], stderr: Stdio) -> Server {
        let turn = ONE_AT_A_TIME.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        // A study's folder is its sessions' folder.
        let (sessions_dir, sessions) = match args.iter().position(|a| *a == "--sessions" || *a == "--study") {
            Some(i) => (None, std::path::PathBuf::from(args[i + 1])),
            None => {
                let dir = tempfile::tempdir().unwrap();
                let path = dir.path().to_owned();
                (Some(dir), path)
            }
        };
        let mut child = Command::new(env!("CARGO_BIN_EXE_tandem"))
            .arg("serve")
            .args(if args.contains(&"--bind") { &[][..] } else { &["--bind", "127.0.0.1:0"][..] })
            .args(args)
            .args(if sessions_dir.is_some() { vec!["--sessions", sessions.to_str().unwrap()] } else { vec![] })
            .stdout(Stdio::piped())
            .stderr(stderr)
            .spawn()
            .expect("tandem serve starts");
        let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
        let url = lines.next().unwrap().unwrap();
        let token = lines.next().unwrap().unwrap().rsplit(' ').next().unwrap().to_owned();
        let address = url.trim_start_matches("http://").trim_start_matches("https://").trim_end_matches('/').to_owned();
        Server { child, address, token, sessions, _sessions_dir: sessions_dir, _turn: turn }
    }

    /// Signs in as the operator on a new websocket and runs the simulated
    /// workcell `factor` times faster than real time.
    pub async fn speed_up(&self, factor: f64) -> Client {
        let mut operator = self.connect().await;
        operator.next_of("hello").await;
        let reply = operator.command(serde_json::json!({"type": "auth", "id": 1, "token": self.token})).await;
        assert_eq!(reply["ok"], true, "{reply}");
        let speed = serde_json::json!({"type": "sim_control", "id": 2, "action": "speed", "factor": factor});
        let reply = operator.command(speed).await;
        assert_eq!(reply["ok"], true, "{reply}");
        operator
    }

    pub async fn connect(&self) -> Client {
        let (socket, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", self.address)).await.unwrap();
        Client { socket }
    }

    /// A client whose socket takes in almost nothing unread (4 KiB), so that
    /// the server's writer for it blocks within moments.
    pub async fn connect_tiny_buffer(&self) -> Client {
        let socket = tokio::net::TcpSocket::new_v4().unwrap();
        socket.set_recv_buffer_size(4096).unwrap();
        let stream = socket.connect(self.address.parse().unwrap()).await.unwrap();
        let stream = tokio_tungstenite::MaybeTlsStream::Plain(stream);
        let (socket, _) = tokio_tungstenite::client_async(format!("ws://{}/ws", self.address), stream).await.unwrap();
        Client { socket }
    }

    /// A plain HTTP/1.1 request; returns (status, body).
    pub async fn http(&self, method: &str, path: &str, headers: &[(&str, &str)], body: &str) -> (u16, String) {
        let (status, _, body) = self.http_bytes(method, path, headers, body).await;
        (status, String::from_utf8(body).expect("a text body"))
    }

    /// A plain HTTP/1.1 request; returns (status, response head, body bytes).
    pub async fn http_bytes(
        &self,
        method: &str,
        path: &str,
        headers: &[(&str, &str)],
        body: &str,
    ) -> (u16, String, Vec<u8>) {
        let mut stream = tokio::net::TcpStream::connect(&self.address).await.unwrap();
        let mut request = format!("{method} {path} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n", self.address);
        for (k, v) in headers {
            request += &format!("{k}: {v}\r\n");
        }
        request += &format!("Content-Length: {}\r\n\r\n{body}", body.len());
        stream.write_all(request.as_bytes()).await.unwrap();
        let mut response = Vec::new();
        stream.read_to_end(&mut response).await.unwrap();
        let split = response.windows(4).position(|w| w == b"\r\n\r\n").expect("a response head");
        let head = String::from_utf8(response[..split].to_vec()).unwrap();
        let status = head[9..12].parse().unwrap();
        (status, head, response[split + 4..].to_vec())
    }

    /// A request written as given (any `Host`, any headers); returns the
    /// status and the whole response as text.
    pub async fn http_raw(&self, request: &str) -> (u16, String) {
        let mut stream = tokio::net::TcpStream::connect(&self.address).await.unwrap();
        stream.write_all(request.as_bytes()).await.unwrap();
        let mut response = Vec::new();
        let _ = tokio::time::timeout(Duration::from_secs(5), stream.read_to_end(&mut response)).await;
        let text = String::from_utf8_lossy(&response).into_owned();
        let status = text.get(9..12).and_then(|s| s.parse().ok()).unwrap_or(0);
        (status, text)
    }

    /// Sends a signal (`INT`, `KILL`, ...) to the server process.
    pub fn signal(&self, name: &str) {
        let pid = self.child.id().to_string();
        assert!(Command::new("kill").args([&format!("-{name}"), &pid]).status().unwrap().success());
    }

    /// Waits (up to `within`) for the process to end; its exit status.
    pub fn wait_for_exit(&mut self, within: Duration) -> std::process::ExitStatus {
        let deadline = std::time::Instant::now() + within;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            assert!(std::time::Instant::now() < deadline, "the server did not exit within {within:?}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    pub fn rss_kib(&self) -> u64 {
        rss_kib(self.child.id())
    }

    /// The CPU time (user and system, s) the server's threads named `name`
    /// have used so far (`/proc/PID/task/*/stat`), e.g. `tandem-recorder`.
    #[allow(dead_code)] // the benchmarks' only
    pub fn thread_cpu_s(&self, name: &str) -> f64 {
        // SAFETY: sysconf reads a constant of the system.
        let ticks_per_s = unsafe { libc::sysconf(libc::_SC_CLK_TCK) } as f64;
        let tasks = std::fs::read_dir(format!("/proc/{}/task", self.child.id())).unwrap();
        let mut ticks = 0u64;
        for task in tasks {
            let stat = std::fs::read_to_string(task.unwrap().path().join("stat")).unwrap_or_default();
            // pid (comm) state ...: the fields after the name's closing
            // parenthesis, utime and stime the 12th and 13th of them.
            let Some((head, fields)) = stat.rsplit_once(") ") else { continue };
            if head.split_once(" (").map(|(_, comm)| comm) != Some(name) {
                continue;
            }
            let fields: Vec<&str> = fields.split_whitespace().collect();
            ticks += fields[11].parse::<u64>().unwrap() + fields[12].parse::<u64>().unwrap();
        }
        ticks as f64 / ticks_per_s
    }

    /// A thread that samples the server's resident memory every 10 ms
    /// until the handle is joined; the join gives the peak (KiB).
    pub fn watch_peak_rss(&self) -> PeakRss {
        let (pid, stop) = (self.child.id(), std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false)));
        let stopping = stop.clone();
        let thread = std::thread::spawn(move || {
            let mut peak = 0;
            while !stopping.load(std::sync::atomic::Ordering::Relaxed) {
                peak = peak.max(rss_kib(pid));
                std::thread::sleep(Duration::from_millis(10));
            }
            peak
        });
        PeakRss { stop, thread }
    }
}

fn rss_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    let line = status.lines().find(|l| l.starts_with("VmRSS:")).unwrap_or("VmRSS: 0 kB");
    line.split_whitespace().nth(1).unwrap().parse().unwrap()
}

/// See [`Server::watch_peak_rss`].
pub struct PeakRss {
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: std::thread::JoinHandle<u64>,
}

impl PeakRss {
    pub fn peak_kib(self) -> u64 {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        self.thread.join().unwrap()
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The longest [`Client::next_of`] waits.
pub const NEXT_OF_LIMIT: Duration = Duration::from_secs(120);

pub struct Client {
    pub socket: tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>,
}

impl Client {
    pub async fn next(&mut self) -> Value {
        loop {
            let message = tokio::time::timeout(Duration::from_secs(10), self.socket.next())
                .await
                .expect("a message within 10 s")
                .expect("the connection stays open")
                .unwrap();
            if let Message::Text(text) = message {
                return serde_json::from_str(&text).unwrap();
            }
        }
    }

    /// The next message of `kind`, skipping others; one that never comes
    /// fails the test within [`NEXT_OF_LIMIT`] (state frames would keep
    /// [`Client::next`] from ever timing out).
    pub async fn next_of(&mut self, kind: &str) -> Value {
        let deadline = tokio::time::Instant::now() + NEXT_OF_LIMIT;
        loop {
            let m = self.next().await;
            if m["type"] == kind {
                return m;
            }
            assert!(tokio::time::Instant::now() < deadline, "no {kind} message within {NEXT_OF_LIMIT:?}");
        }
    }

    pub async fn send(&mut self, message: Value) {
        self.socket.send(Message::Text(message.to_string().into())).await.unwrap();
    }

    pub async fn send_text(&mut self, text: String) {
        self.socket.send(Message::Text(text.into())).await.unwrap();
    }

    pub async fn command(&mut self, message: Value) -> Value {
        self.send(message).await;
        self.next_of("reply").await
    }
}
