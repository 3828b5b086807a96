//! The paper's own figures, as printed (Sec. V-B, V-C: Tables I, II and
//! III), for `tandem eval --table` and `tandem study report --paper` to
//! show beside theirs. One copy, so the two cannot disagree about what
//! the paper says.
//!
//! Tables I and II print mean ± SD over trials (HIT-IT's energy, 13.39 ±
//! 10.10 J over 59 trials, cannot be a standard error); Table III prints
//! mean ± SE over the 10 participants, as its caption says. Table III's
//! constructs are the ids of [`super::questionnaire::paper_post`].

use crate::robot::controller::System;

/// One cell as the paper prints it: a mean, with its "±" if it has one.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Printed {
    pub mean: f64,
    pub pm: Option<f64>,
}

/// A metric of Tables I and II.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Metric {
    Completion,
    RobotPath,
    HumanPath,
    HumanForce,
    HumanEnergy,
    Failures,
    Recoveries,
    Abnormal,
}

fn p(mean: f64, pm: f64) -> Option<Printed> {
    Some(Printed { mean, pm: Some(pm) })
}

fn bare(mean: f64) -> Option<Printed> {
    Some(Printed { mean, pm: None })
}

/// Table I's trials of a system: those left after the exclusions.
pub fn table_i_n(system: System) -> Option<usize> {
    Some(match system {
        System::Coexistence | System::Cooperation => 60,
        System::HitIt => 59,
        System::HitItvt => 57,
    })
}

/// Table I: each system's valid trials (60, 60, 59, 57).
pub fn table_i(system: System, metric: Metric) -> Option<Printed> {
    use Metric::*;
    match (system, metric) {
        (System::Coexistence, Completion) => p(103.08, 8.50),
        (System::Coexistence, RobotPath) => p(2.96, 0.22),
        (System::Coexistence, HumanPath) => p(6.72, 1.86),
        (System::Coexistence, Failures) => bare(1.84),
        (System::Cooperation, Completion) => p(64.47, 11.73),
        (System::Cooperation, RobotPath) => p(1.79, 0.19),
        (System::Cooperation, HumanPath) => p(8.90, 3.23),
        (System::Cooperation, HumanForce) => p(9.42, 1.44),
        (System::Cooperation, HumanEnergy) => p(31.83, 7.53),
        (System::Cooperation, Failures) => bare(0.0),
        (System::HitIt, Completion) => p(171.12, 45.41),
        (System::HitIt, RobotPath) => p(5.54, 1.82),
        (System::HitIt, HumanPath) => p(12.50, 4.88),
        (System::HitIt, HumanForce) => p(1.33, 0.69),
        (System::HitIt, HumanEnergy) => p(13.39, 10.10),
        (System::HitIt, Failures) => bare(0.0),
        (System::HitIt, Recoveries) => p(1.61, 0.12),
        (System::HitIt, Abnormal) => p(0.58, 0.11),
        (System::HitItvt, Completion) => p(167.14, 33.52),
        (System::HitItvt, RobotPath) => p(5.15, 1.13),
        (System::HitItvt, HumanPath) => p(12.55, 4.36),
        (System::HitItvt, HumanForce) => p(1.03, 0.59),
        (System::HitItvt, HumanEnergy) => p(8.88, 7.21),
        (System::HitItvt, Failures) => bare(0.0),
        (System::HitItvt, Recoveries) => p(1.74, 0.13),
        (System::HitItvt, Abnormal) => p(0.86, 0.12),
        _ => None,
    }
}

/// Table II's trials of a system: those with at least one abnormal event.
pub fn table_ii_n(system: System) -> Option<usize> {
    match system {
        System::HitIt => Some(21),
        System::HitItvt => Some(33),
        _ => None,
    }
}

/// Table II (no failures column: none occurred in its trials).
pub fn table_ii(system: System, metric: Metric) -> Option<Printed> {
    use Metric::*;
    match (system, metric) {
        (System::HitIt, Completion) => p(202.28, 38.63),
        (System::HitIt, RobotPath) => p(6.71, 1.41),
        (System::HitIt, HumanPath) => p(15.05, 4.86),
        (System::HitIt, HumanForce) => p(1.72, 0.65),
        (System::HitIt, HumanEnergy) => p(20.49, 9.54),
        (System::HitIt, Recoveries) => p(1.62, 0.20),
        (System::HitIt, Abnormal) => p(1.62, 0.13),
        (System::HitItvt, Completion) => p(178.17, 29.15),
        (System::HitItvt, RobotPath) => p(5.57, 0.98),
        (System::HitItvt, HumanPath) => p(13.68, 3.94),
        (System::HitItvt, HumanForce) => p(1.02, 0.57),
        (System::HitItvt, HumanEnergy) => p(9.25, 7.43),
        (System::HitItvt, Recoveries) => p(1.76, 0.16),
        (System::HitItvt, Abnormal) => p(1.48, 0.11),
        _ => None,
    }
}

/// Table III: the post survey's constructs, mean ± SE over participants.
pub fn table_iii(system: System, construct: &str) -> Option<Printed> {
    let row: [Option<Printed>; 9] = match system {
        System::Coexistence => [
            p(2.4, 0.4),
            p(2.2, 0.3),
            p(2.6, 0.4),
            p(1.8, 0.3),
            p(4.1, 0.3),
            p(2.6, 0.4),
            p(1.6, 0.3),
            p(3.9, 0.4),
            None,
        ],
        System::Cooperation => {
            [p(3.0, 0.4), p(1.5, 0.3), p(2.9, 0.5), p(3.7, 0.4), p(4.3, 0.4), p(3.4, 0.4), p(2.0, 0.3), None, None]
        }
        System::HitIt => [
            p(3.4, 0.4),
            p(3.0, 0.4),
            p(2.9, 0.38),
            p(2.8, 0.3),
            p(3.4, 0.4),
            p(3.5, 0.3),
            p(2.9, 0.4),
            p(4.1, 0.3),
            p(3.7, 0.3),
        ],
        System::HitItvt => [
            p(3.9, 0.3),
            p(3.5, 0.3),
            p(2.2, 0.3),
            p(1.9, 0.3),
            p(3.7, 0.3),
            p(4.0, 0.3),
            p(2.7, 0.4),
            p(4.4, 0.2),
            p(4.7, 0.2),
        ],
    };
    TABLE_III.iter().position(|c| *c == construct).and_then(|i| row[i])
}

/// Table III's columns, in its order (the post survey's construct ids).
pub const TABLE_III: [&str; 9] = [
    "satisfaction",
    "adaptability",
    "mental-fatigue",
    "physical-fatigue",
    "safety",
    "trust",
    "efficiency",
    "task-intent",
    "interact-intent",
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_iii_names_the_post_surveys_constructs_and_its_na_cells_are_the_items_not_asked() {
        let post = crate::study::questionnaire::paper_post();
        assert_eq!(post.constructs(), TABLE_III);
        for system in System::ALL {
            for construct in TABLE_III {
                let asked = post.items_under(Some(system)).any(|i| i.construct == construct);
                assert_eq!(table_iii(system, construct).is_some(), asked, "{system:?} {construct}");
            }
        }
        assert_eq!(table_iii(System::HitItvt, "interact-intent"), p(4.7, 0.2));
        assert_eq!(table_iii(System::HitItvt, "speed"), None);
    }
}
