//! `tandem serve`: the live system (the simulated workcell by default) with
//! its websocket API, REST API and the operator UI on one port.
//!
//! Data flow: [`crate::live::Live`] (its own 500 Hz thread) → this tokio
//! runtime → clients. Commands come back through one typed path:
//! [`tandem_shared::protocol::parse_client_message`] → role check →
//! `Live::command_async`.

mod api_error;
mod args;
mod foxglove_live;
mod guard;
mod listen;
mod questionnaire;
mod rest;
mod router;
mod sessions;
mod sign_in;
mod start;
mod study;
mod study_run;
mod study_tables;
mod tls;
mod token;
mod ws;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use tandem_shared::protocol::{Notice, NoticeLevel, Role, ThresholdRange, Trees, WorkcellLayout};
use tandem_shared::robot::workcell::Workcell;

pub use args::{ServeArgs, parse_system};
pub use start::run;
pub use token::{OperatorToken, generate_token};

use crate::live::Live;
use crate::record::Recorder;
use crate::ros::bridge::BridgeStats;

/// What every handler shares.
pub struct AppState {
    pub live: Live,
    pub recorder: Recorder,
    /// The folder of recorded sessions.
    pub sessions: PathBuf,
    /// Summaries of the files cut short, so that each is scanned once.
    pub inspected: crate::record::InspectCache,
    /// The permits for session ranges read whole (`sessions::file`).
    pub direct_ranges: Arc<tokio::sync::Semaphore>,
    pub token: OperatorToken,
    /// Failed sign-ins per address: logged, and slowed after a few.
    pub failed_sign_ins: sign_in::FailedSignIns,
    pub layout: WorkcellLayout,
    pub trees: Trees,
    pub threshold_ranges: Vec<ThresholdRange>,
    /// The names and origins requests may come with ([`guard`]).
    pub allowed: guard::Allowed,
    /// A websocket silent this long is closed.
    pub ws_idle_timeout: std::time::Duration,
    pub cell: Workcell,
    pub started: std::time::Instant,
    /// The newest state frame as JSON, made once and shared by every
    /// client's writer.
    pub frame_text: ws::FrameText,
    /// The operator UI's folder (`index.html`, `style.css`, `pkg/`).
    pub ui: PathBuf,
    /// With `--ros`: the node's traffic and latency counters.
    pub ros: Option<Arc<BridgeStats>>,
    /// With `--foxglove`: the Foxglove server (taken at shutdown).
    pub foxglove: std::sync::Mutex<Option<foxglove_live::FoxgloveLive>>,
    /// The study of the session being recorded, once set ([`study`]).
    pub study: std::sync::Mutex<Option<tandem_shared::protocol::study::StudyMessage>>,
    /// With `--study DIR`: the plan and where it stands ([`study_run`]).
    pub study_run: Option<study_run::StudyRun>,
    /// The questionnaires' open links ([`questionnaire`]; only with `--study`).
    pub links: questionnaire::Links,
    /// With `--study DIR`: the Study page's tables ([`study_tables`]).
    pub tables: study_tables::TablesFeed,
}

impl AppState {
    pub fn simulated(&self) -> bool {
        self.ros.is_none()
    }

    /// A command took effect: recorded in the session (`/tandem/actions`)
    /// and told to every client, with who sent it.
    pub fn note_action(&self, command: &'static str, detail: Option<String>, role: Role, peer: SocketAddr) {
        self.audit(command, detail.clone(), detail, role, peer);
    }

    /// As [`AppState::note_action`], for an action about a participant:
    /// the recording keeps `detail`, which names them, and every client is
    /// told only `told` (observers may not read who took part).
    pub fn note_participant_action(
        &self,
        command: &'static str,
        detail: String,
        told: String,
        role: Role,
        peer: SocketAddr,
    ) {
        self.audit(command, Some(detail), Some(told), role, peer);
    }

    fn audit(&self, command: &'static str, detail: Option<String>, told: Option<String>, role: Role, peer: SocketAddr) {
        let by = format!("{}@{peer}", role.as_str());
        tracing::info!(command, ?detail, %by, "command");
        let t = self.live.latest().map_or(0.0, |f| f.t);
        let action = crate::record::Action { t, command: command.into(), detail, by };
        let message = crate::record::Action { detail: told, ..action.clone() }.describe();
        self.recorder.handle().record(crate::record::Record::Action(action));
        let notify = self.live.notifier();
        notify(Notice { level: NoticeLevel::Info, code: Notice::ACTION.into(), message });
    }
}

/// The bundle `scripts/build-web.sh` writes; without it the page is a 503
/// that says how to build it.
pub const UI_BUNDLE: &str = "pkg/tandem_web_bg.wasm";
