//! The accept loop in front of the router: HTTP/1.1 connections (with
//! websocket upgrades) under three bounds that keep a flood of clients from
//! locking the operator out of the e-stop:
//! - at most `max_connections` open at once; the next is answered `503`
//!   with a one-line reason and closed, never queued;
//! - a request's headers must arrive within `header_timeout` (slowloris: a
//!   socket that sends half a header is closed when it runs out);
//! - a client that reads nothing for `send_timeout` while the server has
//!   bytes for it is closed (a slow reader of a large file, a websocket
//!   that stopped reading);
//! - a refusal costs no task: its 503 goes into the new socket's empty
//!   send buffer at once, and the socket closes;
//! - with TLS, the handshake must also finish within `header_timeout`;
//! - on stop, open connections finish their request and close, up to a
//!   deadline.
//!
//! axum's `serve` does the same loop without the first two; this is that
//! loop with hyper's own `header_read_timeout` and a semaphore.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use axum::Router;
use axum::extract::ConnectInfo;
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Semaphore, watch};
use tokio_rustls::TlsAcceptor;
use tower::ServiceExt;

/// What bounds the connections.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    pub max_connections: usize,
    pub header_timeout: Duration,
    pub send_timeout: Duration,
    /// The kernel send buffer of each connection (bytes).
    pub send_buffer_bytes: usize,
}

/// Serves `app` on `listener` (over TLS with `tls`) until `stop`, then
/// gives open connections `drain` to finish.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: Limits,
    tls: Option<TlsAcceptor>,
    stop: impl Future<Output = ()>,
    drain: Duration,
) -> std::io::Result<()> {
    let permits = Arc::new(Semaphore::new(limits.max_connections));
    let (stopping, stopped) = watch::channel(false);
    tokio::pin!(stop);
    loop {
        let (tcp, peer) = tokio::select! {
            accepted = listener.accept() => match accepted {
                Ok(connection) => connection,
                Err(e) => {
                    // Out of descriptors, or a connection reset before it
                    // was taken: wait a moment rather than spin.
                    tracing::warn!("accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            () = &mut stop => break,
        };
        // Small kernel buffers: a client that stops reading pushes back on
        // its writer within a fraction of a second (see SEND_BUFFER_BYTES).
        let _ = tcp.set_nodelay(true);
        let _ = socket2::SockRef::from(&tcp).set_send_buffer_size(limits.send_buffer_bytes);
        let Ok(permit) = permits.clone().try_acquire_owned() else {
            refuse(tcp, peer, limits.max_connections);
            continue;
        };
        let mut tcp = tokio_io_timeout::TimeoutStream::new(tcp);
        tcp.set_write_timeout(Some(limits.send_timeout));
        let (app, stopped, tls) = (app.clone(), stopped.clone(), tls.clone());
        tokio::spawn(async move {
            let tcp = Box::pin(tcp);
            match tls {
                None => connection(tcp, peer, app, limits, stopped).await,
                Some(tls) => match tokio::time::timeout(limits.header_timeout, tls.accept(tcp)).await {
                    Ok(Ok(stream)) => connection(stream, peer, app, limits, stopped).await,
                    Ok(Err(e)) => tracing::debug!(%peer, "TLS handshake failed: {e}"),
                    Err(_) => tracing::debug!(%peer, "TLS handshake not done within the header timeout"),
                },
            }
            drop(permit);
        });
    }
    let _ = stopping.send(true);
    // Every permit back: every connection closed.
    let all = u32::try_from(limits.max_connections).unwrap_or(u32::MAX);
    if tokio::time::timeout(drain, permits.acquire_many(all)).await.is_err() {
        tracing::warn!("connections still open after {drain:?}: closed");
    }
    Ok(())
}

/// One connection, over TCP or TLS, until it closes or the server stops
/// (then its request finishes first).
async fn connection<S>(io: S, peer: SocketAddr, app: Router, limits: Limits, mut stopped: watch::Receiver<bool>)
where
    S: tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
{
    let service = hyper::service::service_fn(move |mut request: hyper::Request<Incoming>| {
        request.extensions_mut().insert(ConnectInfo(peer));
        let app = app.clone();
        async move { app.oneshot(request.map(axum::body::Body::new)).await }
    });
    let connection = hyper::server::conn::http1::Builder::new()
        .timer(TokioTimer::new())
        .header_read_timeout(limits.header_timeout)
        // What hyper holds per connection, read and write: a client that
        // stops reading pins at most this (default ~400 KiB).
        .max_buf_size(MAX_BUF_BYTES)
        .serve_connection(TokioIo::new(io), service)
        .with_upgrades();
    tokio::pin!(connection);
    let stop = async move {
        let _ = stopped.wait_for(|s| *s).await;
    };
    tokio::select! {
        _ = connection.as_mut() => {}
        () = stop => {
            connection.as_mut().graceful_shutdown();
            let _ = connection.await;
        }
    }
}

/// hyper's buffer per connection (bytes): a request header, and the part
/// of a response the client has not taken yet.
const MAX_BUF_BYTES: usize = 64 << 10;

/// `503` and close, for a connection over the cap: written without
/// waiting (a new socket's send buffer takes it whole; if not, the client
/// gets the close alone), so a flood of refusals holds nothing.
fn refuse(tcp: TcpStream, peer: SocketAddr, cap: usize) {
    tracing::warn!(%peer, "refused a connection: {cap} are open (--max-connections)");
    let body = format!("the server has {cap} connections open, its limit (--max-connections); try again later\n");
    let response = format!(
        "HTTP/1.1 503 Service Unavailable\r\ncontent-type: text/plain\r\ncontent-length: {}\r\nconnection: close\r\nretry-after: 1\r\n\r\n{body}",
        body.len()
    );
    let _ = tcp.try_write(response.as_bytes());
}
