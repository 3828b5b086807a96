//! The recorded sessions: list, metadata, the file itself (with HTTP range
//! requests, so that the browser can read parts of a large one), and delete
//! (operator only; never the session being recorded).

use std::path::PathBuf;
use std::sync::Arc;

use axum::Json;
use axum::extract::{Path, Request, State};
use axum::http::{HeaderMap, StatusCode};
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

/// The .mcap file; `Range` requests get `206 Partial Content`.
pub async fn file(State(state): State<Arc<AppState>>, Path(id): Path<String>, request: Request) -> Response {
    match session_file(&state, &id) {
        Ok(path) => ServeFile::new(path).oneshot(request).await.into_response(),
        Err(response) => response,
    }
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
