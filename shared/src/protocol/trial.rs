//! Trials as a recording knows them: a trial's start, its end with an
//! outcome, and the failures marked in between, each a [`TrialMark`] on
//! `/tandem/trials` and in the session's index.
//!
//! Conventions, pinned here:
//! - At most one trial is open. `trial_end` needs an open trial, and
//!   `trial_start` needs none (end a trial first, as invalid if need be):
//!   each refusal says why, and nothing is recorded.
//! - A trial's start is also the flow's: the decision flow and the
//!   controller start afresh (in simulation the simulated human too, on a
//!   new trial of its seed), so that a trial's metrics count from its start.
//! - While a trial is open the system stays as it is (`set_system` is
//!   refused), and in simulation the next simulated trial waits for the
//!   trial's end: the simulated human, done, stands still.
//! - An invalid trial needs a reason (why it is excluded); a completed one
//!   may have one.
//! - A failure mark is a part left unassembled, in the open trial only. It
//!   names the part (a task region of the cell), or none when it comes from
//!   the key, which does not know which.
//! - A start records the system and the study (participant, condition,
//!   trial) in force: the trial is theirs, so that a reader never has to
//!   line up changes and starts by time (a start and the change before it
//!   may share a timestamp).
//! - Every mark's `t` is the sample time of the newest frame (s, the
//!   trial's clock), like an action's; its session time is its log time.

use serde::{Deserialize, Serialize};

use super::study::{MAX_NOTE_CHARS, Study};
use super::{ProtocolError, bad_field};
use crate::robot::controller::System;

/// How a trial ended.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    schemars::JsonSchema,
    strum::IntoStaticStr,
    strum::VariantArray,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum Outcome {
    /// The trial counts.
    Completed,
    /// The trial is excluded from every figure, for its reason.
    Invalid,
}

impl Outcome {
    /// The serde tag.
    pub fn as_str(self) -> &'static str {
        self.into()
    }
}

/// What a mark says.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "mark", rename_all = "snake_case")]
pub enum Mark {
    /// What the trial runs with, as the server knew it at the start (left
    /// out in recordings made before 0.2): a trial belongs to this system
    /// and this study's participant, whatever changes later.
    Start {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        system: Option<System>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        study: Option<Study>,
    },
    End {
        outcome: Outcome,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reason: Option<String>,
    },
    /// A part left unassembled.
    Failure {
        /// The part's region, when known.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        part: Option<String>,
    },
}

impl Mark {
    /// A trial's end, checked: an invalid one needs a reason, and a reason
    /// is trimmed and at most a note long.
    pub fn end(outcome: Outcome, reason: Option<&str>) -> Result<Mark, ProtocolError> {
        let reason = reason.map(str::trim).filter(|r| !r.is_empty());
        if outcome == Outcome::Invalid && reason.is_none() {
            return Err(bad_field("reason", "is required for an invalid trial: say why it is excluded"));
        }
        if let Some(r) = reason
            && (r.chars().count() > MAX_NOTE_CHARS || r.chars().any(char::is_control))
        {
            return Err(bad_field("reason", "must be one line of at most 1000 characters"));
        }
        Ok(Mark::End { outcome, reason: reason.map(str::to_owned) })
    }
}

/// `/tandem/trials`: one mark, when and by whom.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct TrialMark {
    /// Sample time of the newest frame (s, the trial's clock).
    pub t: f64,
    #[serde(flatten)]
    pub mark: Mark,
    /// `operator@127.0.0.1:50123`.
    pub by: String,
}

impl TrialMark {
    /// As the event log shows it: `trial ended: invalid (dropped a part) by operator@…`.
    pub fn describe(&self) -> String {
        let what = match &self.mark {
            Mark::Start { .. } => "trial started".to_owned(),
            Mark::End { outcome, reason: Some(r) } => format!("trial ended: {} ({r})", outcome.as_str()),
            Mark::End { outcome, reason: None } => format!("trial ended: {}", outcome.as_str()),
            Mark::Failure { part: Some(p) } => format!("failure: {p} left unassembled"),
            Mark::Failure { part: None } => "failure: a part left unassembled".to_owned(),
        };
        format!("{what} by {}", self.by)
    }
}

/// A mark at its session time (s), as the index keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct LoggedMark {
    pub session_s: f64,
    pub mark: TrialMark,
}

/// One trial as its marks tell it, on the session's clock (s).
#[derive(Debug, Clone, PartialEq)]
pub struct MarkedTrial {
    pub start_s: f64,
    /// What its start recorded it runs with (none in older recordings).
    pub system: Option<System>,
    pub study: Option<Study>,
    /// `None` while open (or when the recording ends first).
    pub end_s: Option<f64>,
    pub outcome: Option<Outcome>,
    pub reason: Option<String>,
    /// Each failure mark: when, and the part if known.
    pub failures: Vec<(f64, Option<String>)>,
}

/// The trials of a session's marks, in order. The server never records an
/// end without a start, or a start while one is open; should a file hold
/// one anyway (edited by hand), a stray end or failure is left out and a
/// second start begins a new trial.
pub fn marked_trials(marks: &[LoggedMark]) -> Vec<MarkedTrial> {
    let mut trials: Vec<MarkedTrial> = Vec::new();
    for logged in marks {
        let open = trials.last_mut().filter(|t| t.end_s.is_none());
        match (&logged.mark.mark, open) {
            (Mark::Start { system, study }, _) => trials.push(MarkedTrial {
                start_s: logged.session_s,
                system: *system,
                study: study.clone(),
                end_s: None,
                outcome: None,
                reason: None,
                failures: Vec::new(),
            }),
            (Mark::End { outcome, reason }, Some(trial)) => {
                trial.end_s = Some(logged.session_s);
                trial.outcome = Some(*outcome);
                trial.reason = reason.clone();
            }
            (Mark::Failure { part }, Some(trial)) => trial.failures.push((logged.session_s, part.clone())),
            (_, None) => {}
        }
    }
    trials
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::ErrorCode;

    #[test]
    fn an_invalid_end_needs_a_reason_and_a_reason_is_one_trimmed_line() {
        let e = Mark::end(Outcome::Invalid, None).unwrap_err();
        assert_eq!((e.code, e.field.as_deref()), (ErrorCode::BadField, Some("reason")));
        assert_eq!(Mark::end(Outcome::Invalid, Some("  ")).unwrap_err().field.as_deref(), Some("reason"));
        assert_eq!(
            Mark::end(Outcome::Invalid, Some(" sensor fell off ")).unwrap(),
            Mark::End { outcome: Outcome::Invalid, reason: Some("sensor fell off".into()) }
        );
        assert_eq!(
            Mark::end(Outcome::Completed, None).unwrap(),
            Mark::End { outcome: Outcome::Completed, reason: None }
        );
        assert!(Mark::end(Outcome::Completed, Some("a\nb")).is_err());
        assert!(Mark::end(Outcome::Completed, Some(&"x".repeat(MAX_NOTE_CHARS + 1))).is_err());
    }

    #[test]
    fn marks_pair_into_trials_and_strays_are_left_out() {
        let at =
            |session_s: f64, mark: Mark| LoggedMark { session_s, mark: TrialMark { t: 0.0, mark, by: "o".into() } };
        let end = Mark::end(Outcome::Invalid, Some("dropped")).unwrap();
        let marks = [
            at(1.0, Mark::Failure { part: None }),
            at(2.0, Mark::Start { system: None, study: None }),
            at(3.0, Mark::Failure { part: Some("1".into()) }),
            at(4.0, end),
            at(4.5, Mark::End { outcome: Outcome::Completed, reason: None }),
            at(5.0, Mark::Start { system: Some(System::HitIt), study: None }),
        ];
        let trials = marked_trials(&marks);
        assert_eq!(trials.len(), 2);
        assert_eq!((trials[0].start_s, trials[0].end_s, trials[0].outcome), (2.0, Some(4.0), Some(Outcome::Invalid)));
        assert_eq!(trials[0].failures, [(3.0, Some("1".to_owned()))]);
        assert_eq!(trials[0].reason.as_deref(), Some("dropped"));
        assert_eq!((trials[1].start_s, trials[1].end_s), (5.0, None), "still open at the end");
        assert_eq!((trials[0].system, trials[1].system), (None, Some(System::HitIt)), "as its start says");
    }

    #[test]
    fn a_mark_is_flat_json_with_its_kind_in_mark() {
        let mark = TrialMark { t: 3.5, mark: Mark::Failure { part: Some("B".into()) }, by: "operator@x".into() };
        let json = serde_json::to_value(&mark).unwrap();
        assert_eq!(json, serde_json::json!({"t": 3.5, "mark": "failure", "part": "B", "by": "operator@x"}));
        assert_eq!(serde_json::from_value::<TrialMark>(json).unwrap(), mark);
        assert_eq!(mark.describe(), "failure: B left unassembled by operator@x");
        let study = Study { participant: "P03".into(), condition: "hit-it".into(), trial: Some(2) };
        let start = Mark::Start { system: Some(System::HitIt), study: Some(study) };
        let json = serde_json::to_value(TrialMark { t: 0.0, mark: start, by: "o".into() }).unwrap();
        let expected = serde_json::json!({"t": 0.0, "mark": "start", "system": "hit-it",
            "study": {"participant": "P03", "condition": "hit-it", "trial": 2}, "by": "o"});
        assert_eq!(json, expected);
        let older: TrialMark = serde_json::from_str(r#"{"t": 0.0, "mark": "start", "by": "o"}"#).unwrap();
        assert_eq!(older.mark, Mark::Start { system: None, study: None }, "a recording from before 0.2");
        for outcome in <Outcome as strum::VariantArray>::VARIANTS {
            assert_eq!(serde_json::to_value(outcome).unwrap(), outcome.as_str());
        }
    }
}
