//! The recorded sessions: list, metadata, the file itself (with HTTP range
//! requests, so that the browser can read parts of a large one), and delete
//! (operator only; never the session being recorded).

use std::path::PathBuf;
use std::sync::Arc;

use axum::Json;
use axum::extract::{Path, Request, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::{IntoResponse, Response};
use tandem_shared::protocol::{ErrorCode, ProtocolError};
use tower::ServiceExt;
use tower_http::services::ServeFile;

use super::AppState;
use super::rest::{error, require_operator};
use crate::record::{SessionInfo, inspect, session_files};

/// The file of session `id`, which must be a plain name (no path).
fn session_file(state: &AppState, id: &str) -> Result<PathBuf, Response> {
    let plain = !id.is_empty() && id.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    let path = state.sessions.join(format!("{id}.mcap"));
    if plain && path.is_file() {
        return Ok(path);
    }
    let message = format!("no session '{id}' in {}", state.sessions.display());
    Err(error(StatusCode::NOT_FOUND, ProtocolError::new(ErrorCode::BadField, message)))
}

/// Every session, newest first.
pub async fn list(State(state): State<Arc<AppState>>) -> Response {
    let folder = state.sessions.clone();
    let found = tokio::task::spawn_blocking(move || -> std::io::Result<Vec<SessionInfo>> {
        Ok(session_files(&folder)?.iter().filter_map(|path| inspect(path).ok()).collect())
    })
    .await;
    match found {
        Ok(Ok(sessions)) => Json(sessions).into_response(),
        Ok(Err(e)) => (StatusCode::INTERNAL_SERVER_ERROR, format!("cannot list the sessions: {e}")).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
    }
}

pub async fn show(State(state): State<Arc<AppState>>, Path(id): Path<String>) -> Response {
    let path = match session_file(&state, &id) {
        Ok(path) => path,
        Err(response) => return response,
    };
    match tokio::task::spawn_blocking(move || inspect(&path)).await {
        Ok(Ok(info)) => Json(info).into_response(),
        Ok(Err(e)) => (StatusCode::INTERNAL_SERVER_ERROR, format!("{e:#}")).into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
    }
}

/// A single range up to this size is read in one blocking call; anything
/// else (the whole file, several ranges) streams through `ServeFile`.
const DIRECT_RANGE_MAX: u64 = 64 << 20;

/// The .mcap file; `Range` requests get `206 Partial Content`.
///
/// A replay's seeks are single ranges of one chunk (under a megabyte):
/// those are read with one `pread` on the blocking pool and sent whole.
/// `ServeFile` streams in 64 KiB reads, each a trip through the blocking
/// pool, which on a small machine running the control loop took 50-200 ms
/// per chunk instead of one or two.
pub async fn file(State(state): State<Arc<AppState>>, Path(id): Path<String>, request: Request) -> Response {
    let path = match session_file(&state, &id) {
        Ok(path) => path,
        Err(response) => return response,
    };
    let range = request.headers().get(header::RANGE).and_then(|r| r.to_str().ok()).map(str::to_owned);
    if let Some(range) = range {
        let direct = path.clone();
        match tokio::task::spawn_blocking(move || read_range(&direct, &range)).await {
            Ok(Some(response)) => return response,
            Ok(None) => {}
            Err(e) => return (StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response(),
        }
    }
    ServeFile::new(path).oneshot(request).await.into_response()
}

/// A single, small range of the file, or `None` to leave it to `ServeFile`.
fn read_range(path: &std::path::Path, range: &str) -> Option<Response> {
    use std::os::unix::fs::FileExt;
    let file = std::fs::File::open(path).ok()?;
    let size = file.metadata().ok()?.len();
    let unsatisfiable = || {
        let content_range = format!("bytes */{size}");
        (StatusCode::RANGE_NOT_SATISFIABLE, [(header::CONTENT_RANGE, content_range)]).into_response()
    };
    let ranges = match http_range_header::parse_range_header(range).map(|r| r.validate(size)) {
        Ok(Ok(ranges)) => ranges,
        _ => return Some(unsatisfiable()),
    };
    let [range] = ranges.as_slice() else { return None };
    let (start, end) = (*range.start(), *range.end());
    if end < start || end - start + 1 > DIRECT_RANGE_MAX {
        return None;
    }
    let mut bytes = vec![0u8; (end - start + 1) as usize];
    if file.read_exact_at(&mut bytes, start).is_err() {
        return Some(unsatisfiable());
    }
    let headers = [
        (header::CONTENT_TYPE, "application/octet-stream".to_owned()),
        (header::ACCEPT_RANGES, "bytes".to_owned()),
        (header::CONTENT_RANGE, format!("bytes {start}-{end}/{size}")),
    ];
    Some((StatusCode::PARTIAL_CONTENT, headers, bytes).into_response())
}

pub async fn delete(State(state): State<Arc<AppState>>, Path(id): Path<String>, headers: HeaderMap) -> Response {
    if let Err(refused) = require_operator(&state, &headers, "DELETE /api/sessions/{id}") {
        return refused;
    }
    let path = match session_file(&state, &id) {
        Ok(path) => path,
        Err(response) => return response,
    };
    if state.recorder.status().file.as_deref() == Some(path.as_path()) {
        let message = format!("session '{id}' is being recorded; it can be deleted once the server has stopped");
        return error(StatusCode::CONFLICT, ProtocolError::new(ErrorCode::Unavailable, message));
    }
    match tokio::fs::remove_file(&path).await {
        Ok(()) => StatusCode::NO_CONTENT.into_response(),
        Err(e) => (StatusCode::INTERNAL_SERVER_ERROR, format!("cannot delete {}: {e}", path.display())).into_response(),
    }
}
