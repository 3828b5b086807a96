//! The call log of the decision flow: every call a cell makes into its
//! [`Itvt`](crate::flow::itvt::Itvt), in order, with its time. A recording keeps it
//! (`/tandem/flow_inputs`), and what-if replay ([`crate::session::replay`])
//! feeds the same calls to a new flow.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::flow::itvt::ItvtConfig;
use crate::flow::thresholds::Thresholds;

/// One call of the live loop into the ITVT flow.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "call", rename_all = "snake_case")]
pub enum FlowInput {
    /// A trial starts: a new flow with this configuration.
    Start { config: ItvtConfig },
    /// [`Itvt::observe_force`](crate::flow::itvt::Itvt::observe_force).
    Force { t: f64, force_n: f64 },
    /// [`Itvt::track`](crate::flow::itvt::Itvt::track).
    Track {
        t: f64,
        #[serde(with = "crate::xyz::point")]
        #[schemars(with = "[f64; 3]")]
        wrist: Point3<f64>,
        #[serde(default, skip_serializing_if = "Option::is_none", with = "crate::xyz::option_point")]
        #[schemars(with = "Option<[f64; 3]>")]
        end_effector: Option<Point3<f64>>,
    },
    /// [`Itvt::pop_task`](crate::flow::itvt::Itvt::pop_task): the controller took the next queued push.
    PopTask { t: f64 },
    /// [`Itvt::set_thresholds`](crate::flow::itvt::Itvt::set_thresholds).
    Thresholds { t: f64, thresholds: Thresholds },
}

impl FlowInput {
    /// The sample time of the call (0 for a trial's start).
    pub fn t(&self) -> f64 {
        match self {
            FlowInput::Start { .. } => 0.0,
            FlowInput::Force { t, .. }
            | FlowInput::Track { t, .. }
            | FlowInput::PopTask { t }
            | FlowInput::Thresholds { t, .. } => *t,
        }
    }
}

/// One recorded batch of calls: the `/tandem/flow_inputs` message.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct FlowInputs {
    /// Session time at the start of the batch's trial (s): a call's session
    /// time is this plus its `t`.
    pub trial_start_s: f64,
    pub inputs: Vec<FlowInput>,
}

/// Many batches' calls, packed for a what-if over a whole session: an
/// hour holds about two million calls, nearly all force samples at
/// 500 Hz, which as [`FlowInput`] values (the size of the largest, a
/// trial's configuration) would take hundreds of megabytes of a browser's
/// memory. Here a call is a byte of kind and its numbers in the column of
/// that kind: 17 bytes a force sample, about 40 MB an hour. Built once
/// from the recorded batches ([`CallLog::push`], in log-time order) and
/// read back, the same calls with the same bits, by [`CallLog::calls`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CallLog {
    kinds: Vec<Kind>,
    /// The batches' `trial_start_s`, one per [`Kind::TrialStart`].
    trial_starts_s: Vec<f64>,
    starts: Vec<ItvtConfig>,
    /// `[t, force_n]`.
    forces: Vec<[f64; 2]>,
    /// `[t, wrist x, y, z]`; an end effector, when there is one, in `end_effectors`.
    tracks: Vec<[f64; 4]>,
    end_effectors: Vec<[f64; 3]>,
    pops: Vec<f64>,
    thresholds: Vec<(f64, Thresholds)>,
}

/// Which column a [`CallLog`] entry's fields are in.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// Not a call: the following calls' batches start their trial at the
    /// next `trial_starts_s`.
    TrialStart,
    Start,
    Force,
    Track,
    TrackWithEndEffector,
    PopTask,
    Thresholds,
}

impl CallLog {
    /// Appends a batch's calls (batches in the order they were logged).
    pub fn push(&mut self, batch: &FlowInputs) {
        if self.trial_starts_s.last() != Some(&batch.trial_start_s) {
            self.kinds.push(Kind::TrialStart);
            self.trial_starts_s.push(batch.trial_start_s);
        }
        for input in &batch.inputs {
            let kind = match input {
                FlowInput::Start { config } => {
                    self.starts.push(config.clone());
                    Kind::Start
                }
                FlowInput::Force { t, force_n } => {
                    self.forces.push([*t, *force_n]);
                    Kind::Force
                }
                FlowInput::Track { t, wrist, end_effector } => {
                    self.tracks.push([*t, wrist.x, wrist.y, wrist.z]);
                    match end_effector {
                        Some(e) => {
                            self.end_effectors.push([e.x, e.y, e.z]);
                            Kind::TrackWithEndEffector
                        }
                        None => Kind::Track,
                    }
                }
                FlowInput::PopTask { t } => {
                    self.pops.push(*t);
                    Kind::PopTask
                }
                FlowInput::Thresholds { t, thresholds } => {
                    self.thresholds.push((*t, *thresholds));
                    Kind::Thresholds
                }
            };
            self.kinds.push(kind);
        }
    }

    /// How many calls the log holds.
    pub fn len(&self) -> usize {
        self.kinds.len() - self.trial_starts_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Every call in the order pushed, with its batch's `trial_start_s`.
    pub fn calls(&self) -> impl Iterator<Item = (f64, FlowInput)> + '_ {
        let mut at = Columns::default();
        let mut trial_start_s = 0.0;
        self.kinds.iter().filter_map(move |kind| {
            let input = match kind {
                Kind::TrialStart => {
                    trial_start_s = self.trial_starts_s[at.next(Kind::TrialStart)];
                    return None;
                }
                Kind::Start => FlowInput::Start { config: self.starts[at.next(*kind)].clone() },
                Kind::Force => {
                    let [t, force_n] = self.forces[at.next(*kind)];
                    FlowInput::Force { t, force_n }
                }
                Kind::Track | Kind::TrackWithEndEffector => {
                    let [t, x, y, z] = self.tracks[at.next(Kind::Track)];
                    let end_effector = (*kind == Kind::TrackWithEndEffector)
                        .then(|| Point3::from(self.end_effectors[at.next(Kind::TrackWithEndEffector)]));
                    FlowInput::Track { t, wrist: Point3::new(x, y, z), end_effector }
                }
                Kind::PopTask => FlowInput::PopTask { t: self.pops[at.next(*kind)] },
                Kind::Thresholds => {
                    let (t, thresholds) = self.thresholds[at.next(*kind)];
                    FlowInput::Thresholds { t, thresholds }
                }
            };
            Some((trial_start_s, input))
        })
    }
}

/// The next unread entry of each column, while reading a [`CallLog`].
#[derive(Default)]
struct Columns([usize; 7]);

impl Columns {
    /// The next entry of `kind`'s column (an end effector's column is
    /// [`Kind::TrackWithEndEffector`]'s; a track's wrist, both tracks').
    fn next(&mut self, kind: Kind) -> usize {
        let at = &mut self.0[kind as usize];
        *at += 1;
        *at - 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(trial_start_s: f64, inputs: Vec<FlowInput>) -> FlowInputs {
        FlowInputs { trial_start_s, inputs }
    }

    #[test]
    fn a_call_log_gives_back_every_call_in_order_with_its_trial_and_the_same_bits() {
        let config = ItvtConfig { kappa: 0.5, ..ItvtConfig::new(Vec::new()) };
        let wrist = Point3::new(0.1, -0.2, 0.30000000000000004);
        let batches = [
            batch(0.0, vec![FlowInput::Start { config: config.clone() }, FlowInput::Force { t: 0.0, force_n: 0.1 }]),
            batch(
                0.0,
                vec![
                    FlowInput::Track { t: 0.033, wrist, end_effector: None },
                    FlowInput::Track { t: 0.066, wrist, end_effector: Some(Point3::new(1.0, 2.0, f64::MIN_POSITIVE)) },
                    FlowInput::PopTask { t: 0.07 },
                    FlowInput::Thresholds {
                        t: 0.08,
                        thresholds: Thresholds { align_dwell_s: 4.5, ..Thresholds::default() },
                    },
                ],
            ),
            batch(190.25, vec![FlowInput::Start { config }, FlowInput::Force { t: 1e-300, force_n: -0.0 }]),
            batch(190.25, vec![]),
        ];
        let mut log = CallLog::default();
        batches.iter().for_each(|b| log.push(b));
        let expected: Vec<(f64, FlowInput)> =
            batches.iter().flat_map(|b| b.inputs.iter().map(|i| (b.trial_start_s, i.clone()))).collect();
        let got: Vec<(f64, FlowInput)> = log.calls().collect();
        assert_eq!(log.len(), expected.len());
        assert_eq!(got, expected);
        // The same bits, -0.0 included (== does not tell it from 0.0).
        let bits = |calls: &[(f64, FlowInput)]| serde_json::to_string(calls).unwrap();
        assert_eq!(bits(&got), bits(&expected));
        assert!(CallLog::default().is_empty() && CallLog::default().calls().next().is_none());
    }
}
