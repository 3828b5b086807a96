//! `tandem serve`: the live system (the simulated workcell by default) with
//! its websocket API, REST API and the operator UI on one port.
//!
//! Data flow: [`crate::live::Live`] (its own 500 Hz thread) → this tokio
//! runtime → clients. Commands come back through one typed path:
//! [`tandem_shared::protocol::parse_client_message`] → role check →
//! `Live::command_async`.

mod api_error;
mod foxglove_live;
mod guard;
mod listen;
mod rest;
mod sessions;
mod sign_in;
mod study;
mod tls;
mod ws;

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result, anyhow};
use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::StatusCode;
use axum::routing::get;
use tandem_shared::protocol::{Notice, NoticeLevel, Role, ThresholdRange, Trees, WorkcellLayout};
use tandem_shared::robot::controller::System;
use tandem_shared::robot::real_cell::CommandInterface;
use tandem_shared::robot::workcell::Workcell;
use tandem_shared::session::topics::SessionConfig;
use tower_http::services::ServeDir;
use tower_http::timeout::{RequestBodyTimeoutLayer, TimeoutLayer};

use crate::config::{load_ros_config, load_thresholds, load_workcell};
use crate::live::{Live, LiveConfig, Plant, SimPlant, WakeLatency};
use crate::record::Recorder;
use crate::ros::RosConfig;
use crate::ros::bridge::{Bridge, BridgeStats, ControlOptions};
use crate::ros::plant::RosPlant;

/// Kernel send buffer of each connection (the kernel doubles it): about two
/// seconds of state frames, so a client that stops reading soon falls to
/// its bounded queue and is told what it dropped. Not smaller: with room for
/// a single loopback segment (64 KiB) in flight, the receiver's delayed ACK
/// stalls every large response (a session chunk for replay) by 40 ms at a
/// time; 32 KiB made a 768 KiB range take 45-180 ms, 128 KiB takes 1-3 ms.
const SEND_BUFFER_BYTES: usize = 128 * 1024;

#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    /// Run on the simulated workcell (the default).
    #[arg(long, conflicts_with = "ros")]
    pub sim: bool,
    /// Run a real UR5e and cameras over ROS 2 (node `tandem`; the config's
    /// `[ros]` table names the topics, domain and interfaces).
    #[arg(long)]
    pub ros: bool,
    /// With --ros: monitor a robot that something else commands; Tandem
    /// never publishes on the command topic.
    #[arg(long, requires = "ros")]
    pub no_control: bool,
    /// With --ros: activate the command controller through the controller
    /// manager if it is not active (STRICT, deactivating the trajectory
    /// controllers). Never by default: without it, resume is refused until
    /// someone activates it.
    #[arg(long, requires = "ros", conflicts_with = "no_control")]
    pub switch_controller: bool,
    /// Address to listen on; loopback unless told otherwise. Port 0 picks a free one.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// Workcell file (TOML); defaults to the paper's layout.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Thresholds (TOML); any left out keep the paper's values.
    #[arg(long, value_name = "T.toml")]
    pub thresholds: Option<PathBuf>,
    /// Seed of the simulated workcell.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where sessions are recorded, one MCAP file per run (and per part).
    #[arg(long, value_name = "DIR", default_value = "sessions")]
    pub sessions: PathBuf,
    /// A session goes on in a new file, its next part, after this much
    /// session time (s), so that no file grows without end; each part is a
    /// complete file, and the session list groups them. 0: one file.
    #[arg(long, value_name = "S", default_value_t = crate::record::PART_S, value_parser = part_seconds)]
    pub session_part_s: f64,
    /// The operator token (at least 8 characters); generated if none is
    /// given. An argument shows in `ps`: prefer `--operator-token-file` or
    /// the environment variable. A given token is never printed.
    #[arg(long, env = "TANDEM_OPERATOR_TOKEN", hide_env_values = true)]
    pub operator_token: Option<String>,
    /// A file whose first line is the operator token.
    #[arg(long, value_name = "FILE", conflicts_with = "operator_token")]
    pub operator_token_file: Option<PathBuf>,
    /// Serve HTTPS and WSS with this certificate chain (PEM, leaf first);
    /// needs `--tls-key`.
    #[arg(long, value_name = "CERT.pem", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// The private key of `--tls-cert` (PEM: PKCS#8, PKCS#1 or SEC1).
    #[arg(long, value_name = "KEY.pem", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Origins allowed besides the server's own (a browser's `Origin` on the
    /// websocket and on REST writes); their hosts are allowed as `Host`.
    #[arg(long = "allow-origin", value_name = "ORIGIN")]
    pub allowed_origins: Vec<String>,
    /// Host names this server answers to besides IP addresses and
    /// `localhost` (a reverse proxy's, the lab's DNS name); any other
    /// `Host` is refused, which stops DNS-rebinding pages.
    #[arg(long = "allow-host", value_name = "NAME")]
    pub allowed_hosts: Vec<String>,
    /// At most this many connections at once; the next is refused with 503
    /// (so a flood cannot hold every descriptor, and the UI gets in again as
    /// soon as one closes).
    #[arg(long, default_value_t = 256, value_parser = clap::value_parser!(u32).range(1..=65536))]
    pub max_connections: u32,
    /// A connection whose request headers have not all arrived this long
    /// after it opened (or after its last response) is closed (s).
    #[arg(long, default_value_t = 10.0, value_parser = positive_seconds)]
    pub header_timeout_s: f64,
    /// A connection whose client has read nothing for this long while the
    /// server has bytes for it is closed (s): a slow reader cannot hold a
    /// connection, and the cap, for ever.
    #[arg(long, default_value_t = 30.0, value_parser = positive_seconds)]
    pub send_timeout_s: f64,
    /// A websocket client silent this long is closed; the server pings every
    /// third of it, and browsers answer pings on their own (s).
    #[arg(long, default_value_t = 30.0, value_parser = positive_seconds)]
    pub ws_idle_timeout_s: f64,
    /// Let idle CPUs sleep deeply at all times. By default the server asks
    /// the kernel for zero wake-up latency around each state frame (PM QoS,
    /// as real-time setups do), so that frames reach clients sooner.
    #[arg(long)]
    pub allow_deep_idle: bool,
    /// Also serve the live cell to Foxglove (or Lichtblick) over its
    /// WebSocket protocol on this address, read-only (it has no sign-in:
    /// keep it on loopback, e.g. 127.0.0.1:8765). Off by default.
    #[arg(long, value_name = "ADDR")]
    pub foxglove: Option<SocketAddr>,
    /// Folder of the operator UI: `./static`, else the source tree's.
    #[arg(long, value_name = "DIR")]
    pub static_dir: Option<PathBuf>,
}

/// What every handler shares.
pub struct AppState {
    pub live: Live,
    pub recorder: Recorder,
    /// The folder of recorded sessions.
    pub sessions: PathBuf,
    /// Summaries of the files cut short, so that each is scanned once.
    pub inspected: crate::record::InspectCache,
    /// The permits for session ranges read whole (`sessions::file`).
    pub direct_ranges: Arc<tokio::sync::Semaphore>,
    pub token: OperatorToken,
    /// Failed sign-ins per address: logged, and slowed after a few.
    pub failed_sign_ins: sign_in::FailedSignIns,
    pub layout: WorkcellLayout,
    pub trees: Trees,
    pub threshold_ranges: Vec<ThresholdRange>,
    /// The names and origins requests may come with ([`guard`]).
    pub allowed: guard::Allowed,
    /// A websocket silent this long is closed.
    pub ws_idle_timeout: std::time::Duration,
    pub cell: Workcell,
    pub started: std::time::Instant,
    /// The newest state frame as JSON, made once and shared by every
    /// client's writer.
    pub frame_text: ws::FrameText,
    /// The operator UI's folder (`index.html`, `style.css`, `pkg/`).
    pub ui: PathBuf,
    /// With `--ros`: the node's traffic and latency counters.
    pub ros: Option<Arc<BridgeStats>>,
    /// With `--foxglove`: the Foxglove server (taken at shutdown).
    pub foxglove: std::sync::Mutex<Option<foxglove_live::FoxgloveLive>>,
    /// The study of the session being recorded, once set ([`study`]).
    pub study: std::sync::Mutex<Option<tandem_shared::protocol::study::StudyMessage>>,
}

impl AppState {
    pub fn simulated(&self) -> bool {
        self.ros.is_none()
    }

    /// A command took effect: recorded in the session (`/tandem/actions`)
    /// and told to every client, with who sent it.
    pub fn note_action(&self, command: &'static str, role: Role, peer: SocketAddr) {
        let by = format!("{}@{peer}", role.as_str());
        tracing::info!(command, %by, "command");
        let t = self.live.latest().map_or(0.0, |f| f.t);
        let action = crate::record::Action { t, command: command.into(), by };
        let message = action.describe();
        self.recorder.handle().record(crate::record::Record::Action(action));
        let notify = self.live.notifier();
        notify(Notice { level: NoticeLevel::Info, code: Notice::ACTION.into(), message });
    }
}

/// What a client (or a replay) draws of a workcell: its layout and trees,
/// in the robot base frame.
pub fn describe(cell: &Workcell) -> Result<(WorkcellLayout, Trees)> {
    let base = cell.in_base_frame();
    Ok((WorkcellLayout::of(&base), Trees::of(&base.region)?))
}

pub fn run(args: &ServeArgs) -> Result<()> {
    let cell = match &args.config {
        Some(path) => load_workcell(path)?,
        None => Workcell::default(),
    };
    let thresholds = load_thresholds(args.thresholds.as_deref())?;
    let token = operator_token(args)?;
    // Before anything starts (a recording, the plant): a bad key is an
    // error that leaves nothing behind.
    let tls = match (&args.tls_cert, &args.tls_key) {
        (Some(cert), Some(key)) => Some(tls::acceptor(cert, key)?),
        _ => None,
    };
    let runtime = tokio::runtime::Builder::new_multi_thread().enable_all().build()?;
    let ros = if args.ros { Some(load_ros_config(args.config.as_deref())?) } else { None };
    let config = SessionConfig {
        simulated: ros.is_none(),
        ros: ros.as_ref().map(|r| {
            serde_json::json!({
                "distro": r.distro.name(),
                "topics": serde_json::to_value(&r.topics).unwrap_or_default(),
                "control": !args.no_control,
            })
        }),
        seed: Some(args.seed),
        ..crate::record::session_config(&cell, thresholds)?
    };
    let (layout, trees) = (config.layout.clone(), config.trees.clone());
    // Its port is taken before anything starts (a recording, the plant).
    let mut foxglove =
        args.foxglove.map(|a| runtime.block_on(foxglove_live::FoxgloveLive::bind(a, &cell))).transpose()?;
    let part_s = (args.session_part_s > 0.0).then_some(args.session_part_s);
    let recorder = Recorder::start(&args.sessions, &config, part_s)?;
    let (plant, ros_stats) = start_plant(args, &cell, thresholds, ros.as_ref())?;
    let wake = if args.allow_deep_idle { WakeLatency::none() } else { WakeLatency::open() };
    let live = Live::start(plant, runtime.handle(), Some(recorder.handle()), wake)?;
    // The server's own stop listens first: a signal that came before its
    // listener would never be seen, and once signal-hook's handler is in,
    // SIGTERM no longer ends the process by itself.
    let stop = {
        let _runtime = runtime.enter();
        stop_signal().context("cannot watch SIGTERM/SIGINT")?
    };
    // A stop signal holds the robot within a control period, through a flag
    // the control thread polls: not through the runtime, which may be busy.
    for signal in [signal_hook::consts::SIGTERM, signal_hook::consts::SIGINT] {
        signal_hook::flag::register(signal, live.hold_flag()).context("cannot watch SIGTERM/SIGINT")?;
    }
    if let Some(foxglove) = &mut foxglove {
        let _runtime = runtime.enter();
        foxglove.follow(&live);
    }
    let notify = live.notifier();
    recorder.on_stop(move |message| {
        notify(Notice { level: NoticeLevel::Error, code: "recording_stopped".into(), message });
    });
    let state = Arc::new(AppState {
        live,
        recorder,
        sessions: args.sessions.clone(),
        inspected: Default::default(),
        direct_ranges: Arc::new(tokio::sync::Semaphore::new(sessions::DIRECT_IN_FLIGHT)),
        token,
        failed_sign_ins: Default::default(),
        layout,
        trees,
        threshold_ranges: ThresholdRange::all(),
        allowed: guard::Allowed::new(&args.allowed_hosts, &args.allowed_origins),
        ws_idle_timeout: std::time::Duration::from_secs_f64(args.ws_idle_timeout_s),
        cell,
        started: std::time::Instant::now(),
        frame_text: ws::FrameText::default(),
        ui: ui_folder(args.static_dir.as_deref()),
        ros: ros_stats,
        foxglove: std::sync::Mutex::new(foxglove),
        study: Default::default(),
    });
    runtime.block_on(serve(state, args, tls, stop))
}

/// A plant, and with `--ros` its node's counters.
type StartedPlant = (Box<dyn Plant>, Option<Arc<BridgeStats>>);

/// The simulated workcell, or (with `--ros`) the real one behind node
/// `tandem`, whose traffic counters `/api/ros` serves.
fn start_plant(
    args: &ServeArgs,
    cell: &Workcell,
    thresholds: tandem_shared::Thresholds,
    ros: Option<&RosConfig>,
) -> Result<StartedPlant> {
    let Some(ros) = ros else {
        let config = LiveConfig { cell: cell.clone(), thresholds, system: System::HitItvt, seed: args.seed };
        return Ok((Box::new(SimPlant::new(config)?), None));
    };
    let start = std::time::Instant::now();
    ros.validate()?;
    let control = (!args.no_control)
        .then_some(ControlOptions { interface: ros.command_interface, switch_controller: args.switch_controller });
    if ros.command_interface == CommandInterface::Velocity && control.is_some() {
        tracing::warn!(
            "ros.command_interface = \"velocity\": {} applies the last velocity until another arrives, so if \
             Tandem, its host or the link dies the arm keeps moving; the position interface holds instead",
            ros.controller()
        );
    }
    let interface = control.as_ref().map(|c| c.interface);
    let bridge = Bridge::start(ros, cell, start, control)?;
    let stats = bridge.stats();
    Ok((Box::new(RosPlant::new(cell, thresholds, bridge, start, interface)?), Some(stats)))
}

async fn serve(
    state: Arc<AppState>,
    args: &ServeArgs,
    tls: Option<tokio_rustls::TlsAcceptor>,
    stop: impl std::future::Future<Output = ()>,
) -> Result<()> {
    let listener =
        tokio::net::TcpListener::bind(args.bind).await.with_context(|| format!("cannot listen on {}", args.bind))?;
    let address = listener.local_addr()?;
    // The first line is the URL, so that scripts and tests can find the port.
    // A closed stdout (a script that read only the URL) is no reason to stop.
    let mut stdout = std::io::stdout().lock();
    let shown = if state.token.generated { state.token.secret.as_str() } else { "(given, not shown)" };
    let scheme = if tls.is_some() { "https" } else { "http" };
    let _ = writeln!(stdout, "{scheme}://{address}/").and_then(|()| writeln!(stdout, "operator token: {shown}"));
    let _ = stdout.flush();
    drop(stdout);
    let what = if state.simulated() { "the simulated workcell" } else { "the ROS 2 workcell" };
    tracing::info!(%address, "serving {what}");
    if let Some(warning) = exposure_warning(address).filter(|_| tls.is_none()) {
        tracing::warn!("{warning}");
    }
    let app = router(state.clone(), &state.ui);
    let limits = listen::Limits {
        max_connections: args.max_connections as usize,
        header_timeout: std::time::Duration::from_secs_f64(args.header_timeout_s),
        send_timeout: std::time::Duration::from_secs_f64(args.send_timeout_s),
        send_buffer_bytes: SEND_BUFFER_BYTES,
    };
    let estop_then_drain = async {
        stop.await;
        // The signal's flag has already held the robot (the control thread
        // polls it); the e-stop command makes sure, and the clients see it.
        // Then connections get DRAIN_DEADLINE to close.
        tracing::info!("stopping: the robot is held");
        let _ = state.live.command_async(crate::live::Command::Estop).await;
    };
    listen::serve(listener, app, limits, tls, estop_then_drain, DRAIN_DEADLINE).await?;
    wait_until_held(&state.live).await;
    // Open websockets still hold the state: stop through shared references.
    state.live.stop();
    state.live.relayed(std::time::Duration::from_secs(1)).await;
    let foxglove = state.foxglove.lock().ok().and_then(|mut f| f.take());
    if let Some(foxglove) = foxglove {
        foxglove.stop().await;
    }
    state.recorder.stop();
    Ok(())
}

/// Said at start when the server is reachable from other machines: it
/// speaks plain HTTP, so the token and every frame cross the network in
/// clear.
fn exposure_warning(address: SocketAddr) -> Option<String> {
    (!address.ip().is_loopback()).then(|| {
        format!(
            "listening on {address}, beyond this machine, without TLS: the operator token and every frame \
             cross the network in clear; bind 127.0.0.1, give --tls-cert and --tls-key, or put a TLS proxy in \
             front (and --allow-host its name)"
        )
    })
}

fn positive_seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && s > 0.0 && s <= 3600.0 => Ok(s),
        _ => Err(format!("{text} is not a time in (0, 3600] s")),
    }
}

/// `--session-part-s`: 0 (one file), or from a second (a chunk) to a week.
fn part_seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s == 0.0 || (s.is_finite() && (1.0..=604_800.0).contains(&s)) => Ok(s),
        _ => Err(format!("{text} is not 0 (one file) or a time in [1, 604800] s")),
    }
}

/// How long open connections (a download, a websocket) may delay the
/// stop once the robot is held.
const DRAIN_DEADLINE: std::time::Duration = std::time::Duration::from_secs(2);

/// Ctrl-C (SIGINT) or SIGTERM (what service managers send): listening
/// from the call on, so that a signal is not missed before the first poll.
fn stop_signal() -> std::io::Result<impl std::future::Future<Output = ()>> {
    use tokio::signal::unix::{SignalKind, signal};
    let mut term = signal(SignalKind::terminate())?;
    let mut interrupt = signal(SignalKind::interrupt())?;
    Ok(async move {
        tokio::select! {
            _ = interrupt.recv() => {}
            _ = term.recv() => {}
        }
    })
}

/// Waits (up to a second) for a frame that shows the robot held, and a
/// moment more for the clients' writers to send it.
async fn wait_until_held(live: &Live) {
    let held = |f: &tandem_shared::protocol::StateFrame| f.estopped && f.joints.velocity.iter().all(|v| *v == 0.0);
    let deadline = tokio::time::Instant::now() + std::time::Duration::from_secs(1);
    while !live.latest().is_some_and(|f| held(&f)) && tokio::time::Instant::now() < deadline {
        tokio::time::sleep(std::time::Duration::from_millis(5)).await;
    }
    tokio::time::sleep(std::time::Duration::from_millis(100)).await;
}

/// The bundle `scripts/build-web.sh` writes; without it the page is a 503
/// that says how to build it.
pub const UI_BUNDLE: &str = "pkg/tandem_web_bg.wasm";

/// Where the UI is served from, and a clear warning if it is not built.
fn ui_folder(given: Option<&std::path::Path>) -> PathBuf {
    let source_tree = PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/../static"));
    let folder = match given {
        Some(dir) => dir.to_owned(),
        None if std::path::Path::new("static").join(UI_BUNDLE).exists() => PathBuf::from("static"),
        None => source_tree,
    };
    if !folder.join(UI_BUNDLE).exists() {
        tracing::warn!(
            "the operator UI is not built ({} is missing): run scripts/build-web.sh; the API still runs",
            folder.join(UI_BUNDLE).display()
        );
    }
    folder
}

/// The largest request body read (a thresholds patch is under 1 KiB); the
/// limit applies before any handler, so before the operator check.
const MAX_BODY_BYTES: usize = 64 * 1024;
/// A body that trickles in slower than this is cut off.
const BODY_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);
/// A handler that has not answered by then answers 408 (a stuck disk, a
/// blocking task): the connection is not held forever.
const HANDLER_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(30);

fn router(state: Arc<AppState>, static_dir: &std::path::Path) -> Router {
    #[cfg(feature = "fault-injection")]
    let faults = Router::new().route("/api/faults/{kind}", axum::routing::post(rest::inject_fault));
    #[cfg(not(feature = "fault-injection"))]
    let faults = Router::new();
    Router::new()
        .merge(faults)
        .route("/ws", get(ws::upgrade))
        .route("/api/health", get(rest::health))
        .route("/api/config", get(rest::config))
        .route("/api/thresholds", get(rest::get_thresholds).put(rest::put_thresholds))
        .route("/api/ros", get(rest::ros))
        .route("/api/sessions", get(sessions::list))
        .route("/api/sessions/{id}", get(sessions::show).delete(sessions::delete))
        .route("/api/sessions/{id}/file", get(sessions::file))
        .route("/api/sessions/{id}/study", axum::routing::put(study::put))
        .route("/", get(rest::index))
        .route("/index.html", get(rest::index))
        // The bundle's files come precompressed (scripts/build-web.sh writes
        // `.br` and `.gz` beside them): no compression on the server's cores.
        .fallback_service(
            ServeDir::new(static_dir)
                .precompressed_br()
                .precompressed_gzip()
                .fallback(get(rest::not_found).with_state(state.clone())),
        )
        .layer(DefaultBodyLimit::max(MAX_BODY_BYTES))
        .layer(RequestBodyTimeoutLayer::new(BODY_TIMEOUT))
        .layer(TimeoutLayer::with_status_code(StatusCode::REQUEST_TIMEOUT, HANDLER_TIMEOUT))
        .layer(axum::middleware::from_fn_with_state(state.clone(), guard::check))
        .with_state(state)
}

/// The operator token, and whether Tandem drew it (then it is printed once,
/// for the person who started the server; a given one never is).
pub struct OperatorToken {
    pub secret: String,
    pub generated: bool,
}

impl OperatorToken {
    pub fn matches(&self, given: &str) -> bool {
        token_matches(&self.secret, given)
    }
}

/// From `--operator-token-file`, `--operator-token` or
/// `TANDEM_OPERATOR_TOKEN`, else drawn at random.
fn operator_token(args: &ServeArgs) -> Result<OperatorToken> {
    let given = match (&args.operator_token_file, &args.operator_token) {
        (Some(file), _) => {
            let text = std::fs::read_to_string(file)
                .with_context(|| format!("cannot read the operator token file {}", file.display()))?;
            Some(text.lines().next().unwrap_or("").trim().to_owned())
        }
        (None, given) => given.clone(),
    };
    match given {
        Some(secret) if secret.len() >= 8 => Ok(OperatorToken { secret, generated: false }),
        Some(_) => Err(anyhow!("the operator token must be at least 8 characters")),
        None => Ok(OperatorToken { secret: generate_token()?, generated: true }),
    }
}

fn generate_token() -> Result<String> {
    let mut bytes = [0u8; 16];
    getrandom::fill(&mut bytes).map_err(|e| anyhow!("cannot draw a random operator token: {e}"))?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

/// Compares tokens in time independent of where they differ.
pub fn token_matches(expected: &str, given: &str) -> bool {
    let (a, b) = (expected.as_bytes(), given.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_a_non_loopback_address_is_warned_about() {
        assert_eq!(exposure_warning("127.0.0.1:8080".parse().unwrap()), None);
        assert_eq!(exposure_warning("[::1]:8080".parse().unwrap()), None);
        let warning = exposure_warning("0.0.0.0:8080".parse().unwrap()).unwrap();
        assert!(warning.contains("without TLS"), "{warning}");
        assert!(exposure_warning("192.168.1.20:8080".parse().unwrap()).is_some());
    }

    #[test]
    fn timeouts_are_positive_and_bounded() {
        assert_eq!(positive_seconds("2.5"), Ok(2.5));
        for bad in ["0", "-1", "nan", "inf", "1e9", "soon"] {
            assert!(positive_seconds(bad).is_err(), "{bad}");
        }
    }
}
