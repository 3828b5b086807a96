//! A simulated participant: a person of their own, for a simulated study
//! (`tandem study simulate`, or a study run live on the simulated cell).
//! Each participant gets their own seed and their own traits, drawn once
//! from that seed, wherever the simulator models people as differing. The
//! traits are about the person alone: nothing here knows the system, so
//! the simulated human still never learns which system it works with.
//!
//! The traits, and where their ranges come from:
//! - **Pace**, a factor on every self-paced element of the work: reach and
//!   guide speeds are multiplied by it; picking, aligning, re-aligning and
//!   inspecting a push (how soon a failure is noticed, and so how soon help
//!   is asked for) are divided by it. Work measurement rates qualified
//!   operators at steady work within about ±20 % of normal pace (the
//!   performance rating of time study: Freivalds and Niebel, *Niebel's
//!   Methods, Standards, and Work Design*, ch. 11), so the pace is drawn
//!   uniformly from [0.8, 1.2].
//! - **Reaction**, the person's own window of choice reaction times to an
//!   intruding robot: a window of 0.1 s placed uniformly inside the
//!   population's 0.3 to 0.5 s (`HumanParams::reaction_s`, which cites its
//!   sources). People differ in their mean choice reaction time by about
//!   that much (Kosinski's review, 2013), and each intrusion draws within
//!   the person's window.
//!
//! Waiting habits (`patience_s`, `expect_push_s`, `requests`) and the
//! chances of the tracker-fooling moves stay the workcell's: the paper
//! gives nothing to ground how people differ in them.
//!
//! Conventions, pinned here: a participant's seed is a hash of the study's
//! seed and the participant's id, so it does not depend on the order in
//! which participants come; a trial of theirs is the simulator's trial
//! `(seed, index)` with the index their trial's number within its block
//! less one, so that a participant's j-th trial under each system shares
//! its human streams, as `tandem eval`'s paired trials do.

use crate::robot::workcell::{HumanParams, Workcell};

/// The range pace is drawn from (a factor of normal pace).
pub const PACE: [f64; 2] = [0.8, 1.2];
/// The width of a person's window of reaction times (s).
pub const REACTION_WINDOW_S: f64 = 0.1;

/// One simulated participant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimParticipant {
    /// The simulator's seed for this participant's trials.
    pub seed: u64,
    /// See the module doc.
    pub pace: f64,
    /// Where the person's reaction window starts within the population's
    /// range, from 0 (its start) to 1 (its end less the window).
    pub reaction_at: f64,
}

impl SimParticipant {
    /// Participant `id` of a study simulated with `study_seed`.
    pub fn of(study_seed: u64, id: &str) -> SimParticipant {
        // FNV-1a of the id, then SplitMix64 with the study's seed: stable
        // across platforms and plans.
        let id_hash =
            id.bytes().fold(0xCBF2_9CE4_8422_2325_u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x100_0000_01B3));
        let seed = split_mix(study_seed ^ id_hash.rotate_left(17));
        let unit = |n: u64| (split_mix(seed ^ n) >> 11) as f64 / (1u64 << 53) as f64;
        SimParticipant { seed, pace: PACE[0] + (PACE[1] - PACE[0]) * unit(1), reaction_at: unit(2) }
    }

    /// `base` with its human as this person: the workcell this
    /// participant's trials run in.
    pub fn cell(&self, base: &Workcell) -> Workcell {
        Workcell { human: self.human(&base.human), ..base.clone() }
    }

    /// The workcell's human as this person.
    pub fn human(&self, base: &HumanParams) -> HumanParams {
        let slower = |[lo, hi]: [f64; 2]| [lo / self.pace, hi / self.pace];
        let [lo, hi] = base.reaction_s;
        let width = REACTION_WINDOW_S.min(hi - lo);
        let start = lo + (hi - lo - width) * self.reaction_at;
        HumanParams {
            peak_speed_mps: base.peak_speed_mps * self.pace,
            guide_speed_mps: base.guide_speed_mps * self.pace,
            pick_s: slower(base.pick_s),
            align_s: slower(base.align_s),
            realign_s: slower(base.realign_s),
            inspect_s: slower(base.inspect_s),
            reaction_s: [start, start + width],
            ..*base
        }
    }
}

fn split_mix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_participant_is_the_same_person_every_time_and_another_is_another() {
        let a = SimParticipant::of(7, "P01");
        assert_eq!(a, SimParticipant::of(7, "P01"));
        assert_ne!(a.seed, SimParticipant::of(7, "P02").seed);
        assert_ne!(a.seed, SimParticipant::of(8, "P01").seed, "another study, other people");
        let paces: Vec<f64> = (1..=200).map(|i| SimParticipant::of(3, &format!("P{i:03}")).pace).collect();
        assert!(paces.iter().all(|p| (PACE[0]..PACE[1]).contains(p)), "{paces:?}");
        let (lo, hi) = paces.iter().fold((f64::MAX, f64::MIN), |(lo, hi), p| (lo.min(*p), hi.max(*p)));
        assert!(lo < 0.85 && hi > 1.15, "the range is covered: {lo}..{hi}");
        let mean = paces.iter().sum::<f64>() / paces.len() as f64;
        assert!((mean - 1.0).abs() < 0.03, "normal pace on average: {mean}");
    }

    #[test]
    fn pace_speeds_up_every_self_paced_element_and_reaction_stays_in_the_population() {
        let base = HumanParams::default();
        let fast = SimParticipant { seed: 1, pace: 1.25, reaction_at: 1.0 };
        let human = fast.human(&base);
        assert!((human.peak_speed_mps - base.peak_speed_mps * 1.25).abs() < 1e-12);
        assert!((human.guide_speed_mps - base.guide_speed_mps * 1.25).abs() < 1e-12);
        for (person, population) in [
            (human.pick_s, base.pick_s),
            (human.align_s, base.align_s),
            (human.realign_s, base.realign_s),
            (human.inspect_s, base.inspect_s),
        ] {
            assert!(
                (person[0] * 1.25 - population[0]).abs() < 1e-12 && (person[1] * 1.25 - population[1]).abs() < 1e-12
            );
        }
        assert_eq!(
            (human.patience_s, human.expect_push_s, human.requests),
            (base.patience_s, base.expect_push_s, base.requests)
        );
        let [lo, hi] = human.reaction_s;
        assert!((hi - lo - REACTION_WINDOW_S).abs() < 1e-12 && (hi - base.reaction_s[1]).abs() < 1e-12, "{lo}..{hi}");
        let early = SimParticipant { reaction_at: 0.0, ..fast }.human(&base).reaction_s;
        assert!((early[0] - base.reaction_s[0]).abs() < 1e-12, "{early:?}");
    }
}
