//! Who may talk to the server: the `Host` of every request and the
//! `Origin` of every browser request that changes something.
//!
//! DNS rebinding is the attack this stops. A page on `evil.test` that makes
//! its name resolve to 127.0.0.1 becomes same-origin with this server: its
//! requests carry `Host: evil.test:PORT` and `Origin: http://evil.test:PORT`,
//! which agree with each other, so comparing the two proves nothing. The
//! name in `Host` is what the attacker cannot fake, so it must be one this
//! server answers to:
//! - an IP literal (`127.0.0.1:8080`, `[::1]:8080`, a LAN address): a page
//!   can only be on that origin if this server served it;
//! - `localhost`;
//! - a name given with `--allow-host` (a reverse proxy, the lab's DNS name),
//!   or the host of an `--allow-origin`.
//!
//! Then `Origin`, when a browser sends one, must be this server's own
//! (`http(s)://` + the checked `Host`) or an `--allow-origin`: on the
//! websocket, and on every REST request but `GET` and `HEAD`. Clients
//! without `Origin` (scripts, `curl`, tests) are not browsers and pass.

use std::net::IpAddr;
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{HeaderMap, Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use tandem_shared::protocol::ErrorCode;

use super::AppState;
use super::api_error::ApiError;

/// The names and origins this server answers to besides its own.
#[derive(Debug, Clone, Default)]
pub struct Allowed {
    /// Lower-case host names (no port).
    pub hosts: Vec<String>,
    /// Whole origins (`https://lab.example:8443`).
    pub origins: Vec<String>,
}

impl Allowed {
    pub fn new(hosts: &[String], origins: &[String]) -> Self {
        let mut allowed_hosts: Vec<String> = hosts.iter().map(|h| h.to_ascii_lowercase()).collect();
        allowed_hosts.extend(origins.iter().filter_map(|o| host_of_origin(o)));
        Allowed { hosts: allowed_hosts, origins: origins.to_vec() }
    }

    /// `Ok` when `host` (a `Host` header: name and optional port) names
    /// this server.
    pub fn check_host(&self, host: Option<&str>) -> Result<(), String> {
        let Some(host) = host else { return Err("the request has no Host header".into()) };
        let name = name_of_host(host).to_ascii_lowercase();
        if name.parse::<IpAddr>().is_ok() || name == "localhost" || self.hosts.contains(&name) {
            Ok(())
        } else {
            Err(format!(
                "Host {host} is not a name this server answers to (an IP address, localhost, or \
                 --allow-host {name}); this refusal stops DNS-rebinding pages"
            ))
        }
    }

    /// `Ok` when a browser's `Origin` (if any) is this server's own or allowed.
    pub fn check_origin(&self, headers: &HeaderMap) -> Result<(), String> {
        let Some(origin) = headers.get(header::ORIGIN).and_then(|v| v.to_str().ok()) else { return Ok(()) };
        let host = headers.get(header::HOST).and_then(|v| v.to_str().ok()).unwrap_or("");
        let own = [format!("http://{host}"), format!("https://{host}")];
        if own.iter().any(|o| o.eq_ignore_ascii_case(origin)) || self.origins.iter().any(|a| a == origin) {
            Ok(())
        } else {
            Err(format!("origin {origin} is not allowed; start the server with --allow-origin {origin} to allow it"))
        }
    }
}

/// The name part of a `Host` value: `[::1]:8080` → `::1`, `a.b:80` → `a.b`.
fn name_of_host(host: &str) -> &str {
    if let Some(rest) = host.strip_prefix('[') {
        return rest.split(']').next().unwrap_or(rest);
    }
    host.rsplit_once(':').map_or(host, |(name, _port)| name)
}

/// The host name of an origin (`https://lab.example:8443` → `lab.example`).
fn host_of_origin(origin: &str) -> Option<String> {
    let (_scheme, rest) = origin.split_once("://")?;
    Some(name_of_host(rest.trim_end_matches('/')).to_ascii_lowercase())
}

/// The middleware in front of every route: `Host` always, `Origin` on
/// requests that change something (the websocket checks its own).
pub async fn check(State(state): State<Arc<AppState>>, request: Request, next: Next) -> Response {
    let headers = request.headers();
    let host = headers.get(header::HOST).and_then(|v| v.to_str().ok()).or(request.uri().host());
    if let Err(message) = state.allowed.check_host(host) {
        tracing::warn!(host = host.unwrap_or(""), "refused a request: {message}");
        return ApiError::new(StatusCode::FORBIDDEN, ErrorCode::Forbidden, message).into_response();
    }
    let writes = !matches!(*request.method(), Method::GET | Method::HEAD | Method::OPTIONS);
    if writes && let Err(message) = state.allowed.check_origin(headers) {
        return ApiError::new(StatusCode::FORBIDDEN, ErrorCode::Forbidden, message).into_response();
    }
    next.run(request).await
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ip_literals_localhost_and_allowed_names_pass_other_names_do_not() {
        let allowed = Allowed::new(&["Lab.Example".into()], &["https://proxy.example:8443".into()]);
        for host in ["127.0.0.1:8080", "[::1]:8080", "10.1.2.3", "localhost:8080", "LOCALHOST", "lab.example:80"] {
            assert_eq!(allowed.check_host(Some(host)), Ok(()), "{host}");
        }
        assert_eq!(allowed.check_host(Some("proxy.example:8443")), Ok(()));
        for host in ["evil.test:8080", "127.0.0.1.evil.test", "localhost.evil.test:8080", "lab.example.evil:80"] {
            assert!(allowed.check_host(Some(host)).unwrap_err().contains("DNS-rebinding"), "{host}");
        }
        assert!(allowed.check_host(None).is_err());
    }

    #[test]
    fn an_origin_must_be_the_checked_host_or_allowed() {
        let allowed = Allowed::new(&[], &["https://proxy.example:8443".into()]);
        let headers = |host: &str, origin: Option<&str>| {
            let mut h = HeaderMap::new();
            h.insert(header::HOST, host.parse().unwrap());
            if let Some(o) = origin {
                h.insert(header::ORIGIN, o.parse().unwrap());
            }
            h
        };
        assert_eq!(allowed.check_origin(&headers("127.0.0.1:8080", None)), Ok(()));
        assert_eq!(allowed.check_origin(&headers("127.0.0.1:8080", Some("http://127.0.0.1:8080"))), Ok(()));
        assert_eq!(allowed.check_origin(&headers("127.0.0.1:8080", Some("https://proxy.example:8443"))), Ok(()));
        assert!(allowed.check_origin(&headers("127.0.0.1:8080", Some("http://evil.test:8080"))).is_err());
    }
}
