//! `tandem serve`'s command line ([`ServeArgs`]) and its checked values.

use std::net::SocketAddr;
use std::path::PathBuf;

use tandem_shared::robot::controller::System;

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
    /// The study's system to start with: coexistence, cooperation, hit-it or
    /// hit-itvt (the paper's). An operator switches it with `set_system`.
    #[arg(long, default_value = "hit-itvt", value_parser = parse_system)]
    pub system: System,
    /// Run the study whose plan is DIR/study.toml (`tandem study new`):
    /// record into DIR, start with the system the plan has next, show
    /// where it stands, and offer its next step (`study_next`).
    #[arg(long, value_name = "DIR", conflicts_with_all = ["sessions", "system"])]
    pub study: Option<PathBuf>,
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

impl ServeArgs {
    /// The folder sessions are recorded in: the study's, with `--study`.
    pub fn sessions_dir(&self) -> &std::path::Path {
        self.study.as_deref().unwrap_or(&self.sessions)
    }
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

/// A system by its name, for the command line.
pub fn parse_system(name: &str) -> Result<System, String> {
    name.parse().map_err(|_| {
        let names: Vec<&str> = System::ALL.iter().map(|s| s.as_str()).collect();
        format!("expected one of {}", names.join(", "))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timeouts_are_positive_and_bounded() {
        assert_eq!(positive_seconds("2.5"), Ok(2.5));
        for bad in ["0", "-1", "nan", "inf", "1e9", "soon"] {
            assert!(positive_seconds(bad).is_err(), "{bad}");
        }
    }
}
