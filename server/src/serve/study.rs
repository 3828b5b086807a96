//! Study bookkeeping over the network: the study a session belongs to
//! (participant, condition, trial) and the researchers' notes, from the
//! websocket (`set_study`, `note`) and REST (`PUT
//! /api/sessions/{id}/study`).
//!
//! None of it goes through the control loop: the web task that receives a
//! command records it (the recorder's queue never blocks) and tells every
//! client. A study set for the session being recorded goes into its file
//! (`/tandem/study`, then its index); one corrected after the fact goes
//! into the session's sidecar (`record::StudySidecar`), which the list
//! reads first.

use std::net::SocketAddr;
use std::sync::Arc;

use axum::Json;
use axum::extract::{ConnectInfo, Path, State};
use tandem_shared::protocol::study::{Note, Study, StudyMessage};
use tandem_shared::protocol::{ErrorCode, ProtocolError};

use super::AppState;
use super::api_error::{ApiError, Operator};
use super::sessions::{blocking, session_file};
use crate::live::Published;
use crate::record::{Record, SessionInfo, StudyEdit, append_edit, read_sidecar, sidecar_path};

impl AppState {
    /// A failure mark's part, checked: a task region of the cell, or none.
    pub fn task_part(&self, part: Option<String>) -> Result<Option<String>, ProtocolError> {
        let Some(part) = part.map(|p| p.trim().to_owned()) else { return Ok(None) };
        let tasks: Vec<&str> = self.layout.regions.iter().filter(|r| r.is_task()).map(|r| r.name.as_str()).collect();
        if tasks.contains(&part.as_str()) {
            return Ok(Some(part));
        }
        Err(ProtocolError {
            code: ErrorCode::BadField,
            field: Some("part".into()),
            allowed: Some(tasks.join(", ")),
            message: format!("part \"{part}\" is no task region of the cell: expected one of {}", tasks.join(", ")),
        })
    }

    /// The study of the session being recorded, once set.
    pub fn study(&self) -> Option<StudyMessage> {
        self.study.lock().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Sets the study of the session being recorded (`session: None`) or
    /// corrects a recorded one's (by id; the one being recorded too).
    pub async fn set_study(&self, session: Option<String>, study: Study, by: String) -> Result<(), ApiError> {
        let study = study.checked().map_err(ApiError::bad_request)?;
        let recording = self.recorder.status().file;
        let path = match &session {
            Some(id) => Some(session_file(self, id)?),
            // A sidecar already corrects the session being recorded: the
            // newest word goes there too, or the list would show the older.
            None => recording.clone().filter(|p| sidecar_path(p).exists()),
        };
        if let Some(path) = path.clone() {
            let edit = StudyEdit { study: study.clone(), changed_by: by.clone(), changed_unix_ms: unix_ms() };
            blocking("cannot correct the session's study", move || append_edit(&path, edit)).await?;
        }
        if session.is_none() || (path.is_some() && path == recording) {
            let t = self.live.latest().map_or(0.0, |f| f.t);
            let message = StudyMessage { study, changed_by: by, t };
            tracing::info!(study = %message.study.describe(), by = %message.changed_by, "study set");
            *self.study.lock().unwrap_or_else(|e| e.into_inner()) = Some(message.clone());
            self.recorder.handle().record(Record::Study(message.clone()));
            self.live.announce(Published::Study(message));
        } else if let Some(id) = session {
            tracing::info!(session = %id, study = %study.describe(), %by, "study corrected");
        }
        Ok(())
    }

    /// Notes a moment of the session being recorded: at `t` (the sample
    /// time the operator saw when beginning the note), never later than
    /// the newest frame.
    pub fn add_note(&self, text: &str, t: Option<f64>, by: String) -> Result<Note, ProtocolError> {
        let text = Note::checked_text(text)?;
        let latest = self.live.latest().map_or(0.0, |f| f.t);
        let t = t.filter(|t| t.is_finite() && *t >= 0.0).map_or(latest, |t| t.min(latest));
        let note = Note { t, text, by };
        tracing::info!(t = note.t, text = %note.text, by = %note.by, "note");
        self.recorder.handle().record(Record::Note(note.clone()));
        self.live.announce(Published::Note(note.clone()));
        Ok(note)
    }

    /// `info` with the study in force: its sidecar's, else the session
    /// being recorded's as set, else as recorded in the file. A sidecar
    /// that cannot be read is logged and the recorded study shown.
    pub fn with_study(&self, mut info: SessionInfo, path: &std::path::Path, recording: bool) -> SessionInfo {
        match read_sidecar(path) {
            Ok(Some(sidecar)) => info.study = sidecar.current().cloned(),
            Ok(None) if recording => info.study = self.study().map(|m| m.study),
            Ok(None) => {}
            Err(e) => tracing::warn!("{e:#}: the list shows the study as recorded"),
        }
        info.study = info.study.filter(|s| !s.is_empty());
        info
    }
}

/// `PUT /api/sessions/{id}/study`: corrects the study a session belongs
/// to; answers with the session's summary as the list now shows it.
pub async fn put(
    State(state): State<Arc<AppState>>,
    _: Operator,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    Path(id): Path<String>,
    body: String,
) -> Result<Json<SessionInfo>, ApiError> {
    let study: Study = serde_json::from_str(&body)
        .map_err(|e| ApiError::bad_request(ProtocolError::new(ErrorCode::BadField, format!("a study: {e}"))))?;
    state.set_study(Some(id.clone()), study, format!("operator@{peer} (REST)")).await?;
    super::sessions::show(State(state), Path(id)).await
}

fn unix_ms() -> u64 {
    crate::live::unix_now_us() / 1_000
}
