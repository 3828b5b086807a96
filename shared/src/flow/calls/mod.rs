//! The call log of the decision flow: every call a cell makes into its
//! [`Itvt`](crate::flow::itvt::Itvt), in order, with its time. A recording keeps it
//! (`/tandem/flow_inputs`), and what-if replay ([`crate::session::replay`])
//! feeds the same calls to a new flow.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::flow::itvt::ItvtConfig;
use crate::flow::thresholds::Thresholds;

pub mod packed;

pub use packed::{Call, CallsError, PackedCalls};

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
/// that kind, as in the file ([`PackedCalls`]): 17 bytes a force sample,
/// about 40 MB an hour. Built once from the recorded batches
/// ([`CallLog::push`], in log-time order) and read back, the same calls
/// with the same bits, by [`CallLog::calls`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct CallLog {
    /// A [`Call`] byte per call, and [`TRIAL_START`] before each batch
    /// whose trial starts elsewhere than the previous batch's.
    calls: Vec<u8>,
    /// The batches' `trial_start_s`, one per [`TRIAL_START`].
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

/// The next unread entry of each kind's columns, while reading calls (a
/// track's wrist is [`Call::Track`]'s for both kinds of track; column 0 is
/// free for [`CallLog`]'s trial starts).
#[derive(Default)]
struct Cursor([usize; 7]);

impl Cursor {
    fn next(&mut self, call: Call) -> usize {
        self.next_of(call as usize)
    }

    fn next_of(&mut self, column: usize) -> usize {
        let at = &mut self.0[column];
        *at += 1;
        *at - 1
    }
}

/// Not a call, in [`CallLog`]'s bytes: the following calls' batches start
/// their trial at the next `trial_starts_s`.
const TRIAL_START: u8 = 0;

impl CallLog {
    /// Appends a batch's calls (batches in the order they were logged). A
    /// batch whose columns do not match its calls, or whose JSON does not
    /// read, is an error and adds nothing.
    pub fn push(&mut self, batch: &PackedCalls) -> Result<(), CallsError> {
        batch.check()?;
        let starts =
            batch.start_config_json.iter().map(|s| packed::call_json(s)).collect::<Result<Vec<ItvtConfig>, _>>()?;
        let thresholds =
            batch.thresholds_json.iter().map(|s| packed::call_json(s)).collect::<Result<Vec<Thresholds>, _>>()?;
        if self.trial_starts_s.last() != Some(&batch.trial_start_s) {
            self.calls.push(TRIAL_START);
            self.trial_starts_s.push(batch.trial_start_s);
        }
        self.calls.extend_from_slice(&batch.calls);
        self.starts.extend(starts);
        self.forces.extend(batch.force_t_s.iter().zip(&batch.force_n).map(|(t, f)| [*t, *f]));
        let wrists = batch.wrist_m.chunks_exact(3);
        self.tracks.extend(batch.track_t_s.iter().zip(wrists).map(|(t, w)| [*t, w[0], w[1], w[2]]));
        self.end_effectors.extend(batch.end_effector_m.chunks_exact(3).map(|e| [e[0], e[1], e[2]]));
        self.pops.extend_from_slice(&batch.pop_task_t_s);
        self.thresholds.extend(batch.thresholds_t_s.iter().copied().zip(thresholds));
        Ok(())
    }

    /// How many calls the log holds.
    pub fn len(&self) -> usize {
        self.calls.len() - self.trial_starts_s.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Every call in the order pushed, with its batch's `trial_start_s`.
    pub fn calls(&self) -> impl Iterator<Item = (f64, FlowInput)> + '_ {
        let mut at = Cursor::default();
        let mut trial_start_s = 0.0;
        self.calls.iter().filter_map(move |&byte| {
            if byte == TRIAL_START {
                trial_start_s = self.trial_starts_s[at.next_of(TRIAL_START as usize)];
                return None;
            }
            // Every other byte is a call's: they were checked when pushed.
            let input = match Call::from_byte(byte).ok()? {
                Call::Start => FlowInput::Start { config: self.starts[at.next(Call::Start)].clone() },
                Call::Force => {
                    let [t, force_n] = self.forces[at.next(Call::Force)];
                    FlowInput::Force { t, force_n }
                }
                call @ (Call::Track | Call::TrackWithEndEffector) => {
                    let [t, x, y, z] = self.tracks[at.next(Call::Track)];
                    let end_effector = (call == Call::TrackWithEndEffector)
                        .then(|| Point3::from(self.end_effectors[at.next(Call::TrackWithEndEffector)]));
                    FlowInput::Track { t, wrist: Point3::new(x, y, z), end_effector }
                }
                Call::PopTask => FlowInput::PopTask { t: self.pops[at.next(Call::PopTask)] },
                Call::Thresholds => {
                    let (t, thresholds) = self.thresholds[at.next(Call::Thresholds)];
                    FlowInput::Thresholds { t, thresholds }
                }
            };
            Some((trial_start_s, input))
        })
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
        batches.iter().for_each(|b| log.push(&PackedCalls::pack(b.trial_start_s, &b.inputs)).unwrap());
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
