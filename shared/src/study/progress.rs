//! Where a study stands: its plan against the trials its recordings hold,
//! in the order they ended. `tandem serve --study` will show it ("P03 ·
//! 2nd of 4 systems: HIT-IT · trial 4 of 6") and take its next step from
//! it; a report lists its deviations.
//!
//! Conventions, pinned here:
//! - Every trial that ended takes its place in the plan, completed or
//!   invalid. An invalid trial is excluded from the figures, not done
//!   again: the paper's 57 HIT-ITVT trials are what its exclusions left of
//!   the 60 planned (Sec. V-A). A trial done again is a deviation.
//! - A trial belongs to the block of its participant and its system. The
//!   blocks fill in the plan's order: each trial for a later block while an
//!   earlier one has trials to go is out of order, and the earlier block's
//!   missing trials are skipped, listed once per block (both deviations).
//!   The trial still counts in its own block, where the figures look for
//!   it, and the plan still asks for the skipped ones.
//! - Participants may come in any order (a lab schedules them as they
//!   come): the next step is the last trial's participant's, while that
//!   participant has trials to go, else the first unfinished participant's
//!   in the plan.
//! - A trial that fits no block (a participant or a system the plan does
//!   not have for them) is a deviation and fills nothing.
//! - A questionnaire is due once its time has come and until it is
//!   answered: a presurvey from when its participant is the next step's or
//!   has a trial ended; an after-block one once its block has all its
//!   planned trials ended (invalid ones count: they took place).

use super::plan::{Plan, Step};
use super::questionnaire::When;
use crate::protocol::study::{QuestionnaireDue, StudyProgress};
use crate::protocol::trial::Outcome;
use crate::robot::controller::System;

/// A trial that ended, as its recording tells it.
#[derive(Debug, Clone, PartialEq)]
pub struct EndedTrial {
    /// The participant's id, as the study fields recorded it.
    pub participant: String,
    /// The system in force during the trial.
    pub system: System,
    pub outcome: Outcome,
}

/// How a trial departs from the plan.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Departure {
    /// The plan has no such participant.
    UnknownParticipant,
    /// The participant has no block of this system.
    SystemNotPlanned,
    /// The block already had all its planned trials: this one is done again.
    Repeated,
    /// An earlier block of the participant still had trials to go.
    OutOfOrder {
        /// The block the plan had next (index into the participant's).
        expected_block: usize,
    },
}

/// A deviation: which ended trial (its index in the list given) and how.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Deviation {
    pub trial: usize,
    pub departure: Departure,
}

/// A plan's state after the trials given.
#[derive(Debug, Clone, PartialEq)]
pub struct Progress {
    /// Trials ended per participant and block (the plan's indices), at most
    /// the block's planned trials (a repeat is a deviation, not a count).
    pub ended: Vec<Vec<u32>>,
    /// The next planned trial, or none when every block is full.
    pub next: Option<Step>,
    /// Every departure from the plan, in the trials' order.
    pub deviations: Vec<Deviation>,
    /// Planned trials a participant moved on from without doing them:
    /// each block left with fewer trials than planned when a later block
    /// of the same participant got one.
    pub skipped: Vec<Skipped>,
}

/// Trials a block was left without.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Skipped {
    pub participant: usize,
    pub block: usize,
    /// How many of the block's planned trials it lacked when left.
    pub trials: u32,
}

impl Progress {
    /// The plan's state after `trials`, in the order they ended.
    pub fn of(plan: &Plan, trials: &[EndedTrial]) -> Progress {
        let mut ended: Vec<Vec<u32>> = plan.participants.iter().map(|p| vec![0; p.blocks.len()]).collect();
        let mut deviations = Vec::new();
        let mut skipped: Vec<Skipped> = Vec::new();
        let mut last_participant = None;
        for (i, trial) in trials.iter().enumerate() {
            let deviation = |departure| Deviation { trial: i, departure };
            let Some(p) = plan.participants.iter().position(|x| x.id == trial.participant) else {
                deviations.push(deviation(Departure::UnknownParticipant));
                continue;
            };
            last_participant = Some(p);
            let blocks = &plan.participants[p].blocks;
            let Some(b) = blocks.iter().position(|x| x.system == trial.system) else {
                deviations.push(deviation(Departure::SystemNotPlanned));
                continue;
            };
            if ended[p][b] >= blocks[b].trials {
                deviations.push(deviation(Departure::Repeated));
                continue;
            }
            if let Some(expected) = (0..b).find(|&e| ended[p][e] < blocks[e].trials) {
                deviations.push(deviation(Departure::OutOfOrder { expected_block: expected }));
                for e in expected..b {
                    let missing = blocks[e].trials - ended[p][e];
                    if missing > 0 && !skipped.iter().any(|s| s.participant == p && s.block == e) {
                        skipped.push(Skipped { participant: p, block: e, trials: missing });
                    }
                }
            }
            ended[p][b] += 1;
        }
        let next_of = |p: usize| {
            let blocks = &plan.participants[p].blocks;
            (0..blocks.len()).find(|&b| ended[p][b] < blocks[b].trials).map(|b| Step {
                participant: p,
                block: b,
                trial: ended[p][b],
            })
        };
        let next = last_participant.and_then(next_of).or_else(|| (0..plan.participants.len()).find_map(next_of));
        Progress { ended, next, deviations, skipped }
    }

    /// Trials ended, of those planned.
    pub fn done(&self) -> u32 {
        self.ended.iter().flatten().sum()
    }

    /// The questionnaires due, in the plan's order (the module doc has
    /// when); `answered` says whether a participant has answered a
    /// questionnaire after a block (`None`: a presurvey).
    pub fn due(&self, plan: &Plan, answered: &dyn Fn(&str, &str, Option<System>) -> bool) -> Vec<QuestionnaireDue> {
        let mut due = Vec::new();
        for (p, participant) in plan.participants.iter().enumerate() {
            let started = self.ended[p].iter().any(|&n| n > 0) || self.next.is_some_and(|s| s.participant == p);
            for questionnaire in &plan.questionnaires {
                let systems: Vec<Option<System>> = match questionnaire.when {
                    When::Presurvey if started => vec![None],
                    When::Presurvey => vec![],
                    When::AfterBlock => participant
                        .blocks
                        .iter()
                        .zip(&self.ended[p])
                        .filter(|(block, ended)| **ended >= block.trials)
                        .map(|(block, _)| Some(block.system))
                        .collect(),
                };
                for system in systems {
                    if !answered(&participant.id, &questionnaire.id, system) {
                        let after = system.map_or(String::new(), |s| format!(" · {}", s.label()));
                        due.push(QuestionnaireDue {
                            participant: participant.id.clone(),
                            questionnaire: questionnaire.id.clone(),
                            system,
                            label: format!("{} · {}{after}", participant.id, questionnaire.title),
                        });
                    }
                }
            }
        }
        due
    }

    /// As the protocol carries it (`study_progress`); `trials` are the
    /// ones this progress was made of.
    pub fn message(
        &self,
        plan: &Plan,
        trials: &[EndedTrial],
        answered: &dyn Fn(&str, &str, Option<System>) -> bool,
    ) -> StudyProgress {
        StudyProgress {
            study: plan.study.clone(),
            ended: self.done(),
            planned: plan.trial_count(),
            next: self.next.and_then(|step| step.wire(plan)),
            deviations: self.deviations.iter().map(|d| d.departure.describe(plan, &trials[d.trial])).collect(),
            questionnaires_due: self.due(plan, answered),
        }
    }
}

impl Departure {
    /// As a report lists it.
    pub fn describe(&self, plan: &Plan, trial: &EndedTrial) -> String {
        let system = trial.system.label();
        match self {
            Departure::UnknownParticipant => format!("{} is no participant of the plan", trial.participant),
            Departure::SystemNotPlanned => format!("{} has no {system} block in the plan", trial.participant),
            Departure::Repeated => format!("{}'s {system} block already had its trials: done again", trial.participant),
            Departure::OutOfOrder { expected_block } => {
                let expected = plan
                    .participants
                    .iter()
                    .find(|p| p.id == trial.participant)
                    .and_then(|p| p.blocks.get(*expected_block))
                    .map_or("?", |b| b.system.label());
                format!("{} did {system} out of order: the plan had {expected} next", trial.participant)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::study::plan::{NewPlan, Order};

    fn plan() -> Plan {
        Plan::new(&NewPlan {
            study: "s".into(),
            participants: 3,
            systems: System::ALL.to_vec(),
            trials: 2,
            order: Order::BalancedLatin,
            questionnaires: Vec::new(),
        })
        .unwrap()
    }

    fn ended(participant: &str, system: System, outcome: Outcome) -> EndedTrial {
        EndedTrial { participant: participant.into(), system, outcome }
    }

    /// The trials of the plan's steps, from the first, `n` of them.
    fn by_the_plan(plan: &Plan, n: u32) -> Vec<EndedTrial> {
        let mut step = Some(Step { participant: 0, block: 0, trial: 0 });
        let mut trials = Vec::new();
        for _ in 0..n {
            let at = step.unwrap();
            let p = &plan.participants[at.participant];
            trials.push(ended(&p.id, p.blocks[at.block].system, Outcome::Completed));
            step = at.next(plan);
        }
        trials
    }

    #[test]
    fn a_questionnaire_is_due_once_its_time_has_come_and_until_it_is_answered() {
        use crate::study::questionnaire::{paper_post, paper_presurvey};
        let plan = Plan { questionnaires: vec![paper_presurvey(), paper_post()], ..plan() };
        let labels = |n: u32, answered: &dyn Fn(&str, &str, Option<System>) -> bool| -> Vec<String> {
            Progress::of(&plan, &by_the_plan(&plan, n)).due(&plan, answered).into_iter().map(|d| d.label).collect()
        };
        let none = |_: &str, _: &str, _: Option<System>| false;
        assert_eq!(labels(0, &none), ["P01 · Before the study"], "the next participant's presurvey");
        assert_eq!(labels(1, &none), ["P01 · Before the study"], "a block is due once all its trials ended");
        let first = plan.participants[0].blocks[0].system;
        let after_first = format!("P01 · After working with this system · {}", first.label());
        assert_eq!(labels(2, &none), ["P01 · Before the study".to_owned(), after_first.clone()]);
        let presurvey_answered = |_: &str, q: &str, _: Option<System>| q == "presurvey";
        assert_eq!(labels(2, &presurvey_answered), [after_first]);
        // P01 done (8 trials), P02 next: P01's four blocks and P02's presurvey.
        let due = labels(8, &presurvey_answered);
        assert_eq!(due.len(), 4, "{due:?}");
        assert_eq!(labels(8, &none).last().unwrap(), "P02 · Before the study");
    }

    #[test]
    fn following_the_plan_walks_its_steps_and_ends_with_none() {
        let plan = plan();
        for n in 0..plan.trial_count() {
            let progress = Progress::of(&plan, &by_the_plan(&plan, n));
            let mut expected = Some(Step { participant: 0, block: 0, trial: 0 });
            for _ in 0..n {
                expected = expected.unwrap().next(&plan);
            }
            assert_eq!(progress.next, expected, "after {n} trials");
            assert_eq!(progress.done(), n);
            assert!(progress.deviations.is_empty() && progress.skipped.is_empty());
        }
        let all = Progress::of(&plan, &by_the_plan(&plan, plan.trial_count()));
        assert_eq!((all.next, all.done()), (None, plan.trial_count()));
    }

    #[test]
    fn an_invalid_trial_takes_its_place_and_doing_it_again_is_a_deviation() {
        let plan = plan();
        let first = plan.participants[0].blocks[0].system;
        let trials = [
            ended("P01", first, Outcome::Invalid),
            ended("P01", first, Outcome::Completed),
            ended("P01", first, Outcome::Completed),
        ];
        let progress = Progress::of(&plan, &trials);
        assert_eq!(progress.ended[0][0], 2, "the invalid trial counts as done");
        assert_eq!(progress.deviations, [Deviation { trial: 2, departure: Departure::Repeated }]);
        assert_eq!(progress.next, Some(Step { participant: 0, block: 1, trial: 0 }));
        assert_eq!(
            Departure::Repeated.describe(&plan, &trials[2]),
            "P01's Coexistence block already had its trials: done again"
        );
        let message = progress.message(&plan, &trials, &|_, _, _| false);
        assert_eq!((message.study.as_str(), message.ended, message.planned), ("s", 2, 24));
        let next = message.next.unwrap();
        let second = plan.participants[0].blocks[1];
        assert_eq!((next.participant.as_str(), next.period, next.periods), ("P01", 2, 4));
        assert_eq!((next.system, next.trial, next.trials), (second.system, 1, 2));
        assert_eq!(next.label, format!("P01 · 2nd of 4 systems: {} · trial 1 of 2", second.system.label()));
        assert_eq!(message.deviations, ["P01's Coexistence block already had its trials: done again"]);
    }

    #[test]
    fn a_block_out_of_order_counts_in_its_own_block_and_the_one_left_is_skipped() {
        let plan = plan();
        let blocks = &plan.participants[1].blocks;
        let trials =
            [ended("P02", blocks[0].system, Outcome::Completed), ended("P02", blocks[2].system, Outcome::Completed)];
        let progress = Progress::of(&plan, &trials);
        assert_eq!(progress.ended[1], [1, 0, 1, 0]);
        assert_eq!(
            progress.deviations,
            [Deviation { trial: 1, departure: Departure::OutOfOrder { expected_block: 0 } }]
        );
        assert_eq!(
            progress.skipped,
            [Skipped { participant: 1, block: 0, trials: 1 }, Skipped { participant: 1, block: 1, trials: 2 }]
        );
        assert_eq!(progress.next, Some(Step { participant: 1, block: 0, trial: 1 }), "the plan still asks for them");
        let text = progress.deviations[0].departure.describe(&plan, &trials[1]);
        assert_eq!(
            text,
            format!(
                "P02 did {} out of order: the plan had {} next",
                blocks[2].system.label(),
                blocks[0].system.label()
            )
        );
    }

    #[test]
    fn the_next_step_stays_with_the_last_participant_then_takes_the_first_unfinished() {
        let plan = plan();
        let p3 = &plan.participants[2].blocks;
        let progress = Progress::of(&plan, &[ended("P03", p3[0].system, Outcome::Completed)]);
        assert_eq!(progress.next, Some(Step { participant: 2, block: 0, trial: 1 }));
        let mut trials: Vec<EndedTrial> = p3
            .iter()
            .flat_map(|b| [ended("P03", b.system, Outcome::Completed), ended("P03", b.system, Outcome::Completed)])
            .collect();
        assert_eq!(Progress::of(&plan, &trials).next, Some(Step { participant: 0, block: 0, trial: 0 }));
        trials.insert(0, ended("P01", plan.participants[0].blocks[0].system, Outcome::Completed));
        assert_eq!(Progress::of(&plan, &trials).next, Some(Step { participant: 0, block: 0, trial: 1 }));
    }

    #[test]
    fn a_trial_that_fits_no_block_fills_nothing() {
        let mut plan = plan();
        plan.participants[0].blocks.truncate(3);
        let missing =
            System::ALL.into_iter().find(|s| plan.participants[0].blocks.iter().all(|b| b.system != *s)).unwrap();
        let trials = [ended("P99", System::HitIt, Outcome::Completed), ended("P01", missing, Outcome::Completed)];
        let progress = Progress::of(&plan, &trials);
        assert_eq!(progress.done(), 0);
        let kinds: Vec<&Departure> = progress.deviations.iter().map(|d| &d.departure).collect();
        assert_eq!(kinds, [&Departure::UnknownParticipant, &Departure::SystemNotPlanned]);
        assert_eq!(progress.next, Some(Step { participant: 0, block: 0, trial: 0 }));
    }
}
