//! Start-up and shutdown of `tandem serve`: the plant (simulated, or the
//! real cell behind node `tandem`), the recorder, the shared state, the
//! listener, and the stop on a signal, which holds the robot first.

use std::io::Write;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result};
use tandem_shared::protocol::{Notice, NoticeLevel, ThresholdRange};
use tandem_shared::robot::controller::System;
use tandem_shared::robot::real_cell::CommandInterface;
use tandem_shared::robot::workcell::Workcell;
use tandem_shared::session::topics::SessionConfig;

use super::args::ServeArgs;
use super::router::router;
use super::study_run::{self, StudyRun};
use super::study_tables;
use super::token::operator_token;
use super::{AppState, UI_BUNDLE, foxglove_live, guard, listen, sessions, tls, ws};
use crate::config::{load_ros_config, load_thresholds, load_workcell};
use crate::live::{Live, LiveConfig, Plant, SimPlant, WakeLatency};
use crate::record::{Parts, Recorder};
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
    let study_run = args.study.as_deref().map(StudyRun::open).transpose()?;
    // The plan says which system comes next; without one, the command line.
    let system = study_run.as_ref().and_then(StudyRun::next_system).unwrap_or(args.system);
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
        system,
        ..crate::record::session_config(&cell, thresholds)?
    };
    let (layout, trees) = (config.layout.clone(), config.trees.clone());
    // Its port is taken before anything starts (a recording, the plant).
    let mut foxglove =
        args.foxglove.map(|a| runtime.block_on(foxglove_live::FoxgloveLive::bind(a, &cell))).transpose()?;
    let parts = Parts {
        every_s: (args.session_part_s > 0.0).then_some(args.session_part_s),
        after_trial: args.study.is_some(),
    };
    let recorder = Recorder::start(args.sessions_dir(), &config, parts)?;
    let (plant, ros_stats) = start_plant(args, &cell, thresholds, system, ros.as_ref())?;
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
        sessions: args.sessions_dir().to_owned(),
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
        study_run,
        links: Default::default(),
        tables: Default::default(),
    });
    runtime.spawn(study_run::follow(state.clone(), state.live.subscribe()));
    runtime.spawn(study_tables::follow(state.clone(), state.recorder.parts_finished()));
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
    system: System,
    ros: Option<&RosConfig>,
) -> Result<StartedPlant> {
    let Some(ros) = ros else {
        let config = LiveConfig { cell: cell.clone(), thresholds, system, seed: args.seed };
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
    Ok((Box::new(RosPlant::new(cell, thresholds, system, bridge, start, interface)?), Some(stats)))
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
}
