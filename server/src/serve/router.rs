//! The routes of `tandem serve`, and the limits every request meets before
//! a handler: the body's size and pace, the handler's time, and the Host and
//! Origin checks ([`super::guard`]).

use std::sync::Arc;

use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::http::StatusCode;
use axum::routing::{get, post};
use tower_http::services::ServeDir;
use tower_http::timeout::{RequestBodyTimeoutLayer, TimeoutLayer};

use super::{AppState, guard, questionnaire, rest, sessions, study, ws};

/// The largest request body read (a thresholds patch is under 1 KiB); the
/// limit applies before any handler, so before the operator check.
const MAX_BODY_BYTES: usize = 64 * 1024;
/// A body that trickles in slower than this is cut off.
const BODY_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);
/// A handler that has not answered by then answers 408 (a stuck disk, a
/// blocking task): the connection is not held forever.
const HANDLER_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(30);

pub(super) fn router(state: Arc<AppState>, static_dir: &std::path::Path) -> Router {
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
        .route("/api/study/links", post(questionnaire::issue))
        .route("/api/study/answers", post(questionnaire::correct))
        .route("/api/q/{token}", get(questionnaire::show).post(questionnaire::submit))
        .route("/q/{token}", get(questionnaire::page).post(questionnaire::page_submit))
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
