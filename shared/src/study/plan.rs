//! The plan of a study, as its folder holds it (`study.toml`, written by
//! `tandem study new` and editable by hand): the systems, the trials per
//! system, and each participant's sequence with its blocks (period,
//! system, trials), so that an analysis can model the period; and its
//! questionnaires' item bank (`super::questionnaire`).
//!
//! Checks ([`Plan::check`]), each failure one line that names the field
//! by its path, indices from 0 as a parser reports them
//! (`participant[2].block[1].period: …`): a study id of letters, digits,
//! `-` and `_`; at least one system, none twice; participant ids unique,
//! one line each; a participant's periods 1, 2, … in order, each block's
//! system one of the study's and none twice, at least one trial each;
//! questionnaire ids unique, each questionnaire's own checks
//! (`Questionnaire::check`). An unknown system name is refused by the
//! parser, which names its field too.

use serde::{Deserialize, Serialize};

use super::design::{self, Design};
use super::questionnaire::{AnswerKey, Item, Questionnaire, When};
use crate::protocol::study::StudyStep;
use crate::robot::controller::System;

/// The most participants a plan takes.
pub const MAX_PARTICIPANTS: usize = 10_000;
/// The most trials of one block.
pub const MAX_TRIALS: u32 = 1_000;

/// How the participants' orders were made.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, strum::IntoStaticStr, strum::EnumString)]
#[serde(rename_all = "kebab-case")]
#[strum(serialize_all = "kebab-case")]
pub enum Order {
    /// A Williams design over all the systems.
    BalancedLatin,
    /// The paper's: HIT-IT and HIT-ITVT counterbalanced, the others first.
    Paper,
    /// Every participant the systems in the order given.
    Fixed,
}

impl Order {
    pub fn as_str(self) -> &'static str {
        self.into()
    }
}

/// A study's plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Plan {
    /// The study's id, in every row it exports.
    pub study: String,
    pub order: Order,
    /// What the order decides where the paper does not say.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub order_note: Option<String>,
    /// The study's systems, in the order given to `tandem study new`.
    pub systems: Vec<System>,
    /// Trials per system, as planned (a block may say otherwise).
    pub trials_per_system: u32,
    #[serde(rename = "participant", default)]
    pub participants: Vec<Participant>,
    /// The item bank ([`questionnaire`](super::questionnaire)).
    #[serde(rename = "questionnaire", default, skip_serializing_if = "Vec::is_empty")]
    pub questionnaires: Vec<Questionnaire>,
}

/// One participant's part of the plan.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Participant {
    /// A code, never a name (`P01`).
    pub id: String,
    /// Which sequence of the design (from 1).
    pub sequence: u32,
    #[serde(rename = "block")]
    pub blocks: Vec<Block>,
}

/// One system's block of trials.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Block {
    /// Its place in the participant's order (from 1).
    pub period: u32,
    pub system: System,
    pub trials: u32,
}

/// What is wrong with a plan: the field, and the problem.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field}: {problem}")]
pub struct PlanError {
    /// Its path in the file, indices from 0: `participant[2].block[1].period`.
    pub field: String,
    pub problem: String,
}

fn error(field: impl Into<String>, problem: impl Into<String>) -> PlanError {
    PlanError { field: field.into(), problem: problem.into() }
}

/// What `tandem study new` is asked for.
#[derive(Debug, Clone, PartialEq)]
pub struct NewPlan {
    pub study: String,
    pub participants: usize,
    pub systems: Vec<System>,
    pub trials: u32,
    pub order: Order,
    pub questionnaires: Vec<Questionnaire>,
}

impl Plan {
    /// A plan with participants `P01`, `P02`, … taking the design's
    /// sequences in turn.
    pub fn new(new: &NewPlan) -> Result<Plan, PlanError> {
        let n = new.systems.len();
        let design: Design = match new.order {
            Order::BalancedLatin => design::williams(n),
            Order::Fixed => design::fixed(n),
            Order::Paper => {
                let at = |s: System| new.systems.iter().position(|x| *x == s);
                let (Some(a), Some(b)) = (at(System::HitIt), at(System::HitItvt)) else {
                    return Err(error(
                        "systems",
                        "the paper's order counterbalances hit-it against hit-itvt: list both",
                    ));
                };
                design::paper(n, a, b)
            }
        };
        let order_note = (new.order == Order::Paper).then(|| {
            "The paper counterbalanced only HIT-IT against HIT-ITVT and does not say where the baselines came: \
             here they come first, in the order given."
                .to_owned()
        });
        let width = new.participants.to_string().len().max(2);
        let participants = (0..new.participants)
            .map(|p| {
                let sequence = design::sequence_of(p, design.sequences.len());
                let blocks = design.sequences[sequence]
                    .iter()
                    .enumerate()
                    .map(|(period, &s)| Block { period: period as u32 + 1, system: new.systems[s], trials: new.trials })
                    .collect();
                Participant { id: format!("P{:0width$}", p + 1), sequence: sequence as u32 + 1, blocks }
            })
            .collect();
        let plan = Plan {
            study: new.study.clone(),
            order: new.order,
            order_note,
            systems: new.systems.clone(),
            trials_per_system: new.trials,
            participants,
            questionnaires: new.questionnaires.clone(),
        };
        plan.check()?;
        Ok(plan)
    }

    /// Checks what the parser cannot (see the module doc).
    pub fn check(&self) -> Result<(), PlanError> {
        let id_ok = |s: &str| {
            !s.is_empty() && s.len() <= 64 && s.chars().all(|c| c.is_ascii_alphanumeric() || "-_".contains(c))
        };
        if !id_ok(&self.study) {
            return Err(error("study", "must be 1 to 64 letters, digits, - or _"));
        }
        if self.systems.is_empty() {
            return Err(error("systems", "lists no system"));
        }
        for (i, s) in self.systems.iter().enumerate() {
            if self.systems[..i].contains(s) {
                return Err(error(format!("systems[{i}]"), format!("{} is listed twice", s.as_str())));
            }
        }
        if !(1..=MAX_TRIALS).contains(&self.trials_per_system) {
            return Err(error("trials_per_system", format!("must be 1 to {MAX_TRIALS}")));
        }
        if self.participants.is_empty() || self.participants.len() > MAX_PARTICIPANTS {
            return Err(error("participant", format!("a plan has 1 to {MAX_PARTICIPANTS} participants")));
        }
        for (p, participant) in self.participants.iter().enumerate() {
            let field = |rest: &str| format!("participant[{p}]{rest}");
            let id = participant.id.trim();
            if id.is_empty() || id.len() > 120 || id.chars().any(char::is_control) || id != participant.id {
                return Err(error(field(".id"), "must be one line, 1 to 120 characters, without spaces around it"));
            }
            if self.participants[..p].iter().any(|q| q.id == participant.id) {
                return Err(error(field(".id"), format!("{id} is another participant's id too")));
            }
            if participant.sequence == 0 {
                return Err(error(field(".sequence"), "counts from 1"));
            }
            if participant.blocks.is_empty() {
                return Err(error(field(".block"), "has no block"));
            }
            for (b, block) in participant.blocks.iter().enumerate() {
                let field = |name: &str| field(&format!(".block[{b}].{name}"));
                if block.period != b as u32 + 1 {
                    return Err(error(
                        field("period"),
                        format!("is {}, expected {} (periods go 1, 2, … in order)", block.period, b + 1),
                    ));
                }
                if !self.systems.contains(&block.system) {
                    return Err(error(
                        field("system"),
                        format!("{} is not one of the study's systems", block.system.as_str()),
                    ));
                }
                if participant.blocks[..b].iter().any(|x| x.system == block.system) {
                    return Err(error(field("system"), format!("{} comes twice", block.system.as_str())));
                }
                if !(1..=MAX_TRIALS).contains(&block.trials) {
                    return Err(error(field("trials"), format!("must be 1 to {MAX_TRIALS}")));
                }
            }
        }
        for (q, questionnaire) in self.questionnaires.iter().enumerate() {
            let at = format!("questionnaire[{q}]");
            questionnaire.check(&at).map_err(|(field, problem)| error(field, problem))?;
            if self.questionnaires[..q].iter().any(|x| x.id == questionnaire.id) {
                return Err(error(at + ".id", format!("{} is another questionnaire's id too", questionnaire.id)));
            }
        }
        Ok(())
    }

    /// The questionnaire of that id.
    pub fn questionnaire(&self, id: &str) -> Option<&Questionnaire> {
        self.questionnaires.iter().find(|q| q.id == id)
    }

    /// The questionnaire `id`, if the plan asks it of `participant` in
    /// that block (a presurvey's: `None`); else what does not fit, as a
    /// sentence.
    pub fn questionnaire_for(
        &self,
        participant: &str,
        id: &str,
        system: Option<System>,
    ) -> Result<&Questionnaire, String> {
        let planned = self
            .participants
            .iter()
            .find(|p| p.id == participant)
            .ok_or_else(|| format!("participant {participant:?} is not in the plan"))?;
        let questionnaire = self.questionnaire(id).ok_or_else(|| format!("the plan has no questionnaire {id:?}"))?;
        match (questionnaire.when, system) {
            (When::Presurvey, Some(_)) => Err(format!("{id} is a presurvey: it takes no system")),
            (When::AfterBlock, None) => Err(format!("{id} is answered after a block: say which system")),
            (When::AfterBlock, Some(system)) if !planned.blocks.iter().any(|b| b.system == system) => {
                Err(format!("{participant} has no block of {} in the plan", system.as_str()))
            }
            _ => Ok(questionnaire),
        }
    }

    /// The item an answer is for, if the plan asks it of that participant
    /// in that block; else what does not fit, as a sentence.
    pub fn item_of(&self, key: &AnswerKey) -> Result<&Item, String> {
        let questionnaire = self.questionnaire_for(&key.participant, &key.questionnaire, key.system)?;
        let item = questionnaire
            .items
            .iter()
            .find(|i| i.id == key.item)
            .ok_or_else(|| format!("{} has no item {:?}", questionnaire.id, key.item))?;
        if !item.shown_under(key.system) {
            let system = key.system.map_or("the presurvey", System::as_str);
            return Err(format!("{}'s item {} is not asked under {system}", questionnaire.id, item.id));
        }
        Ok(item)
    }

    /// The trials the plan holds.
    pub fn trial_count(&self) -> u32 {
        self.participants.iter().flat_map(|p| &p.blocks).map(|b| b.trials).sum()
    }
}

/// A place in the plan: a participant's block and a trial of it (indices
/// from 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct Step {
    pub participant: usize,
    pub block: usize,
    pub trial: u32,
}

impl Step {
    /// As the study page shows it: `P03 · 2nd of 4 systems: HIT-IT · trial 4 of 6`.
    pub fn describe(&self, plan: &Plan) -> Option<String> {
        let participant = plan.participants.get(self.participant)?;
        let block = participant.blocks.get(self.block)?;
        Some(format!(
            "{} · {} of {} systems: {} · trial {} of {}",
            participant.id,
            ordinal(self.block + 1),
            participant.blocks.len(),
            block.system.label(),
            self.trial + 1,
            block.trials
        ))
    }

    /// As the protocol carries it (`study_progress`).
    pub fn wire(&self, plan: &Plan) -> Option<StudyStep> {
        let participant = plan.participants.get(self.participant)?;
        let block = participant.blocks.get(self.block)?;
        Some(StudyStep {
            participant: participant.id.clone(),
            period: block.period,
            periods: participant.blocks.len() as u32,
            system: block.system,
            trial: self.trial + 1,
            trials: block.trials,
            label: self.describe(plan)?,
        })
    }

    /// The step after this one in the plan, if any.
    pub fn next(&self, plan: &Plan) -> Option<Step> {
        let participant = plan.participants.get(self.participant)?;
        let block = participant.blocks.get(self.block)?;
        if self.trial + 1 < block.trials {
            return Some(Step { trial: self.trial + 1, ..*self });
        }
        if self.block + 1 < participant.blocks.len() {
            return Some(Step { block: self.block + 1, trial: 0, ..*self });
        }
        (self.participant + 1 < plan.participants.len()).then_some(Step {
            participant: self.participant + 1,
            block: 0,
            trial: 0,
        })
    }
}

/// 1st, 2nd, 3rd, 4th, …, 11th, 12th, 13th, 21st.
fn ordinal(n: usize) -> String {
    let suffix = match (n % 10, n % 100) {
        (_, 11..=13) => "th",
        (1, _) => "st",
        (2, _) => "nd",
        (3, _) => "rd",
        _ => "th",
    };
    format!("{n}{suffix}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn new(order: Order, participants: usize) -> NewPlan {
        NewPlan {
            study: "replication".into(),
            participants,
            systems: System::ALL.to_vec(),
            trials: 6,
            order,
            questionnaires: vec![crate::study::questionnaire::paper_presurvey()],
        }
    }

    #[test]
    fn a_balanced_plan_gives_the_sequences_in_turn_with_their_periods() {
        let plan = Plan::new(&new(Order::BalancedLatin, 10)).unwrap();
        assert_eq!(plan.participants.len(), 10);
        assert_eq!(plan.participants[0].id, "P01");
        let sequences: Vec<u32> = plan.participants.iter().map(|p| p.sequence).collect();
        assert_eq!(sequences, [1, 2, 3, 4, 1, 2, 3, 4, 1, 2]);
        let first: Vec<System> = plan.participants[0].blocks.iter().map(|b| b.system).collect();
        // Williams's first row over (coexistence, cooperation, hit-it, hit-itvt): 1, 2, 4, 3.
        assert_eq!(first, [System::Coexistence, System::Cooperation, System::HitItvt, System::HitIt]);
        assert_eq!(plan.participants[4].blocks, plan.participants[0].blocks);
        assert_eq!(plan.trial_count(), 240);
    }

    #[test]
    fn the_papers_plan_puts_the_baselines_first_and_says_so() {
        let plan = Plan::new(&new(Order::Paper, 10)).unwrap();
        assert!(plan.order_note.as_deref().unwrap().contains("baselines"));
        let last_two = |p: &Participant| (p.blocks[2].system, p.blocks[3].system);
        assert_eq!(last_two(&plan.participants[0]), (System::HitIt, System::HitItvt));
        assert_eq!(last_two(&plan.participants[1]), (System::HitItvt, System::HitIt));
        let first_it = plan.participants.iter().filter(|p| p.blocks[2].system == System::HitIt).count();
        assert_eq!(first_it, 5, "half the participants each way");
        let without = NewPlan { systems: vec![System::Coexistence, System::HitIt], ..new(Order::Paper, 4) };
        assert_eq!(Plan::new(&without).unwrap_err().field, "systems");
    }

    #[test]
    fn every_check_names_its_field() {
        let good = Plan::new(&new(Order::Fixed, 3)).unwrap();
        let broken = |edit: &dyn Fn(&mut Plan)| {
            let mut plan = good.clone();
            edit(&mut plan);
            plan.check().unwrap_err().to_string()
        };
        assert!(broken(&|p| p.study = "a b".into()).starts_with("study: "));
        assert!(broken(&|p| p.systems.push(System::HitIt)).starts_with("systems[4]: hit-it is listed twice"));
        assert!(broken(&|p| p.participants[1].id = "P01".into()).starts_with("participant[1].id: "));
        assert!(
            broken(&|p| p.participants[2].blocks[1].period = 3).starts_with("participant[2].block[1].period: is 3")
        );
        assert!(
            broken(&|p| p.participants[0].blocks[3].system = System::HitIt)
                .starts_with("participant[0].block[3].system: hit-it comes twice")
        );
        assert!(broken(&|p| p.participants[0].blocks[0].trials = 0).starts_with("participant[0].block[0].trials: "));
        let two = Plan { systems: vec![System::HitIt, System::HitItvt], ..good.clone() };
        assert!(two.check().unwrap_err().to_string().contains("is not one of the study's systems"));
    }

    #[test]
    fn a_step_reads_as_the_study_page_shows_it_and_walks_the_plan() {
        let plan = Plan::new(&NewPlan { trials: 2, ..new(Order::BalancedLatin, 3) }).unwrap();
        let step = Step { participant: 2, block: 1, trial: 1 };
        assert_eq!(step.describe(&plan).unwrap(), "P03 · 2nd of 4 systems: HIT-ITVT · trial 2 of 2");
        assert_eq!(step.next(&plan), Some(Step { participant: 2, block: 2, trial: 0 }));
        let mut at = Step { participant: 0, block: 0, trial: 0 };
        let mut steps = 1;
        while let Some(next) = at.next(&plan) {
            at = next;
            steps += 1;
        }
        assert_eq!(steps, plan.trial_count());
        assert_eq!(
            (ordinal(1), ordinal(12), ordinal(22), ordinal(113)),
            ("1st".into(), "12th".into(), "22nd".into(), "113th".into())
        );
    }
}
