//! A study's questionnaires (paper Sec. V-A, V-C; Table III): their item
//! bank as the plan holds it (`[[questionnaire]]` in `study.toml`), the
//! answers a study folder keeps, and how an answer is scored.
//!
//! - **When.** A `presurvey` is answered once per participant, before the
//!   first trial; an `after-block` questionnaire once per participant and
//!   block (system), after its last trial.
//! - **Items.** Each has an id, the construct it measures, its text, the
//!   anchors of its two ends, a scale (`min` to `max` in `step`s) and
//!   whether it is reverse-coded. An item may be shown only under some
//!   systems (`systems`): the paper has no task-intention score for the
//!   Cooperation baseline and no interaction-intention score for either
//!   baseline.
//! - **Scoring.** A reverse-coded item scores `min + max − value`; a
//!   construct's score in one questionnaire is the mean of its items'
//!   scores. Table III is each construct's mean ± SE over participants.
//! - **Answers** are entries appended to the study folder's
//!   `answers.jsonl`, never rewritten: who entered each, when, and for a
//!   correction its reason. The newest entry of an item is its answer
//!   ([`Answers::current`]); every earlier one is kept.
//! - **Skipping.** A participant may leave any item unanswered (consent
//!   covers every question, not the set); an item never answered is
//!   missing, not a score.
//!
//! The defaults ([`paper_post`], [`paper_presurvey`], [`nasa_tlx`]) are the
//! paper's Table III dimensions and presurvey on a 5-point scale, and the
//! raw NASA-TLX (Hart & Staveland 1988; Hart 2006): six subscales on 0 to
//! 100 in steps of 5. The paper gives its dimensions, not its items'
//! wording: the texts here are Tandem's, one item per dimension.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::robot::controller::System;

/// When a questionnaire is answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum When {
    /// Once per participant, before the first trial.
    Presurvey,
    /// Once per participant and block, after its last trial.
    AfterBlock,
}

/// One questionnaire of the plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Questionnaire {
    /// Its id in every answer (`post`, `nasa-tlx`).
    pub id: String,
    /// Its heading, as the participant sees it.
    pub title: String,
    pub when: When,
    #[serde(rename = "item")]
    pub items: Vec<Item>,
}

/// One item: a statement and its scale.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Item {
    pub id: String,
    /// What it measures: Table III's row.
    pub construct: String,
    pub text: String,
    /// The words at `min` and at `max`.
    pub low: String,
    pub high: String,
    pub min: i32,
    pub max: i32,
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub step: i32,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub reverse: bool,
    /// Shown only under these systems (every system when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub systems: Option<Vec<System>>,
}

fn one() -> i32 {
    1
}

fn is_one(step: &i32) -> bool {
    *step == 1
}

impl Item {
    /// The values the scale takes, from `min`.
    pub fn values(&self) -> impl Iterator<Item = i32> + '_ {
        (self.min..=self.max).step_by(self.step.max(1) as usize)
    }

    /// Whether `value` is on the scale.
    pub fn takes(&self, value: i32) -> bool {
        (self.min..=self.max).contains(&value) && (value - self.min) % self.step.max(1) == 0
    }

    /// The score of `value`: reversed if the item is.
    pub fn score(&self, value: i32) -> f64 {
        f64::from(if self.reverse { self.min + self.max - value } else { value })
    }

    /// Whether it is shown under `system` (a presurvey's: `None`).
    pub fn shown_under(&self, system: Option<System>) -> bool {
        match (&self.systems, system) {
            (None, _) => true,
            (Some(systems), Some(s)) => systems.contains(&s),
            (Some(_), None) => false,
        }
    }
}

impl Questionnaire {
    /// The items shown under `system`.
    pub fn items_under(&self, system: Option<System>) -> impl Iterator<Item = &Item> {
        self.items.iter().filter(move |i| i.shown_under(system))
    }

    /// Its constructs, in the order their first items come.
    pub fn constructs(&self) -> Vec<&str> {
        let mut constructs: Vec<&str> = Vec::new();
        for item in &self.items {
            if !constructs.contains(&item.construct.as_str()) {
                constructs.push(&item.construct);
            }
        }
        constructs
    }

    /// Checks what the parser cannot; `at` is its path in the plan.
    pub fn check(&self, at: &str) -> Result<(), (String, String)> {
        let word = |s: &str| {
            !s.is_empty() && s.len() <= 64 && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_".contains(c))
        };
        let line = |s: &str| !s.trim().is_empty() && s.chars().count() <= 500 && !s.chars().any(char::is_control);
        if !word(&self.id) {
            return Err((format!("{at}.id"), "must be 1 to 64 letters, digits, - or _".into()));
        }
        if !line(&self.title) {
            return Err((format!("{at}.title"), "must be one line of 1 to 500 characters".into()));
        }
        if self.items.is_empty() {
            return Err((format!("{at}.item"), "has no item".into()));
        }
        for (i, item) in self.items.iter().enumerate() {
            let field = |name: &str| format!("{at}.item[{i}].{name}");
            if !word(&item.id) {
                return Err((field("id"), "must be 1 to 64 letters, digits, - or _".into()));
            }
            if self.items[..i].iter().any(|x| x.id == item.id) {
                return Err((field("id"), format!("{} is another item's id too", item.id)));
            }
            if !word(&item.construct) {
                return Err((field("construct"), "must be 1 to 64 letters, digits, - or _".into()));
            }
            for (name, text) in [("text", &item.text), ("low", &item.low), ("high", &item.high)] {
                if !line(text) {
                    return Err((field(name), "must be one line of 1 to 500 characters".into()));
                }
            }
            if item.step < 1 {
                return Err((field("step"), format!("is {}: a step is at least 1", item.step)));
            }
            if item.min >= item.max || (item.max - item.min) % item.step != 0 {
                return Err((
                    field("max"),
                    format!(
                        "a scale runs from min up to max in whole steps: {}..{} by {}",
                        item.min, item.max, item.step
                    ),
                ));
            }
            if (item.max - item.min) / item.step > 100 {
                return Err((field("step"), "a scale has at most 101 points".into()));
            }
            if self.when == When::Presurvey && item.systems.is_some() {
                return Err((field("systems"), "a presurvey is answered before any system".into()));
            }
            if item.systems.as_ref().is_some_and(Vec::is_empty) {
                return Err((
                    field("systems"),
                    "lists no system: leave it out to show the item under every one".into(),
                ));
            }
        }
        Ok(())
    }
}

/// The bank `tandem study new --questionnaires` offers by name.
pub fn named(name: &str) -> Option<Questionnaire> {
    match name {
        "paper" => Some(paper_post()),
        "presurvey" => Some(paper_presurvey()),
        "nasa-tlx" => Some(nasa_tlx()),
        _ => None,
    }
}

/// The names [`named`] knows.
pub const NAMED: [&str; 3] = ["presurvey", "paper", "nasa-tlx"];

fn likert(id: &str, construct: &str, text: &str, systems: Option<&[System]>) -> Item {
    Item {
        id: id.into(),
        construct: construct.into(),
        text: text.into(),
        low: "Strongly disagree".into(),
        high: "Strongly agree".into(),
        min: 1,
        max: 5,
        step: 1,
        reverse: false,
        systems: systems.map(<[System]>::to_vec),
    }
}

/// The paper's post-interaction survey: Table III's nine dimensions, one
/// 5-point item each. Fatigue is worded so that agreeing means more of
/// it, as Table III reads it (lower is better).
pub fn paper_post() -> Questionnaire {
    use System::{Coexistence, HitIt, HitItvt};
    let items = vec![
        likert("satisfaction", "satisfaction", "I am satisfied with how the robot and I worked together.", None),
        likert("adaptability", "adaptability", "The robot adapted to what I wanted to do.", None),
        likert("mental-fatigue", "mental-fatigue", "Working with the robot was mentally tiring.", None),
        likert("physical-fatigue", "physical-fatigue", "Working with the robot was physically tiring.", None),
        likert("safety", "safety", "I felt safe working next to the robot.", None),
        likert("trust", "trust", "I trusted the robot to do its part.", None),
        likert("efficiency", "efficiency", "We finished the task efficiently.", None),
        likert(
            "task-intent",
            "task-intent",
            "The robot understood which part I was working on.",
            Some(&[Coexistence, HitIt, HitItvt]),
        ),
        likert(
            "interact-intent",
            "interact-intent",
            "The robot understood when I wanted to work with it.",
            Some(&[HitIt, HitItvt]),
        ),
    ];
    Questionnaire { id: "post".into(), title: "After working with this system".into(), when: When::AfterBlock, items }
}

/// The paper's presurvey on robots as collaborators: the three attitudes
/// it compared with Wilcoxon signed-rank tests. Demographics are not
/// asked here: they name people, and belong with the consent forms.
pub fn paper_presurvey() -> Questionnaire {
    let items = vec![
        likert("trust", "trust", "I would trust a robot as a collaborator for simple tasks.", None),
        likert("willingness", "willingness", "I would be willing to work together with a robot.", None),
        likert(
            "intent-recognition",
            "intent-recognition",
            "I expect a robot to recognise correctly what I intend to do.",
            None,
        ),
    ];
    Questionnaire { id: "presurvey".into(), title: "Before the study".into(), when: When::Presurvey, items }
}

/// The raw NASA-TLX: six subscales, 0 to 100 in steps of 5, unweighted.
pub fn nasa_tlx() -> Questionnaire {
    let scale = |id: &str, text: &str, low: &str, high: &str| Item {
        id: id.into(),
        construct: id.into(),
        text: text.into(),
        low: low.into(),
        high: high.into(),
        min: 0,
        max: 100,
        step: 5,
        reverse: false,
        systems: None,
    };
    let items = vec![
        scale("tlx-mental", "How mentally demanding was the task?", "Very low", "Very high"),
        scale("tlx-physical", "How physically demanding was the task?", "Very low", "Very high"),
        scale("tlx-temporal", "How hurried or rushed was the pace of the task?", "Very low", "Very high"),
        scale(
            "tlx-performance",
            "How successful were you in accomplishing what you were asked to do?",
            "Perfect",
            "Failure",
        ),
        scale(
            "tlx-effort",
            "How hard did you have to work to accomplish your level of performance?",
            "Very low",
            "Very high",
        ),
        scale(
            "tlx-frustration",
            "How insecure, discouraged, irritated, stressed and annoyed were you?",
            "Very low",
            "Very high",
        ),
    ];
    Questionnaire { id: "nasa-tlx".into(), title: "NASA Task Load Index".into(), when: When::AfterBlock, items }
}

/// Which answer an entry gives: a participant's item of one questionnaire,
/// in one block (`system`; a presurvey's is `None`).
#[derive(Debug, Clone, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct AnswerKey {
    pub participant: String,
    pub questionnaire: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub system: Option<System>,
    pub item: String,
}

/// One line of `answers.jsonl`. (serde cannot deny unknown fields beside
/// a flattened key: a newer Tandem's extra fields are ignored.)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct AnswerEntry {
    #[serde(flatten)]
    pub key: AnswerKey,
    pub value: i32,
    /// Who entered it: `participant (link)`, or the operator who corrected it.
    pub by: String,
    pub unix_ms: u64,
    /// A correction's reason (an entry that replaces an earlier one).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub correction: Option<String>,
}

/// An item's answer: its newest entry, and how many came before it.
#[derive(Debug, Clone, PartialEq)]
pub struct Current<'a> {
    pub entry: &'a AnswerEntry,
    pub edits: u32,
}

/// The entries of a study's `answers.jsonl`, in the order written.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Answers {
    pub entries: Vec<AnswerEntry>,
}

impl Answers {
    /// Each item's answer, the newest entry winning.
    pub fn current(&self) -> BTreeMap<&AnswerKey, Current<'_>> {
        let mut current: BTreeMap<&AnswerKey, Current<'_>> = BTreeMap::new();
        for entry in &self.entries {
            current
                .entry(&entry.key)
                .and_modify(|c| {
                    c.entry = entry;
                    c.edits += 1;
                })
                .or_insert(Current { entry, edits: 0 });
        }
        current
    }

    /// Whether any entry answers `questionnaire` for that participant and block.
    pub fn answered(&self, participant: &str, questionnaire: &str, system: Option<System>) -> bool {
        self.entries
            .iter()
            .any(|e| e.key.participant == participant && e.key.questionnaire == questionnaire && e.key.system == system)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_pass_their_checks_and_score_as_the_module_says() {
        for name in NAMED {
            named(name).unwrap().check("questionnaire[0]").unwrap();
        }
        let post = paper_post();
        assert_eq!(post.constructs().len(), 9, "Table III's nine dimensions");
        assert_eq!(post.items_under(Some(System::Cooperation)).count(), 7, "no intent items for Cooperation");
        assert_eq!(post.items_under(Some(System::Coexistence)).count(), 8);
        assert_eq!(post.items_under(Some(System::HitItvt)).count(), 9);
        let tlx = nasa_tlx();
        assert_eq!(tlx.items[0].values().count(), 21);
        assert!(tlx.items[0].takes(35) && !tlx.items[0].takes(37) && !tlx.items[0].takes(105));
        let mut reversed = post.items[0].clone();
        reversed.reverse = true;
        assert_eq!((reversed.score(1), reversed.score(4), post.items[0].score(4)), (5.0, 2.0, 4.0));
    }

    #[test]
    fn every_check_names_its_field() {
        let good = paper_post();
        let broken = |edit: &dyn Fn(&mut Questionnaire)| {
            let mut q = good.clone();
            edit(&mut q);
            let (field, problem) = q.check("questionnaire[1]").unwrap_err();
            format!("{field}: {problem}")
        };
        assert!(broken(&|q| q.id = "post survey".into()).starts_with("questionnaire[1].id: "));
        assert!(broken(&|q| q.items[2].id = "satisfaction".into()).starts_with("questionnaire[1].item[2].id: "));
        assert!(broken(&|q| q.items[1].max = 1).starts_with("questionnaire[1].item[1].max: "));
        assert!(broken(&|q| q.items[1].step = 3).starts_with("questionnaire[1].item[1].max: "));
        assert!(broken(&|q| q.items[0].text = "two\nlines".into()).starts_with("questionnaire[1].item[0].text: "));
        assert!(broken(&|q| q.items[0].systems = Some(vec![])).starts_with("questionnaire[1].item[0].systems: "));
        assert!(broken(&|q| q.items.clear()).starts_with("questionnaire[1].item: "));
        let mut pre = paper_presurvey();
        pre.items[0].systems = Some(vec![System::HitIt]);
        assert_eq!(pre.check("q").unwrap_err().0, "q.item[0].systems");
    }

    #[test]
    fn the_newest_entry_is_the_answer_and_every_edit_is_counted() {
        let key = AnswerKey {
            participant: "P01".into(),
            questionnaire: "post".into(),
            system: Some(System::HitIt),
            item: "trust".into(),
        };
        let entry = |value, by: &str, correction: Option<&str>| AnswerEntry {
            key: key.clone(),
            value,
            by: by.into(),
            unix_ms: 1,
            correction: correction.map(Into::into),
        };
        let answers = Answers {
            entries: vec![
                entry(2, "participant (link)", None),
                entry(4, "operator", Some("the participant meant agree")),
                entry(5, "operator", Some("again")),
            ],
        };
        let current = answers.current();
        assert_eq!(current.len(), 1);
        assert_eq!((current[&key].entry.value, current[&key].edits), (5, 2));
        assert!(answers.answered("P01", "post", Some(System::HitIt)));
        assert!(!answers.answered("P01", "post", Some(System::HitItvt)));
        let line = serde_json::to_string(&answers.entries[0]).unwrap();
        assert_eq!(
            line,
            r#"{"participant":"P01","questionnaire":"post","system":"hit-it","item":"trust","value":2,"by":"participant (link)","unix_ms":1}"#
        );
        assert_eq!(serde_json::from_str::<AnswerEntry>(&line).unwrap(), answers.entries[0]);
    }
}
