//! The REST API: health, configuration and thresholds. Changes need the
//! operator token as `Authorization: Bearer <token>`.

use std::net::SocketAddr;
use std::sync::Arc;

use axum::Json;
use axum::extract::{ConnectInfo, State};
use axum::http::StatusCode;
use axum::response::{Html, IntoResponse, Response};
use serde_json::json;
use tandem_shared::Thresholds;
use tandem_shared::flow::thresholds::ThresholdsPatch;
use tandem_shared::protocol::{ErrorCode, ProtocolError};

use super::AppState;
use super::api_error::{ApiError, Operator};
use crate::live::{Command, unix_now_us};

/// A frame older than this means the control loop has stopped publishing.
const FRAME_AGE_LIMIT_MS: f64 = 200.0;

/// 200 while the control loop runs and publishes; 503, with the reason,
/// when it has faulted or died, or its newest frame is older than 200 ms
/// (unless the simulation is paused, which publishes nothing by design).
pub async fn health(State(state): State<Arc<AppState>>) -> Response {
    let frame = state.live.latest();
    let lateness = state.live.timing().summary();
    let frame_age_ms = frame.as_ref().map(|f| unix_now_us().saturating_sub(f.created_us) as f64 / 1e3);
    let paused = state.simulated() && state.live.paused();
    let node_failure = state.ros.as_ref().and_then(|ros| ros.failure.load_full());
    // A fault of Tandem's own comes with the time it struck.
    let failure = state.live.fault().or(node_failure);
    let problem = if let Some(failure) = &failure {
        Some(failure.reason.clone())
    } else if !state.live.running() {
        Some("the control loop is not running".to_owned())
    } else {
        frame_age_ms
            .filter(|age| *age > FRAME_AGE_LIMIT_MS && !paused)
            .map(|age| format!("the newest state frame is {age:.0} ms old (limit {FRAME_AGE_LIMIT_MS:.0} ms)"))
    };
    let status = match (&problem, &frame) {
        (Some(_), _) => "failing",
        (None, None) => "starting",
        (None, Some(_)) => "ok",
    };
    let body = json!({
        "status": status,
        "problem": problem,
        "problem_since_unix_s": failure.map(|f| f.at_unix_us as f64 * 1e-6),
        "t": frame.as_ref().map(|f| f.t),
        "frame_age_ms": frame_age_ms,
        "paused": paused,
        "estopped": frame.as_ref().is_some_and(|f| f.estopped),
        "uptime_s": state.started.elapsed().as_secs_f64(),
        // How late the last ~8 s of 500 Hz control periods started (µs).
        "control_lateness_us": {
            "periods": lateness.count,
            "p50": lateness.p50,
            "p99": lateness.p99,
            "max": lateness.max,
        },
        // Messages the control thread's outbox lost (0 unless a relay stall).
        "outbox_lost": state.live.outbox_lost(),
        // Log lines dropped: the control thread's lock-free log's, and the
        // stderr writer's (stderr blocked).
        "log_lines_lost": crate::rtlog::lost() + crate::rtlog::stderr_lost(),
        "recording": state.recorder.status(),
        // With --foxglove: its address, clients and the frames it skipped.
        "foxglove": state.foxglove.lock().ok().and_then(|f| f.as_ref().map(|f| f.status())),
    });
    let code = if problem.is_some() { StatusCode::SERVICE_UNAVAILABLE } else { StatusCode::OK };
    (code, Json(body)).into_response()
}

/// Test builds: `POST /api/faults/{control_panic|node_failure}` (operator
/// token) injects a fault, so that the tests can check that it holds.
#[cfg(feature = "fault-injection")]
pub async fn inject_fault(
    State(state): State<Arc<AppState>>,
    _: Operator,
    axum::extract::Path(kind): axum::extract::Path<String>,
) -> Result<Json<serde_json::Value>, ApiError> {
    use crate::live::Fault;
    let fault = match kind.as_str() {
        "control_panic" => Fault::ControlPanic,
        "node_failure" => Fault::NodeFailure,
        other => return Err(ApiError::not_found(format!("no fault {other:?}: control_panic or node_failure"))),
    };
    state.live.command_async(Command::InjectFault(fault)).await.map_err(ApiError::bad_request)?;
    Ok(Json(json!({ "ok": true })))
}

/// With `--ros`: the node's message counts, and the time from a
/// wrench's stamp to the command computed with it. 404 in simulation.
pub async fn ros(State(state): State<Arc<AppState>>) -> Result<Json<serde_json::Value>, ApiError> {
    let stats = state.ros.as_ref().ok_or_else(|| {
        ApiError::not_found("no ROS 2 bridge: this server runs the simulated workcell (start it with --ros)")
    })?;
    Ok(Json(stats.to_json()))
}

pub async fn config(State(state): State<Arc<AppState>>) -> Json<serde_json::Value> {
    Json(json!({
        "simulated": state.simulated(),
        "workcell": state.cell,
        "trees": state.trees,
        "thresholds": state.live.thresholds(),
        "threshold_ranges": state.threshold_ranges,
    }))
}

pub async fn get_thresholds(State(state): State<Arc<AppState>>) -> Json<Thresholds> {
    Json(state.live.thresholds())
}

/// A patch of the thresholds (only the fields given change); the
/// thresholds in force after it.
pub async fn put_thresholds(
    State(state): State<Arc<AppState>>,
    _: Operator,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    body: String,
) -> Result<Json<Thresholds>, ApiError> {
    let patch: ThresholdsPatch = serde_json::from_str(&body)
        .map_err(|e| ApiError::bad_request(ProtocolError::new(ErrorCode::BadField, e.to_string())))?;
    state
        .live
        .command_async(Command::SetThresholds { patch, by: format!("operator@{peer} (REST)") })
        .await
        .map_err(ApiError::bad_request)?;
    Ok(Json(state.live.thresholds()))
}

/// The UI folder has no `index.html`: say how to build it.
/// The page, once the bundle it loads is there.
pub async fn index(State(state): State<Arc<AppState>>) -> Result<Response, ApiError> {
    if !ui_built(&state) {
        return Ok(no_ui().await);
    }
    let page = tokio::fs::read_to_string(state.ui.join("index.html"))
        .await
        .map_err(|e| ApiError::internal(format!("cannot read the UI's index.html: {e}")))?;
    Ok(Html(page).into_response())
}

/// A path no route and no file of the UI answers: 404, or the page that
/// says how to build the UI when it is not built.
pub async fn not_found(State(state): State<Arc<AppState>>) -> Response {
    if ui_built(&state) { (StatusCode::NOT_FOUND, "no such page or file\n").into_response() } else { no_ui().await }
}

/// Whether `scripts/build-web.sh` has built the UI's bundle.
fn ui_built(state: &AppState) -> bool {
    state.ui.join(super::UI_BUNDLE).exists()
}

pub async fn no_ui() -> Response {
    let page = "<!doctype html><title>Tandem</title><h1>The operator UI is not built</h1>\
                <p>The server runs: the API is at <code>/api/health</code> and <code>/ws</code>. \
                Build the Leptos UI into <code>static/pkg/</code> with <code>scripts/build-web.sh</code> \
                (`bash scripts/run.sh` does it), then reload.</p>";
    (StatusCode::SERVICE_UNAVAILABLE, Html(page)).into_response()
}
