//! Study bookkeeping: which participant, condition and trial a session
//! belongs to ([`Study`]), and the researchers' timestamped notes
//! ([`Note`]). Both are recorded in the session (`/tandem/study`,
//! `/tandem/notes`, and the `tandem.index`), and neither touches the robot:
//! the server handles them beside the control loop, never through it.
//!
//! Conventions, pinned here:
//! - A study's fields are free text, trimmed; an empty one is "not set".
//!   The trial number counts from 1 (a study's trial, not the simulator's
//!   trial restarts).
//! - A note's time is the sample time (s, the trial's clock) of the frame
//!   the operator was looking at when the note was begun, not when it was
//!   sent: typing takes seconds, and the moment is what matters.
//! - Limits keep a record small and a list readable: [`MAX_FIELD_CHARS`],
//!   [`MAX_NOTE_CHARS`].

use serde::{Deserialize, Serialize};

use super::{ErrorCode, ProtocolError, bad_field};
use crate::robot::controller::System;

/// The longest participant or condition (characters).
pub const MAX_FIELD_CHARS: usize = 120;
/// The longest note (characters).
pub const MAX_NOTE_CHARS: usize = 1000;
/// The largest trial number.
pub const MAX_TRIAL: u32 = 100_000;

/// Which participant, condition and trial a session belongs to.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Study {
    /// The participant's code (`P07`): never a name, by the usual ethics rules.
    #[serde(default)]
    pub participant: String,
    /// The condition (`hit_itvt`, `baseline`).
    #[serde(default)]
    pub condition: String,
    /// The trial number within the participant's sessions, from 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trial: Option<u32>,
}

impl Study {
    /// The study with its fields trimmed, or what is wrong with it.
    pub fn checked(&self) -> Result<Study, ProtocolError> {
        let text = |field: &str, value: &str| {
            let value = value.trim();
            if value.chars().count() > MAX_FIELD_CHARS {
                return Err(too_long(field, MAX_FIELD_CHARS));
            }
            if value.chars().any(char::is_control) {
                return Err(bad_field(field, "may not hold control characters (a line break, say)"));
            }
            Ok(value.to_owned())
        };
        if let Some(trial) = self.trial
            && !(1..=MAX_TRIAL).contains(&trial)
        {
            return Err(ProtocolError::out_of_range("trial", trial as f64, format!("1..={MAX_TRIAL}")));
        }
        Ok(Study {
            participant: text("participant", &self.participant)?,
            condition: text("condition", &self.condition)?,
            trial: self.trial,
        })
    }

    /// Whether nothing is set.
    pub fn is_empty(&self) -> bool {
        self.participant.is_empty() && self.condition.is_empty() && self.trial.is_none()
    }

    /// As a list shows it: `P07 · baseline · trial 3`, or a dash.
    pub fn describe(&self) -> String {
        let trial = self.trial.map(|t| format!("trial {t}"));
        let parts: Vec<&str> = [self.participant.as_str(), self.condition.as_str(), trial.as_deref().unwrap_or("")]
            .into_iter()
            .filter(|s| !s.is_empty())
            .collect();
        if parts.is_empty() { "–".to_owned() } else { parts.join(" · ") }
    }
}

/// `/tandem/study`: the study as set, by whom, and when.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct StudyMessage {
    pub study: Study,
    /// `operator@127.0.0.1:50123`.
    pub changed_by: String,
    /// Sample time of the newest frame when it was set (s, the trial's clock).
    pub t: f64,
}

/// `/tandem/notes`: a researcher's note about a moment of the session.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Note {
    /// The moment the note is about (s, the trial's clock).
    pub t: f64,
    pub text: String,
    /// `operator@127.0.0.1:50123`.
    pub by: String,
}

impl Note {
    /// A note's text, trimmed, or what is wrong with it.
    pub fn checked_text(text: &str) -> Result<String, ProtocolError> {
        let text = text.trim();
        if text.is_empty() {
            return Err(bad_field("text", "is empty: say what happened"));
        }
        if text.chars().count() > MAX_NOTE_CHARS {
            return Err(too_long("text", MAX_NOTE_CHARS));
        }
        Ok(text.to_owned())
    }

    /// As the event log shows it: `note: part dropped (operator@…)`.
    pub fn describe(&self) -> String {
        format!("note: {} ({})", self.text, self.by)
    }
}

/// `study_progress`: where the plan of `tandem serve --study` stands. In
/// `hello`, and again whenever a trial ends (or starts); plain data, made
/// by `tandem_shared::study::progress`, so that the UI shows what the
/// server decided.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct StudyProgress {
    /// The plan's study id.
    pub study: String,
    /// Trials ended (completed or invalid) in the plan's blocks.
    pub ended: u32,
    /// Trials the plan has.
    pub planned: u32,
    /// The planned trial that has not ended yet: the open one while a
    /// trial is open, else the next to start (`study_next` starts it).
    /// None once every planned trial has ended.
    pub next: Option<StudyStep>,
    /// Every departure from the plan so far, as a report lists it.
    pub deviations: Vec<String>,
    /// The questionnaires whose time has come that are not answered yet
    /// (`tandem_shared::study::progress` pins when), in the plan's order;
    /// to operators only ([`StudyProgress::for_role`]).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub questionnaires_due: Vec<QuestionnaireDue>,
}

impl StudyProgress {
    /// What a client of `role` is told: the questionnaires due go to
    /// operators only (they make the links, and the list names who still
    /// owes which answers).
    pub fn for_role(mut self, role: super::Role) -> Self {
        if role != super::Role::Operator {
            self.questionnaires_due.clear();
        }
        self
    }
}

/// A questionnaire to be answered: whose, which, after which block.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct QuestionnaireDue {
    pub participant: String,
    /// Its id in the plan.
    pub questionnaire: String,
    /// The block's system; none for a presurvey.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub system: Option<System>,
    /// `P03 · After working with this system · HIT-IT`.
    pub label: String,
}

/// A one-time questionnaire link, as the operator who asked for it gets it
/// (`questionnaire_link`'s reply, `POST /api/study/links`).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct QuestionnaireLink {
    pub participant: String,
    pub questionnaire: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub system: Option<System>,
    /// The page's path on the server: `/q/<token>`.
    pub path: String,
    pub expires_unix_ms: u64,
}

/// A planned trial, as the UI shows it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct StudyStep {
    pub participant: String,
    /// The block's place in the participant's order, from 1, of `periods`.
    pub period: u32,
    pub periods: u32,
    pub system: System,
    /// The trial within its block, from 1, of `trials`.
    pub trial: u32,
    pub trials: u32,
    /// `P03 · 2nd of 4 systems: HIT-IT · trial 4 of 6`.
    pub label: String,
}

/// A note at its session time (s).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct LoggedNote {
    pub session_s: f64,
    pub note: Note,
}

fn too_long(field: &str, max: usize) -> ProtocolError {
    ProtocolError {
        code: ErrorCode::OutOfRange,
        field: Some(field.to_owned()),
        allowed: Some(format!("at most {max} characters")),
        message: format!("{field} is longer than {max} characters"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_study_is_trimmed_and_its_limits_are_errors_that_name_the_field() {
        let study = Study { participant: "  P07 ".into(), condition: "baseline\t".into(), trial: Some(3) };
        let checked = study.checked().unwrap();
        assert_eq!(checked, Study { participant: "P07".into(), condition: "baseline".into(), trial: Some(3) });
        assert_eq!(checked.describe(), "P07 · baseline · trial 3");
        assert_eq!(Study::default().describe(), "–");
        let zero = Study { trial: Some(0), ..Study::default() }.checked().unwrap_err();
        assert_eq!((zero.code, zero.field.as_deref()), (ErrorCode::OutOfRange, Some("trial")));
        let long = Study { condition: "x".repeat(MAX_FIELD_CHARS + 1), ..Study::default() };
        assert_eq!(long.checked().unwrap_err().field.as_deref(), Some("condition"));
        let broken = Study { participant: "P0\n7".into(), ..Study::default() };
        assert_eq!(broken.checked().unwrap_err().code, ErrorCode::BadField);
    }

    #[test]
    fn a_note_needs_words_and_no_more_than_the_limit() {
        assert_eq!(Note::checked_text("  part dropped\n").unwrap(), "part dropped");
        assert_eq!(Note::checked_text("   ").unwrap_err().field.as_deref(), Some("text"));
        assert!(Note::checked_text(&"é".repeat(MAX_NOTE_CHARS)).is_ok(), "characters, not bytes");
        assert_eq!(Note::checked_text(&"a".repeat(MAX_NOTE_CHARS + 1)).unwrap_err().code, ErrorCode::OutOfRange);
    }
}
