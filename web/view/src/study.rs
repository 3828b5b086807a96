//! The study fields as the operator types them (participant, condition,
//! trial), and the `Study` they send: a trial that is not a whole number
//! is left out.

use tandem_shared::protocol::study::Study;

/// A study's fields as text, the trial as typed.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct StudyText {
    pub participant: String,
    pub condition: String,
    pub trial: String,
}

impl StudyText {
    /// The fields that show `study`.
    pub fn of(study: &Study) -> Self {
        StudyText {
            participant: study.participant.clone(),
            condition: study.condition.clone(),
            trial: study.trial.map(|t| t.to_string()).unwrap_or_default(),
        }
    }

    /// The study as typed (a trial that is not a number is left out).
    pub fn study(&self) -> Study {
        Study {
            participant: self.participant.clone(),
            condition: self.condition.clone(),
            trial: self.trial.trim().parse::<u32>().ok(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fields_give_back_the_study_they_show() {
        let study = Study { participant: "P03".into(), condition: "hit-it".into(), trial: Some(4) };
        assert_eq!(StudyText::of(&study).trial, "4");
        assert_eq!(StudyText::of(&study).study(), study);
        let other = Study { participant: "P04".into(), condition: String::new(), trial: None };
        assert_eq!(StudyText::of(&other).study(), other, "an empty trial field is no trial");
    }

    #[test]
    fn a_trial_is_read_as_typed_and_left_out_when_it_is_no_number() {
        let mut text = StudyText { trial: " 12 ".into(), ..StudyText::default() };
        assert_eq!(text.study().trial, Some(12), "spaces around it are fine");
        for typed in ["twelve", "-1", "1.5", ""] {
            text.trial = typed.into();
            assert_eq!(text.study().trial, None, "{typed:?}");
        }
    }
}
