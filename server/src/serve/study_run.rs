//! `tandem serve --study DIR`: a study run through its plan. The server
//! records into the study's folder, starts with the system the plan has
//! next, tells every client where the plan stands (`study_progress`, in
//! `hello` and whenever a trial starts or ends), and takes the plan's next
//! step on one command (`study_next`).
//!
//! Where the plan stands is `tandem_shared::study::progress` over the
//! trials that ended: those the folder's sessions recorded when the server
//! started (`crate::study::recorded_trials`), then each one that ends here,
//! followed from the trial marks as the control loop publishes them. A
//! trial belongs to the system and the participant its start recorded, as
//! `tandem study status` reads them back from the recordings.
//!
//! `study_next` is three steps, each checked where it is carried out: the
//! system (only while the robot is held and no trial is open), the study
//! (participant, the system as condition, the trial within its block), the
//! trial's start. A refusal names the step; the steps before it stand (a
//! system set is recorded as one), and the next `study_next` takes up
//! where it left off.

use std::collections::BTreeSet;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::Result;
use tandem_shared::protocol::study::{Study, StudyProgress};
use tandem_shared::protocol::trial::Mark;
use tandem_shared::protocol::{ProtocolError, Role};
use tandem_shared::robot::controller::System;
use tandem_shared::study::plan::Plan;
use tandem_shared::study::progress::{EndedTrial, Progress};
use tokio::sync::broadcast::{self, error::RecvError};

use super::AppState;
use crate::live::{Command, Published};

/// A study's plan and the trials that ended in it.
pub struct StudyRun {
    pub plan: Plan,
    /// The study's folder.
    pub dir: PathBuf,
    /// The questionnaires answered: participant, questionnaire, block.
    answered: Mutex<BTreeSet<Answered>>,
    log: Mutex<TrialLog>,
}

type Answered = (String, String, Option<System>);

#[derive(Default)]
struct TrialLog {
    /// Every trial that ended, in order.
    ended: Vec<EndedTrial>,
    /// The open trial's participant and system.
    open: Option<(String, System)>,
}

impl StudyRun {
    /// The plan in `dir` and the trials its sessions recorded. A file
    /// without a summary is left out, with a warning.
    pub fn open(dir: &Path) -> Result<StudyRun> {
        let plan = crate::study::load_plan(dir)?;
        let recorded = crate::study::recorded_trials(dir, crate::study::Measure::Marks)?;
        for path in &recorded.left_out {
            tracing::warn!(
                "{} has no summary: its trials are not counted (`tandem sessions repair` makes it whole)",
                path.display()
            );
        }
        let ended = recorded.trials.into_iter().map(|t| t.ended).collect();
        let answers = crate::study::answers::load_answers(dir)?;
        let answered = answers
            .entries
            .iter()
            .map(|e| (e.key.participant.clone(), e.key.questionnaire.clone(), e.key.system))
            .collect();
        Ok(StudyRun {
            plan,
            dir: dir.to_owned(),
            answered: Mutex::new(answered),
            log: Mutex::new(TrialLog { ended, open: None }),
        })
    }

    fn log(&self) -> std::sync::MutexGuard<'_, TrialLog> {
        self.log.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Where the plan stands.
    pub fn progress(&self) -> StudyProgress {
        let log = self.log();
        let answered = self.answered.lock().unwrap_or_else(|e| e.into_inner());
        let is_answered = |p: &str, q: &str, s: Option<System>| answered.contains(&(p.to_owned(), q.to_owned(), s));
        Progress::of(&self.plan, &log.ended).message(&self.plan, &log.ended, &is_answered)
    }

    /// Whether that participant has answered that questionnaire (after that block).
    pub fn answered(&self, participant: &str, questionnaire: &str, system: Option<System>) -> bool {
        let answered = self.answered.lock().unwrap_or_else(|e| e.into_inner());
        answered.contains(&(participant.to_owned(), questionnaire.to_owned(), system))
    }

    /// Notes a questionnaire answered; whether that is news.
    pub fn mark_answered(&self, participant: &str, questionnaire: &str, system: Option<System>) -> bool {
        let mut answered = self.answered.lock().unwrap_or_else(|e| e.into_inner());
        answered.insert((participant.to_owned(), questionnaire.to_owned(), system))
    }

    /// The system of the plan's next trial (to start with).
    pub fn next_system(&self) -> Option<System> {
        self.progress().next.map(|step| step.system)
    }

    fn trial_open(&self) -> bool {
        self.log().open.is_some()
    }

    /// Takes a trial mark: whether where the plan stands changed. A start
    /// says what the trial runs with (`tandem_shared::protocol::trial`).
    fn on_mark(&self, mark: &Mark) -> bool {
        let mut log = self.log();
        match mark {
            Mark::Start { system, study } => {
                let participant = study.as_ref().map_or(String::new(), |s| s.participant.clone());
                log.open = Some((participant, system.unwrap_or_default()));
            }
            Mark::End { outcome, .. } => {
                // The control loop ends only an open trial; a start missed
                // (the follower fell behind) leaves nothing to end.
                let Some((participant, system)) = log.open.take() else { return false };
                log.ended.push(EndedTrial { participant, system, outcome: *outcome });
            }
            Mark::Failure { .. } => return false,
        }
        true
    }
}

/// Follows the trial marks the control loop publishes and tells every
/// client where the plan stands after each start and end. Its queue is the
/// events' (4096 messages); were it ever to fall behind that far, the
/// clients are told that the progress shown may lack trials until a
/// restart reads them back from the recordings.
/// `published` is subscribed before any command can start a trial.
pub async fn follow(state: Arc<AppState>, mut published: broadcast::Receiver<Published>) {
    let Some(run) = state.study_run.as_ref() else { return };
    loop {
        match published.recv().await {
            Ok(Published::Trial(mark)) => {
                if run.on_mark(&mark.mark) {
                    state.live.announce(Published::StudyProgress(run.progress()));
                }
            }
            Ok(_) => {}
            Err(RecvError::Lagged(lost)) => {
                let message = format!(
                    "the study's progress missed {lost} messages and may lack trials; `tandem study status` \
                     reads them from the recordings, and a restart shows them"
                );
                tracing::error!("{message}");
                let notify = state.live.notifier();
                notify(tandem_shared::protocol::Notice {
                    level: tandem_shared::protocol::NoticeLevel::Error,
                    code: "study_progress_lost".into(),
                    message,
                });
            }
            Err(RecvError::Closed) => return,
        }
    }
}

impl AppState {
    /// `study_next`: the plan's next trial, begun (the module doc has the
    /// steps). `by` is the sender as trial marks and studies record it.
    pub async fn study_next(&self, by: String, role: Role, peer: SocketAddr) -> Result<(), ProtocolError> {
        let run = self.study_run.as_ref().ok_or_else(|| {
            ProtocolError::unavailable("study_next needs a study: start tandem serve with --study DIR")
        })?;
        if run.trial_open() {
            return Err(ProtocolError::unavailable("a trial is open: end it first (trial_end)"));
        }
        let step = run
            .progress()
            .next
            .ok_or_else(|| ProtocolError::unavailable("every planned trial of the study has ended"))?;
        if self.live.system() != step.system {
            let command = Command::SetSystem(step.system);
            let detail = command.detail();
            self.live.command_async(command).await.map_err(|e| ProtocolError {
                message: format!("the plan's next trial is {}: {}", step.label, e.message),
                ..e
            })?;
            self.note_action("set_system", detail, role, peer);
        }
        let study = Study {
            participant: step.participant.clone(),
            condition: step.system.as_str().into(),
            trial: Some(step.trial),
        };
        self.set_study(None, study.clone(), by.clone()).await.map_err(|e| e.error)?;
        self.live.command_async(Command::TrialStart { by, study: Some(study) }).await.map(drop)
    }
}
