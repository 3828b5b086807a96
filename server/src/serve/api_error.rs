//! The REST API's errors and its operator check, as axum types: a handler
//! returns `Result<_, ApiError>`, and takes an [`Operator`] when it needs
//! the operator token. Every error body has the websocket's shape, `{"ok":
//! false, "error": {"code", "message", ...}}` (docs/protocol.md).

use std::net::SocketAddr;
use std::sync::Arc;

use axum::Json;
use axum::extract::{ConnectInfo, FromRequestParts, MatchedPath};
use axum::http::StatusCode;
use axum::http::request::Parts;
use axum::response::{IntoResponse, Response};
use serde::Serialize;
use tandem_shared::protocol::{ErrorCode, ProtocolError};

use super::AppState;

/// An HTTP status and the protocol error that says why.
#[derive(Debug)]
pub struct ApiError {
    pub status: StatusCode,
    pub error: ProtocolError,
}

impl ApiError {
    pub fn new(status: StatusCode, code: ErrorCode, message: impl Into<String>) -> Self {
        ApiError { status, error: ProtocolError::new(code, message.into()) }
    }

    /// A request the server refuses as it is (400), with the refusal.
    pub fn bad_request(error: ProtocolError) -> Self {
        ApiError { status: StatusCode::BAD_REQUEST, error }
    }

    pub fn not_found(message: impl Into<String>) -> Self {
        ApiError::new(StatusCode::NOT_FOUND, ErrorCode::NotFound, message)
    }

    /// The server failed (a disk, a blocking task): 500, with the cause.
    pub fn internal(message: impl Into<String>) -> Self {
        ApiError::new(StatusCode::INTERNAL_SERVER_ERROR, ErrorCode::Internal, message)
    }
}

/// The body of every error reply.
#[derive(Serialize)]
struct ErrorBody<'a> {
    ok: bool,
    error: &'a ProtocolError,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.status, Json(ErrorBody { ok: false, error: &self.error })).into_response()
    }
}

/// The request carries the operator token (`Authorization: Bearer
/// <token>`); extracting it from one that does not answers 403, naming
/// the route.
pub struct Operator;

impl FromRequestParts<Arc<AppState>> for Operator {
    type Rejection = ApiError;

    async fn from_request_parts(parts: &mut Parts, state: &Arc<AppState>) -> Result<Self, ApiError> {
        let bearer = parts
            .headers
            .get(axum::http::header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "));
        if bearer.is_some_and(|token| state.token.matches(token)) {
            return Ok(Operator);
        }
        if bearer.is_some() {
            // A wrong token (not a missing one) is a failed sign-in.
            let peer = parts.extensions.get::<ConnectInfo<SocketAddr>>().map(|c| c.0.ip());
            if let Some(peer) = peer {
                let wait = state.failed_sign_ins.failed(peer, std::time::Instant::now(), "REST bearer");
                tokio::time::sleep(wait).await;
            }
        }
        let route = parts.extensions.get::<MatchedPath>().map_or_else(|| parts.uri.path(), |p| p.as_str());
        let message = format!("{} {route} needs the operator token: Authorization: Bearer <token>", parts.method);
        Err(ApiError::new(StatusCode::FORBIDDEN, ErrorCode::Forbidden, message))
    }
}
