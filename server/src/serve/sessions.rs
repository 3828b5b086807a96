//! The recorded sessions: list, metadata, the file itself (with HTTP range
//! requests, so that the browser can read parts of a large one), and delete
//! (operator only; never the session being recorded). Correcting a
//! session's study is `super::study`'s.

use std::path::PathBuf;
use std::sync::Arc;

use axum::Json;
use axum::extract::{Path, Query, Request, State};
use axum::http::{StatusCode, header};
use axum::response::{IntoResponse, Response};
use tandem_shared::protocol::ErrorCode;
use tower::ServiceExt;
use tower_http::services::ServeFile;

use super::AppState;
use super::api_error::{ApiError, Operator};
use crate::record::live::LiveView;
use crate::record::{SessionInfo, is_plain_file, session_files};

/// The file of session `id`, which must be a plain name (no path; dots
/// only inside, as in `session-1.repaired`), and a regular file in the
/// sessions folder (a symlink is not followed).
pub(super) fn session_file(state: &AppState, id: &str) -> Result<PathBuf, ApiError> {
    let plain = !id.is_empty()
        && !id.starts_with('.')
        && !id.contains("..")
        && id.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'));
    let path = state.sessions.join(format!("{id}.mcap"));
    if plain && is_plain_file(&path) {
        return Ok(path);
    }
    Err(ApiError::not_found(format!("no session '{id}' in {}", state.sessions.display())))
}

/// Runs blocking file work on the blocking pool; its failure (or the
/// task's) is a 500 that says what failed.
pub(super) async fn blocking<T: Send + 'static>(
    what: &'static str,
    work: impl FnOnce() -> anyhow::Result<T> + Send + 'static,
) -> Result<T, ApiError> {
    match tokio::task::spawn_blocking(work).await {
        Ok(result) => result.map_err(|e| ApiError::internal(format!("{what}: {e:#}"))),
        Err(e) => Err(ApiError::internal(format!("{what}: {e}"))),
    }
}

/// The session being recorded, and its summary from the recorder's own
/// account; `None` when nothing is being recorded.
fn live_session(state: &AppState) -> Option<(PathBuf, SessionInfo)> {
    let status = state.recorder.status();
    Some((status.file.clone()?, status.session_info()?))
}

/// A session's summary without reading it whole: the live one from the
/// recorder (`live`, read once per request), a complete one from its
/// tail, one cut short scanned once.
fn summary_of(
    state: &AppState,
    live: &Option<(PathBuf, SessionInfo)>,
    path: &std::path::Path,
) -> anyhow::Result<SessionInfo> {
    Ok(match live {
        Some((file, info)) if file == path => state.with_study(info.clone(), path, true),
        _ => state.with_study(state.inspected.inspect(path)?, path, false),
    })
}

/// Every session file, newest first. The folder is read before the
/// recorder's status: a file listed is then either the one being recorded
/// or one the recorder has finished (a session that rolls over finishes a
/// part and begins the next while its status is held).
pub async fn list(State(state): State<Arc<AppState>>) -> Result<Json<Vec<SessionInfo>>, ApiError> {
    let sessions = blocking("cannot list the sessions", move || {
        let files = session_files(&state.sessions)?;
        let live = live_session(&state);
        Ok(files.iter().filter_map(|path| summary_of(&state, &live, path).ok()).collect())
    })
    .await?;
    Ok(Json(sessions))
}

pub async fn show(State(state): State<Arc<AppState>>, Path(id): Path<String>) -> Result<Json<SessionInfo>, ApiError> {
    let path = session_file(&state, &id)?;
    Ok(Json(blocking("cannot read the session", move || summary_of(&state, &live_session(&state), &path)).await?))
}

/// A single range up to this size is read in one blocking call; anything
/// else (the whole file, several ranges) streams through `ServeFile`.
/// Larger ranges stream, so a request holds at most this much memory.
const DIRECT_RANGE_MAX: u64 = 1 << 20;
/// At most this many ranges read whole are held at once, until their
/// clients have taken them (16 MiB in all; `AppState::direct_ranges`);
/// beyond it, ranges stream too, so slow readers cannot pin the
/// connection cap's worth of megabytes.
pub const DIRECT_IN_FLIGHT: usize = 16;
/// The most ranges one `Range` header may ask for.
const MAX_RANGES: usize = 8;

/// The .mcap file; `Range` requests get `206 Partial Content`.
///
/// A replay's seeks are single ranges of one chunk (under a megabyte):
/// those are read with one `pread` on the blocking pool and sent whole.
/// `ServeFile` streams in 64 KiB reads, each a trip through the blocking
/// pool, which on a small machine running the control loop took 50-200 ms
/// per chunk instead of one or two.
///
/// The session being recorded is served as its latest live view (the
/// chunks closed so far with a summary: `record::live`), or, with
/// `?size=N`, as the view of that size a reader opened a moment ago, so
/// that its requests read one consistent file. A complete file asked for
/// at another size than its own is refused the same way (412).
pub async fn file(
    State(state): State<Arc<AppState>>,
    Path(id): Path<String>,
    Query(query): Query<FileQuery>,
    request: Request,
) -> Result<Response, ApiError> {
    let path = session_file(&state, &id)?;
    let range = request.headers().get(header::RANGE).and_then(|r| r.to_str().ok()).map(str::to_owned);
    let recording = state.recorder.status();
    if recording.file.as_deref() == Some(path.as_path())
        && let Some(latest) = recording.views.latest()
    {
        let view = match query.size {
            None => latest.clone(),
            Some(size) => recording.views.of_size(size).cloned().ok_or_else(|| moved_on(&id, size))?,
        };
        let permit = state.direct_ranges.clone().try_acquire_owned().ok();
        return live_file(path, view, range.as_deref(), permit).await;
    }
    if let Some(size) = query.size {
        let actual = tokio::fs::metadata(&path).await.map(|m| m.len()).unwrap_or(0);
        if actual != size {
            return Err(moved_on(&id, size));
        }
    }
    if let (Some(range), Ok(permit)) = (range, state.direct_ranges.clone().try_acquire_owned()) {
        let direct = path.clone();
        if let Some(response) = blocking("cannot read the session", move || Ok(read_range(&direct, &range))).await? {
            // The permit goes with the body: it is returned when the
            // client has taken the bytes (or gone).
            return Ok(response.map(|body| axum::body::Body::new(Held { body, _permit: permit })));
        }
    }
    Ok(ServeFile::new(path).oneshot(request).await.into_response())
}

/// `?size=N`: the size of the file (or live view) the reader opened.
#[derive(Debug, serde::Deserialize)]
pub struct FileQuery {
    size: Option<u64>,
}

fn moved_on(id: &str, size: u64) -> ApiError {
    let message = format!(
        "session '{id}' is no longer {size} bytes long (a live view moves on with every chunk, and a few \
         seconds of them are kept): open it again"
    );
    ApiError::new(StatusCode::PRECONDITION_FAILED, ErrorCode::Unavailable, message)
}

/// A live view's block when no [`DIRECT_IN_FLIGHT`] permit is free.
const LIVE_BLOCK: u64 = 64 << 10;

/// Says that a session file is the live view of the session being
/// recorded: the page offers to follow it.
const LIVE: header::HeaderName = header::HeaderName::from_static("x-tandem-live");

/// A live view, or a range of it, streamed in blocks read as the client
/// takes them: the file below the view's data length, the summary made in
/// memory above it. Never cached: the next view differs. A block is
/// [`DIRECT_RANGE_MAX`] (a browser's run of chunks in one read) while the
/// response holds one of the [`DIRECT_IN_FLIGHT`] permits, and
/// [`LIVE_BLOCK`] otherwise, so that slow readers pin at most 16 MiB plus
/// 64 KiB each, as for the finished files.
async fn live_file(
    path: PathBuf,
    view: Arc<LiveView>,
    range: Option<&str>,
    permit: Option<tokio::sync::OwnedSemaphorePermit>,
) -> Result<Response, ApiError> {
    let size = view.size();
    let unsatisfiable = || {
        let content_range = format!("bytes */{size}");
        Ok((StatusCode::RANGE_NOT_SATISFIABLE, [(header::CONTENT_RANGE, content_range)]).into_response())
    };
    let (status, start, end) = match range {
        None => (StatusCode::OK, 0, size),
        Some(range) if range.contains(',') => return unsatisfiable(), // one range at a time
        Some(range) => match http_range_header::parse_range_header(range).map(|r| r.validate(size)) {
            Ok(Ok(ranges)) if ranges.len() == 1 => {
                (StatusCode::PARTIAL_CONTENT, *ranges[0].start(), *ranges[0].end() + 1)
            }
            _ => return unsatisfiable(),
        },
    };
    let file = Arc::new(
        std::fs::File::open(&path).map_err(|e| ApiError::internal(format!("cannot read {}: {e}", path.display())))?,
    );
    let block_len = if permit.is_some() { DIRECT_RANGE_MAX } else { LIVE_BLOCK };
    // The permit goes with the stream: it is returned when the body is sent or dropped.
    let blocks = futures_util::stream::unfold((start, permit), move |(at, permit)| {
        let (file, view) = (file.clone(), view.clone());
        async move {
            if at >= end {
                return None;
            }
            let to = end.min(at + block_len);
            let read = tokio::task::spawn_blocking(move || view.read(&file, at, to)).await;
            let block = match read {
                Ok(Ok(bytes)) => Ok(axum::body::Bytes::from(bytes)),
                Ok(Err(e)) => Err(std::io::Error::other(format!("{e:#}"))),
                Err(e) => Err(std::io::Error::other(e)),
            };
            // A failed read ends the body short: the client sees it cut.
            let next = if block.is_ok() { to } else { end };
            Some((block, (next, permit)))
        }
    });
    let body = axum::body::Body::from_stream(blocks);
    let headers = [
        (header::CONTENT_TYPE, "application/octet-stream".to_owned()),
        (header::ACCEPT_RANGES, "bytes".to_owned()),
        (header::CACHE_CONTROL, "no-store".to_owned()),
        (header::CONTENT_LENGTH, (end - start).to_string()),
        (LIVE, "1".to_owned()),
    ];
    Ok(match status {
        StatusCode::PARTIAL_CONTENT => {
            let content_range = [(header::CONTENT_RANGE, format!("bytes {start}-{}/{size}", end - 1))];
            (status, headers, content_range, body).into_response()
        }
        _ => (status, headers, body).into_response(),
    })
}

/// A body that holds a [`DIRECT_IN_FLIGHT`] permit until it is sent or
/// dropped.
struct Held {
    body: axum::body::Body,
    _permit: tokio::sync::OwnedSemaphorePermit,
}

impl http_body::Body for Held {
    type Data = axum::body::Bytes;
    type Error = axum::Error;

    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Result<http_body::Frame<Self::Data>, Self::Error>>> {
        std::pin::Pin::new(&mut self.body).poll_frame(cx)
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.body.size_hint()
    }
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
    // A browser asks for one range; a header of thousands is an attack on
    // the (quadratic) overlap check, refused before it is parsed.
    if range.matches(',').count() >= MAX_RANGES {
        return Some(unsatisfiable());
    }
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

pub async fn delete(
    State(state): State<Arc<AppState>>,
    _: Operator,
    Path(id): Path<String>,
) -> Result<StatusCode, ApiError> {
    let path = session_file(&state, &id)?;
    if state.recorder.status().file.as_deref() == Some(path.as_path()) {
        let message = format!("session '{id}' is being recorded; it can be deleted once the server has stopped");
        return Err(ApiError::new(StatusCode::CONFLICT, ErrorCode::Unavailable, message));
    }
    tokio::fs::remove_file(&path)
        .await
        .map_err(|e| ApiError::internal(format!("cannot delete {}: {e}", path.display())))?;
    // Its study corrections go with it (a sidecar alone would name nothing).
    let sidecar = crate::record::sidecar_path(&path);
    match tokio::fs::remove_file(&sidecar).await {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
            return Err(ApiError::internal(format!("deleted {}, but not {}: {e}", path.display(), sidecar.display())));
        }
        _ => {}
    }
    Ok(StatusCode::NO_CONTENT)
}
