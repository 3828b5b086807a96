//! The study's questionnaires over the network (`tandem serve --study`):
//! one-time links for the participants, and corrections by the operator.
//! The item bank, scoring and conventions are
//! `tandem_shared::study::questionnaire`'s; the answers file is
//! `crate::study::answers`'.
//!
//! - **A link** is a capability: `/q/<token>`, 128 random bits, made by an
//!   operator (`POST /api/study/links`) for one participant, one
//!   questionnaire and one block. It opens that questionnaire only, needs
//!   no token besides itself, reads nothing back (a form is never filled
//!   from earlier answers), and is spent by its first accepted submission.
//!   It expires after [`LINK_TTL`]. The server keeps only each token's
//!   SHA-256, in memory: a restart voids every open link, and the operator
//!   makes new ones.
//! - **A questionnaire already answered** for that participant and block
//!   gets no new link: an answer is changed by a correction, with its
//!   reason (`POST /api/study/answers`), so that every edit is kept.
//! - **The audit** (`/tandem/actions`) names the participant a link or a
//!   correction is for; the notice every client gets does not (observers
//!   may not read who took part).
//! - **Refusals:** an unknown link is 404, a spent or expired one 410, an
//!   answer off its item's scale or for an item the questionnaire does not
//!   show 400, a damaged answers file 500 naming its line; nothing is
//!   written by a refused request, and a refused submission does not spend
//!   its link.
//! - **The page** is HTML rendered here, a plain form that works without
//!   JavaScript on a tablet; `GET`/`POST /api/q/<token>` are the same for
//!   programs (JSON).

use std::collections::{BTreeMap, HashMap};
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::Json;
use axum::extract::{ConnectInfo, Path, State};
use axum::http::{StatusCode, header};
use axum::response::{Html, IntoResponse, Response};
use serde::{Deserialize, Serialize};
use sha2::Digest;
use tandem_shared::protocol::study::QuestionnaireLink;
use tandem_shared::protocol::{ErrorCode, ProtocolError, Role};
use tandem_shared::robot::controller::System;
use tandem_shared::study::questionnaire::{AnswerEntry, AnswerKey};

use super::AppState;
use super::api_error::{ApiError, Operator};
use super::study_run::StudyRun;
use crate::study::answers::{AppendError, append_answers};

/// How long a link stays open.
pub const LINK_TTL: Duration = Duration::from_secs(2 * 3600);

/// Who a link's answers are entered by.
pub const BY_LINK: &str = "participant (link)";

/// What a link opens (the body of `POST /api/study/links`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkFor {
    pub participant: String,
    pub questionnaire: String,
    /// The block's system; none for a presurvey.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub system: Option<System>,
}

struct Link {
    opens: LinkFor,
    expires_unix_ms: u64,
    spent: bool,
}

/// The open links, by their token's SHA-256, and the lock every append to
/// the answers file takes.
#[derive(Default)]
pub struct Links {
    links: Mutex<HashMap<[u8; 32], Link>>,
    writing: tokio::sync::Mutex<()>,
}

fn digest(token: &str) -> [u8; 32] {
    sha2::Sha256::digest(token.as_bytes()).into()
}

impl Links {
    fn lock(&self) -> std::sync::MutexGuard<'_, HashMap<[u8; 32], Link>> {
        self.links.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// What `token` opens now, or why it opens nothing.
    fn open(&self, token: &str, now_ms: u64) -> Result<LinkFor, ApiError> {
        match self.lock().get(&digest(token)) {
            None => Err(ApiError::not_found("this is no questionnaire link of this server")),
            Some(link) if link.spent => Err(gone("this questionnaire link has been used: it opens once")),
            Some(link) if link.expires_unix_ms <= now_ms => Err(gone("this questionnaire link has expired")),
            Some(link) => Ok(link.opens.clone()),
        }
    }
}

fn gone(message: &str) -> ApiError {
    ApiError::new(StatusCode::GONE, ErrorCode::Gone, message)
}

fn refused(message: impl Into<String>) -> ApiError {
    ApiError::bad_request(ProtocolError::new(ErrorCode::BadField, message.into()))
}

fn run(state: &AppState) -> Result<&StudyRun, ApiError> {
    state.study_run.as_ref().ok_or_else(|| {
        ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            ErrorCode::Unavailable,
            "questionnaires need a study: start tandem serve with --study DIR",
        )
    })
}

fn now_ms() -> u64 {
    crate::live::unix_now_us() / 1_000
}

impl AppState {
    /// A one-time link to a questionnaire (`POST /api/study/links`, the
    /// websocket's `questionnaire_link`); recorded in the audit.
    pub async fn questionnaire_link(
        &self,
        link: LinkFor,
        role: Role,
        peer: SocketAddr,
    ) -> Result<QuestionnaireLink, ApiError> {
        let run = run(self)?;
        run.plan.questionnaire_for(&link.participant, &link.questionnaire, link.system).map_err(refused)?;
        if run.answered(&link.participant, &link.questionnaire, link.system) {
            return Err(refused(format!(
                "{} has answered {}{} already: correct an answer with POST /api/study/answers",
                link.participant,
                link.questionnaire,
                link.system.map_or(String::new(), |s| format!(" after {}", s.label()))
            )));
        }
        let token = super::generate_token().map_err(|e| ApiError::internal(format!("{e:#}")))?;
        let expires_unix_ms = now_ms() + LINK_TTL.as_millis() as u64;
        self.links.lock().insert(digest(&token), Link { opens: link.clone(), expires_unix_ms, spent: false });
        let after = link.system.map_or(String::new(), |s| format!(" after {}", s.as_str()));
        let detail = format!("{} for {}{after}", link.questionnaire, link.participant);
        let told = format!("{}{after}", link.questionnaire);
        self.note_participant_action("questionnaire_link", detail, told, role, peer);
        Ok(QuestionnaireLink {
            participant: link.participant,
            questionnaire: link.questionnaire,
            system: link.system,
            path: format!("/q/{token}"),
            expires_unix_ms,
        })
    }
}

/// `POST /api/study/links`: a one-time link to a questionnaire.
pub async fn issue(
    State(state): State<Arc<AppState>>,
    _: Operator,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    Json(link): Json<LinkFor>,
) -> Result<(StatusCode, Json<QuestionnaireLink>), ApiError> {
    let link = state.questionnaire_link(link, Role::Operator, peer).await?;
    Ok((StatusCode::CREATED, Json(link)))
}

/// A questionnaire as a link opens it: its items under the block's system.
#[derive(Debug, Serialize)]
pub struct Opened {
    #[serde(flatten)]
    pub link: LinkFor,
    pub title: String,
    pub items: Vec<tandem_shared::study::questionnaire::Item>,
}

fn opened(run: &StudyRun, link: LinkFor) -> Result<Opened, ApiError> {
    let questionnaire = run
        .plan
        .questionnaire_for(&link.participant, &link.questionnaire, link.system)
        .map_err(|e| ApiError::internal(format!("the link no longer fits the plan: {e}")))?;
    let items = questionnaire.items_under(link.system).cloned().collect();
    Ok(Opened { link, title: questionnaire.title.clone(), items })
}

/// `GET /api/q/{token}`: what the link opens.
pub async fn show(State(state): State<Arc<AppState>>, Path(token): Path<String>) -> Result<Json<Opened>, ApiError> {
    let run = run(&state)?;
    let link = state.links.open(&token, now_ms())?;
    Ok(Json(opened(run, link)?))
}

/// A submission: each answered item's value.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Submission {
    pub answers: BTreeMap<String, i32>,
}

/// The answer to a submission.
#[derive(Debug, Serialize)]
pub struct Submitted {
    pub ok: bool,
    pub answered: usize,
}

/// `POST /api/q/{token}`: the participant's answers; spends the link.
pub async fn submit(
    State(state): State<Arc<AppState>>,
    Path(token): Path<String>,
    Json(submission): Json<Submission>,
) -> Result<Json<Submitted>, ApiError> {
    let answered = accept(&state, &token, submission.answers).await?;
    Ok(Json(Submitted { ok: true, answered }))
}

/// Checks and appends a link's answers, and spends it.
async fn accept(state: &AppState, token: &str, answers: BTreeMap<String, i32>) -> Result<usize, ApiError> {
    let run = run(state)?;
    let link = state.links.open(token, now_ms())?;
    let opened = opened(run, link.clone())?;
    if answers.is_empty() {
        return Err(refused("no item is answered"));
    }
    let unix_ms = now_ms();
    let mut entries = Vec::new();
    for (item, value) in answers {
        if !opened.items.iter().any(|i| i.id == item) {
            return Err(refused(format!("{} shows no item {item:?}", link.questionnaire)));
        }
        let key = AnswerKey {
            participant: link.participant.clone(),
            questionnaire: link.questionnaire.clone(),
            system: link.system,
            item,
        };
        entries.push(AnswerEntry { key, value, by: BY_LINK.into(), unix_ms, correction: None });
    }
    let _writing = state.links.writing.lock().await;
    // Spent by another submission while this one was checked?
    state.links.open(token, now_ms())?;
    append(state, run, entries.clone()).await?;
    if let Some(link) = state.links.lock().get_mut(&digest(token)) {
        link.spent = true;
    }
    if run.mark_answered(&link.participant, &link.questionnaire, link.system) {
        state.live.announce(crate::live::Published::StudyProgress(run.progress()));
    }
    tracing::info!(questionnaire = %link.questionnaire, participant = %link.participant, answered = entries.len(), "questionnaire answered");
    Ok(entries.len())
}

/// Appends `entries` to the study's answers: a refusal of the plan's is a
/// 400, a file that cannot be read or written a 500.
async fn append(state: &AppState, run: &StudyRun, entries: Vec<AnswerEntry>) -> Result<(), ApiError> {
    let (dir, plan) = (run.dir.clone(), run.plan.clone());
    let appended = tokio::task::spawn_blocking(move || append_answers(&dir, &plan, &entries)).await;
    match appended {
        Ok(Ok(())) => {}
        Ok(Err(AppendError::Refused(why))) => return Err(refused(why)),
        Ok(Err(AppendError::File(e))) => return Err(ApiError::internal(format!("cannot record the answers: {e:#}"))),
        Err(e) => return Err(ApiError::internal(format!("cannot record the answers: {e}"))),
    }
    state.tables.answers_written();
    Ok(())
}

/// A correction: the answer's new value, and why.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Correction {
    #[serde(flatten)]
    pub key: AnswerKey,
    pub value: i32,
    pub reason: String,
}

/// `POST /api/study/answers`: corrects one answer (appended, with the
/// operator and the reason; the earlier entries stay).
pub async fn correct(
    State(state): State<Arc<AppState>>,
    _: Operator,
    ConnectInfo(peer): ConnectInfo<SocketAddr>,
    Json(correction): Json<Correction>,
) -> Result<Json<Submitted>, ApiError> {
    let run = run(&state)?;
    if correction.reason.trim().is_empty() {
        return Err(refused("a correction needs its reason"));
    }
    let by = format!("{}@{peer}", Role::Operator.as_str());
    let after = correction.key.system.map_or(String::new(), |s| format!(" after {}", s.as_str()));
    let told = format!("{} {}{after}", correction.key.questionnaire, correction.key.item);
    let detail = format!(
        "{} {} of {}{after} to {}: {}",
        correction.key.questionnaire,
        correction.key.item,
        correction.key.participant,
        correction.value,
        correction.reason
    );
    let entry = AnswerEntry {
        key: correction.key,
        value: correction.value,
        by,
        unix_ms: now_ms(),
        correction: Some(correction.reason),
    };
    let _writing = state.links.writing.lock().await;
    append(&state, run, vec![entry]).await?;
    state.note_participant_action("correct_answer", detail, told, Role::Operator, peer);
    Ok(Json(Submitted { ok: true, answered: 1 }))
}

/// `GET /q/{token}`: the questionnaire's page.
pub async fn page(State(state): State<Arc<AppState>>, Path(token): Path<String>) -> Response {
    let opened = run(&state).and_then(|run| {
        let link = state.links.open(&token, now_ms())?;
        opened(run, link)
    });
    match opened {
        Ok(opened) => ([(header::CACHE_CONTROL, "no-store")], Html(form_page(&opened, &token))).into_response(),
        Err(e) => message_page(e.status, &e.error.message),
    }
}

/// `POST /q/{token}`: the page's form, sent.
pub async fn page_submit(
    State(state): State<Arc<AppState>>,
    Path(token): Path<String>,
    axum::Form(form): axum::Form<Vec<(String, String)>>,
) -> Response {
    let mut answers = BTreeMap::new();
    for (item, value) in form {
        let Ok(value) = value.parse::<i32>() else {
            return message_page(StatusCode::BAD_REQUEST, &format!("{item}: {value:?} is no value of the scale"));
        };
        answers.insert(item, value);
    }
    match accept(&state, &token, answers).await {
        Ok(n) => message_page(StatusCode::OK, &format!("Thank you: {n} answers recorded. You may close this page.")),
        Err(e) => message_page(e.status, &e.error.message),
    }
}

fn escape(text: &str) -> std::borrow::Cow<'_, str> {
    html_escape::encode_text(text)
}

fn document(title: &str, body: &str) -> String {
    format!(
        "<!doctype html><html lang=\"en\"><head><meta charset=\"utf-8\">\
         <meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">\
         <meta name=\"referrer\" content=\"same-origin\"><title>{}</title><style>{STYLE}</style></head>\
         <body><main>{body}</main></body></html>",
        escape(title)
    )
}

const STYLE: &str = "body{font-family:system-ui,sans-serif;margin:0;background:#f6f6f4;color:#222}\
main{max-width:44rem;margin:auto;padding:1rem}fieldset{border:1px solid #ccc;border-radius:6px;margin:0 0 1rem;\
background:#fff}legend{font-weight:600;padding:0 .3rem}.scale{display:flex;flex-wrap:wrap;gap:.4rem;align-items:center}\
.scale label{display:flex;flex-direction:column;align-items:center;min-width:2.2rem}.anchor{color:#555;font-size:.9rem}\
button{font-size:1.1rem;padding:.6rem 1.4rem}";

fn form_page(opened: &Opened, token: &str) -> String {
    let mut body =
        format!("<h1>{}</h1><p>Choose one answer per statement. You may leave any out.</p>", escape(&opened.title));
    body.push_str(&format!(
        "<form method=\"post\" action=\"/q/{}\">",
        html_escape::encode_double_quoted_attribute(token)
    ));
    for item in &opened.items {
        let id = html_escape::encode_double_quoted_attribute(&item.id);
        body.push_str(&format!(
            "<fieldset data-item=\"{id}\"><legend>{}</legend><div class=\"scale\"><span class=\"anchor\">{}</span>",
            escape(&item.text),
            escape(&item.low)
        ));
        for value in item.values() {
            body.push_str(&format!("<label><input type=\"radio\" name=\"{id}\" value=\"{value}\">{value}</label>"));
        }
        body.push_str(&format!("<span class=\"anchor\">{}</span></div></fieldset>", escape(&item.high)));
    }
    body.push_str("<button type=\"submit\">Send</button></form>");
    document(&opened.title, &body)
}

fn message_page(status: StatusCode, message: &str) -> Response {
    let body = format!("<p id=\"message\">{}</p>", escape(message));
    (status, [(header::CACHE_CONTROL, "no-store")], Html(document("Questionnaire", &body))).into_response()
}
