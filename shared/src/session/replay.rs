//! What-if replay: the recorded calls into the ITVT flow, re-run with other
//! thresholds, and the decisions compared with the recorded ones.
//!
//! The live loop logs every call it makes into the flow ([`FlowInput`]):
//! the configuration at each trial's start, every force sample, every
//! tracking observation, every task the controller took off the queue, and
//! every threshold change. Recordings keep that log (`/tandem/flow_inputs`),
//! so [`Rerun`] can feed the same calls, in the same order, to a new flow.
//!
//! Conventions:
//! - **Open loop.** The re-run sees the recorded world: the wrist, the
//!   forces and the robot's pose are what they were, whatever the re-run
//!   decides. The controller takes a task at the recorded moments
//!   ([`FlowInput::PopTask`]), from the re-run's own queue.
//! - **What-if thresholds are a patch.** The fields the user sets hold for
//!   the whole session; the other fields follow the recorded changes. An
//!   empty [`WhatIf`] re-runs the recording exactly, to the bit (the call
//!   log keeps each double's bits, `crate::flow::calls::packed`; an older
//!   session's JSON numbers round-trip: `serde_json`'s `float_roundtrip`
//!   is on).
//! - **The trees.** A what-if may also change the flow (HIT-ITVT, HIT-IT,
//!   task only: which trees are tracked) and κ, for every trial.
//! - **Matching decisions.** A recorded and a re-run event match when they
//!   are of the same kind, about the same region, in the same trial, and
//!   within [`MATCH_WINDOW_S`] of each other (in order, greedily). An
//!   unmatched recorded event is lost (an abnormal case missed); an
//!   unmatched re-run event is gained (an abnormal case caught); a matched
//!   pair at different times is earlier or later.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};

use crate::flow::calls::{Call, CallLog, CallsError, FlowInput, PackedCalls};
use crate::flow::itvt::{ConfigError, Event, EventKind, Flow, Itvt, ItvtConfig, Mode, Tree};
use crate::flow::thresholds::{FieldError, Thresholds, ThresholdsPatch};
use crate::hit::tracker::{Observation, TrackError};
use crate::protocol::study::{LoggedNote, Note, Study, StudyMessage};
use crate::protocol::trial::{LoggedMark, TrialMark};
use crate::session::index::{Action, Decision, Logged, ModeSpan, SessionIndex, SessionPart};
use crate::session::topics;

/// Two decisions of the same kind this close in time are the same decision,
/// made earlier or later (s).
pub const MATCH_WINDOW_S: f64 = 3.0;

/// A recorded message that does not read.
#[derive(Debug, thiserror::Error)]
pub enum MessageError {
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    #[error(transparent)]
    Calls(#[from] CallsError),
}

/// Why a recording cannot be re-run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RerunError {
    #[error("the flow inputs do not start with a trial's configuration")]
    NoStart,
    #[error("the what-if thresholds do not fit the thresholds recorded at t = {t} s: {source}")]
    Thresholds { t: f64, source: FieldError },
    #[error("the recorded configuration is invalid: {0}")]
    Config(#[from] ConfigError),
    #[error("a recorded input at t = {t} s was rejected: {source}")]
    Input { t: f64, source: TrackError },
}

/// What a what-if changes. `WhatIf::default()` changes nothing.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct WhatIf {
    /// The thresholds to hold for the whole session.
    pub thresholds: ThresholdsPatch,
    /// Another flow (which trees are tracked).
    pub flow: Option<Flow>,
    /// Another κ for every group of both trees.
    pub kappa: Option<f64>,
}

impl From<ThresholdsPatch> for WhatIf {
    fn from(thresholds: ThresholdsPatch) -> Self {
        WhatIf { thresholds, ..WhatIf::default() }
    }
}

/// Re-runs recorded flow inputs, one call at a time (so a browser can feed
/// a recording as it arrives).
#[derive(Debug)]
pub struct Rerun {
    what_if: WhatIf,
    flow: Option<Itvt>,
    trial: Option<usize>,
    trial_start_s: f64,
    scratch: Vec<Event>,
    decisions: Vec<Decision>,
    modes: Vec<ModeSpan>,
}

impl Rerun {
    /// A re-run with these changes to the recording (none: exact).
    pub fn new(what_if: impl Into<WhatIf>) -> Self {
        Rerun {
            what_if: what_if.into(),
            flow: None,
            trial: None,
            trial_start_s: 0.0,
            scratch: Vec::new(),
            decisions: Vec::new(),
            modes: Vec::new(),
        }
    }

    /// Feeds every call of a packed log, in order.
    pub fn feed_log(&mut self, log: &CallLog) -> Result<(), RerunError> {
        log.calls().try_for_each(|(trial_start_s, input)| self.feed(trial_start_s, &input))
    }

    /// Feeds one call; `trial_start_s` places its trial on the session clock.
    pub fn feed(&mut self, trial_start_s: f64, input: &FlowInput) -> Result<(), RerunError> {
        if let FlowInput::Start { config } = input {
            let thresholds = self.patched(0.0, &config.thresholds)?;
            let flow = Itvt::new(ItvtConfig {
                thresholds,
                flow: self.what_if.flow.unwrap_or(config.flow),
                kappa: self.what_if.kappa.unwrap_or(config.kappa),
                ..config.clone()
            })?;
            self.trial = Some(self.trial.map_or(0, |n| n + 1));
            self.trial_start_s = trial_start_s;
            self.modes.push(ModeSpan { session_s: trial_start_s, tree: flow.tree(), mode: flow.mode() });
            self.flow = Some(flow);
            return Ok(());
        }
        let patched = match input {
            FlowInput::Thresholds { t, thresholds } => Some(self.patched(*t, thresholds)?),
            _ => None,
        };
        let Some(flow) = self.flow.as_mut() else { return Err(RerunError::NoStart) };
        let t = input.t();
        let rejected = |source| RerunError::Input { t, source };
        self.scratch.clear();
        match input {
            FlowInput::Start { .. } => unreachable!("handled above"),
            FlowInput::Force { t, force_n } => flow.observe_force(*t, *force_n, &mut self.scratch).map_err(rejected)?,
            FlowInput::Track { t, wrist, end_effector } => {
                let obs =
                    Observation { t: *t, wrist: Point3::from(*wrist), end_effector: end_effector.map(Point3::from) };
                flow.track(&obs, &mut self.scratch).map_err(rejected)?;
            }
            FlowInput::PopTask { .. } => drop(flow.pop_task()),
            FlowInput::Thresholds { .. } => {
                let thresholds = patched.expect("patched above");
                flow.set_thresholds(thresholds).map_err(|source| RerunError::Thresholds { t, source })?;
            }
        }
        let trial = self.trial.expect("a flow exists only after a start");
        let session_s = self.trial_start_s + t;
        self.decisions.extend(self.scratch.drain(..).map(|event| Decision { session_s, trial, event }));
        let (tree, mode) = (flow.tree(), flow.mode());
        self.note_mode(tree, mode, t);
        Ok(())
    }

    fn patched(&self, t: f64, recorded: &Thresholds) -> Result<Thresholds, RerunError> {
        self.what_if.thresholds.apply(recorded).map_err(|source| RerunError::Thresholds { t, source })
    }

    fn note_mode(&mut self, tree: Tree, mode: Mode, t: f64) {
        if self.modes.last().is_none_or(|last| (last.tree, last.mode) != (tree, mode)) {
            self.modes.push(ModeSpan { session_s: self.trial_start_s + t, tree, mode });
        }
    }

    /// The decisions so far, in order.
    pub fn decisions(&self) -> &[Decision] {
        &self.decisions
    }

    /// Every change of tree or mode so far, in order.
    pub fn modes(&self) -> &[ModeSpan] {
        &self.modes
    }
}

/// A recording's flow inputs and decisions, gathered from its messages in
/// any order (a file read front to back, or a browser's ranged reads).
#[derive(Debug, Default, Clone)]
pub struct RecordedFlow {
    batches: Vec<(u64, PackedCalls)>,
    events: Vec<(u64, Event)>,
    actions: Vec<(u64, Action)>,
    notes: Vec<(u64, Note)>,
    marks: Vec<(u64, TrialMark)>,
    /// The latest study set, by log time.
    study: Option<(u64, Study)>,
    /// The earliest log time seen: the session clock's zero
    /// ([`topics::session_ns`]), unless a part's config says where it is.
    origin_ns: Option<u64>,
    /// The latest part's place in its session, from its config.
    part: Option<SessionPart>,
}

impl RecordedFlow {
    /// Takes one message; topics other than flow inputs, events and actions
    /// only set the session clock's zero. `log_time_ns` is the message's
    /// MCAP log time; give every message, the config's included. The
    /// channel's message encoding says how to read the flow inputs
    /// (protobuf, or an older session's JSON).
    pub fn add(&mut self, channel: &mcap::Channel, log_time_ns: u64, data: &[u8]) -> Result<(), MessageError> {
        self.origin_ns = Some(self.origin_ns.map_or(log_time_ns, |o| o.min(log_time_ns)));
        match channel.topic.as_str() {
            topics::CONFIG => {
                if let Some(part) = SessionPart::of_config(data)? {
                    self.part = Some(part);
                }
            }
            topics::FLOW_INPUTS => {
                let batch = crate::flow::calls::packed::decode(&channel.message_encoding, data)?;
                batch.check()?;
                self.batches.push((log_time_ns, batch));
            }
            topics::EVENTS => self.events.push((log_time_ns, serde_json::from_slice(data)?)),
            topics::ACTIONS => self.actions.push((log_time_ns, serde_json::from_slice(data)?)),
            topics::NOTES => self.notes.push((log_time_ns, serde_json::from_slice(data)?)),
            topics::TRIALS => self.marks.push((log_time_ns, serde_json::from_slice(data)?)),
            topics::STUDY => {
                let set: StudyMessage = serde_json::from_slice(data)?;
                if self.study.as_ref().is_none_or(|(at, _)| *at <= log_time_ns) {
                    self.study = Some((log_time_ns, set.study));
                }
            }
            _ => {}
        }
        Ok(())
    }

    /// A log time as session time (s): from the session's start, which a
    /// later part's config names.
    fn session_s(&self, log_time_ns: u64) -> f64 {
        let origin = self.part.as_ref().map(|p| p.origin_unix_ns).or(self.origin_ns).unwrap_or(0);
        topics::session_s(log_time_ns, origin)
    }

    /// The place in its session of the (latest) part gathered, if it is a
    /// later part of a session that rolled over.
    pub fn part(&self) -> Option<&SessionPart> {
        self.part.as_ref()
    }

    /// Whether the recording logged its flow inputs (older ones did not).
    pub fn has_inputs(&self) -> bool {
        !self.batches.is_empty()
    }

    fn sorted_batches(&self) -> Vec<&PackedCalls> {
        let mut batches: Vec<&(u64, PackedCalls)> = self.batches.iter().collect();
        batches.sort_by_key(|(at, _)| *at);
        batches.into_iter().map(|(_, b)| b).collect()
    }

    /// Session time (s) at which each trial starts: those a later part's
    /// config names, and those of the calls gathered.
    pub fn trial_starts(&self) -> Vec<f64> {
        let before = self.part.iter().flat_map(|p| p.trial_starts.iter().copied());
        let mut starts: Vec<f64> = before
            .chain(
                self.sorted_batches()
                    .into_iter()
                    .filter(|b| b.calls.contains(&(Call::Start as u8)))
                    .map(|b| b.trial_start_s),
            )
            .collect();
        starts.sort_by(f64::total_cmp);
        starts.dedup();
        starts
    }

    /// The recorded decisions, on the same session clock as a re-run's
    /// (trial start + the event's own time, so that equal means equal).
    pub fn decisions(&self) -> Vec<Decision> {
        let starts = self.trial_starts();
        let mut events: Vec<&(u64, Event)> = self.events.iter().collect();
        events.sort_by_key(|(at, _)| *at);
        events
            .into_iter()
            .map(|(at, event)| {
                // The log time is rounded to the nanosecond: a microsecond of slack.
                let logged_s = self.session_s(*at) + 1e-6;
                let trial = starts.iter().rposition(|&s| s <= logged_s).unwrap_or(0);
                let session_s = starts.get(trial).copied().unwrap_or(0.0) + event.t;
                Decision { session_s, trial, event: event.clone() }
            })
            .collect()
    }

    /// Messages gathered at their log times, at their session times, in order.
    fn at_session_times<'a, T: Clone>(&self, logged: &'a [(u64, T)]) -> impl Iterator<Item = (f64, T)> + use<'a, T> {
        let mut timed: Vec<(f64, T)> = logged.iter().map(|(at, m)| (self.session_s(*at), m.clone())).collect();
        timed.sort_by(|a, b| a.0.total_cmp(&b.0));
        timed.into_iter()
    }

    /// The index of what was gathered (to repair a file that lacks one).
    pub fn index(&self) -> SessionIndex {
        let actions = self.at_session_times(&self.actions).map(|(session_s, action)| Logged { session_s, action });
        let notes = self.at_session_times(&self.notes).map(|(session_s, note)| LoggedNote { session_s, note });
        let marks = self.at_session_times(&self.marks).map(|(session_s, mark)| LoggedMark { session_s, mark });
        SessionIndex {
            trial_starts: self.trial_starts(),
            decisions: self.decisions(),
            actions: actions.collect(),
            notes: notes.collect(),
            trials: marks.collect(),
            study: self.study.as_ref().map(|(_, s)| s.clone()).filter(|s| !s.is_empty()),
            part: self.part.clone(),
        }
    }

    /// Every recorded call, in log-time order, packed.
    pub fn calls(&self) -> Result<CallLog, CallsError> {
        let mut log = CallLog::default();
        self.sorted_batches().into_iter().try_for_each(|batch| log.push(batch))?;
        Ok(log)
    }
}

/// How a re-run decision differs from the recorded one.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum Change {
    /// Only the re-run made it.
    Gained,
    /// Only the recording made it.
    Lost,
    /// Both, the re-run sooner.
    Earlier,
    /// Both, the re-run later.
    Later,
}

/// One difference between the recorded decisions and the re-run ones.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Difference {
    pub change: Change,
    pub trial: usize,
    pub kind: EventKind,
    /// Session times (s) of the recorded and the re-run decision.
    pub recorded_s: Option<f64>,
    pub rerun_s: Option<f64>,
    /// In the words of a trial report: "abnormal case caught at 12.40 s".
    pub summary: String,
}

impl Difference {
    /// Where it sits on the session's timeline (s).
    pub fn session_s(&self) -> f64 {
        self.rerun_s.or(self.recorded_s).unwrap_or(0.0)
    }
}

/// The recorded modes: Coexistence from each trial's start, then the mode
/// each recorded decision put the flow in ([`EventKind::mode_after`]), in
/// session time order.
pub fn recorded_modes(trial_starts: &[f64], decisions: &[Decision]) -> Vec<(f64, Mode)> {
    let starts = trial_starts.iter().map(|&s| (s, Mode::Coexistence));
    let changes = decisions.iter().filter_map(|d| d.event.kind.mode_after().map(|m| (d.session_s, m)));
    let mut modes: Vec<(f64, Mode)> = starts.chain(changes).collect();
    modes.sort_by(|a, b| a.0.total_cmp(&b.0));
    modes
}

/// What a re-run of a session made: its decisions and its modes, in
/// order, and how they differ from the recorded decisions.
#[derive(Debug, Clone, PartialEq)]
pub struct RerunOutcome {
    pub decisions: Vec<Decision>,
    pub modes: Vec<ModeSpan>,
    pub differences: Vec<Difference>,
}

/// A whole session's recorded calls (packed: [`CallLog`]) re-run with
/// `what_if`, and the differences from the `recorded` decisions, every
/// trial's. Of a later part of a session (`part`), `log` holds the calls
/// from the session's start and `recorded` that part's decisions: the
/// re-run is cut to the part ([`SessionPart::window`]) before it is
/// compared.
pub fn rerun_session(
    log: &CallLog,
    what_if: WhatIf,
    recorded: &[Decision],
    part: Option<&SessionPart>,
) -> Result<RerunOutcome, RerunError> {
    let mut rerun = Rerun::new(what_if);
    rerun.feed_log(log)?;
    let (decisions, modes) = match part {
        Some(part) => part.window(rerun.decisions(), rerun.modes()),
        None => (rerun.decisions, rerun.modes),
    };
    let differences = differences(recorded, &decisions);
    Ok(RerunOutcome { decisions, modes, differences })
}

/// Every difference between two decision lists, in time order.
pub fn differences(recorded: &[Decision], rerun: &[Decision]) -> Vec<Difference> {
    let mut keys: Vec<(usize, &'static str, Option<&str>)> = recorded.iter().chain(rerun).map(key).collect();
    keys.sort();
    keys.dedup();
    let mut out = Vec::new();
    for k in keys {
        let a: Vec<&Decision> = recorded.iter().filter(|d| key(d) == k).collect();
        let b: Vec<&Decision> = rerun.iter().filter(|d| key(d) == k).collect();
        match_in_order(&a, &b, &mut out);
    }
    out.sort_by(|x, y| x.session_s().total_cmp(&y.session_s()));
    out
}

fn key(d: &Decision) -> (usize, &'static str, Option<&str>) {
    (d.trial, d.event.kind.as_str(), d.event.kind.region())
}

/// Greedy in-order matching of two time-sorted lists of one kind.
fn match_in_order(recorded: &[&Decision], rerun: &[&Decision], out: &mut Vec<Difference>) {
    let (mut i, mut j) = (0, 0);
    while i < recorded.len() || j < rerun.len() {
        match (recorded.get(i), rerun.get(j)) {
            (Some(a), Some(b)) if (a.session_s - b.session_s).abs() <= MATCH_WINDOW_S => {
                if a.session_s != b.session_s {
                    let change = if b.session_s < a.session_s { Change::Earlier } else { Change::Later };
                    out.push(difference(change, a, Some(a.session_s), Some(b.session_s)));
                }
                i += 1;
                j += 1;
            }
            (Some(a), b) if b.is_none_or(|b| a.session_s < b.session_s) => {
                out.push(difference(Change::Lost, a, Some(a.session_s), None));
                i += 1;
            }
            (_, Some(b)) => {
                out.push(difference(Change::Gained, b, None, Some(b.session_s)));
                j += 1;
            }
            (_, None) => unreachable!("the loop runs while either list has more"),
        }
    }
}

fn difference(change: Change, d: &Decision, recorded_s: Option<f64>, rerun_s: Option<f64>) -> Difference {
    let what = describe(&d.event.kind);
    let summary = match (change, recorded_s, rerun_s) {
        (Change::Earlier | Change::Later, Some(a), Some(b)) => {
            let word = if change == Change::Earlier { "earlier" } else { "later" };
            format!("{what} {:.2} s {word} ({b:.2} s instead of {a:.2} s)", (a - b).abs())
        }
        (Change::Gained, _, Some(b)) => format!("{what} {} at {b:.2} s", gained_word(&d.event.kind)),
        (Change::Lost, Some(a), _) => format!("{what} {} (was at {a:.2} s)", lost_word(&d.event.kind)),
        _ => unreachable!("a difference has the times its change needs"),
    };
    Difference { change, trial: d.trial, kind: d.event.kind.clone(), recorded_s, rerun_s, summary }
}

fn describe(kind: &EventKind) -> String {
    let at = |r: &str| format!(" at {r}");
    match kind {
        EventKind::AlignmentStarted { region } => format!("alignment{}", at(region)),
        EventKind::AlignmentEnded { region } => format!("end of alignment{}", at(region)),
        EventKind::TaskQueued { region } => format!("task{} queued", at(region)),
        EventKind::CooperationDetected => "cooperation detected".into(),
        EventKind::AbnormalDetected => "abnormal case".into(),
        EventKind::Contact { .. } => "contact".into(),
        EventKind::Release { region } => format!("release{}", region.as_deref().map(at).unwrap_or_default()),
    }
}

fn gained_word(kind: &EventKind) -> &'static str {
    if matches!(kind, EventKind::AbnormalDetected) { "caught" } else { "gained" }
}

fn lost_word(kind: &EventKind) -> &'static str {
    if matches!(kind, EventKind::AbnormalDetected) { "missed" } else { "lost" }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::calls::FlowInputs;
    use crate::robot::controller::System;
    use crate::robot::workcell::Workcell;
    use crate::sim::trial::TrialSpec;
    use crate::sim::world::World;

    /// A simulated trial with its flow inputs logged, as the live server runs it.
    fn logged_trial(seconds: f64) -> (Vec<FlowInput>, Vec<Event>) {
        let spec = TrialSpec { system: System::HitItvt, seed: 7, index: 0, record: false };
        let mut world = World::new(&Workcell::default(), &Thresholds::default(), &spec).unwrap();
        world.log_flow_inputs();
        let mut events = Vec::new();
        while world.t() < seconds && !world.done() {
            events.extend_from_slice(world.step());
        }
        (world.take_flow_inputs(), events)
    }

    fn decisions(events: &[Event]) -> Vec<Decision> {
        events.iter().map(|e| Decision { session_s: e.t, trial: 0, event: e.clone() }).collect()
    }

    fn rerun(inputs: &[FlowInput], patch: ThresholdsPatch) -> Rerun {
        let mut rerun = Rerun::new(patch);
        for input in inputs {
            rerun.feed(0.0, input).unwrap();
        }
        rerun
    }

    #[test]
    fn an_unchanged_rerun_reproduces_the_recorded_decisions_exactly() {
        let (inputs, events) = logged_trial(40.0);
        assert!(events.len() >= 5, "the trial should decide things: {events:?}");
        // Through JSON, as a recording stores them.
        let json = serde_json::to_string(&inputs).unwrap();
        let inputs: Vec<FlowInput> = serde_json::from_str(&json).unwrap();
        let rerun = rerun(&inputs, ThresholdsPatch::default());
        let rerun_events: Vec<Event> = rerun.decisions().iter().map(|d| d.event.clone()).collect();
        assert_eq!(rerun_events, events);
        assert!(differences(&decisions(&events), rerun.decisions()).is_empty());
    }

    #[test]
    fn a_part_of_a_session_gets_its_own_decisions_from_a_rerun_from_the_start() {
        let (inputs, events) = logged_trial(60.0);
        let whole = rerun(&inputs, ThresholdsPatch::default());
        assert!(whole.decisions().len() >= 5, "{events:?}");
        // The session rolls over at a frame at the time of its third
        // decision: that moment's calls and decisions are the first part's.
        let from_s = whole.decisions()[2].session_s;
        let cut = inputs.iter().rposition(|i| i.t() <= from_s).unwrap() + 1;
        let first = rerun(&inputs[..cut], ThresholdsPatch::default());
        let part = SessionPart {
            session: "s".into(),
            number: 2,
            previous: Some("s".into()),
            origin_unix_ns: 0,
            from_s,
            trial_starts: vec![0.0],
        };
        let (second, modes) = part.window(whole.decisions(), whole.modes());
        let mut both = first.decisions().to_vec();
        both.extend(second.iter().cloned());
        assert_eq!(both, whole.decisions(), "the parts' decisions are the session's, each once");
        assert!(!second.is_empty() && second.iter().all(|d| d.session_s > from_s), "{second:?}");
        // The second part opens in the mode the first ended in.
        let ended_in = first.modes().last().unwrap();
        assert_eq!((modes[0].session_s, modes[0].tree, modes[0].mode), (from_s, ended_in.tree, ended_in.mode));
        assert!(modes[1..].iter().all(|m| m.session_s > from_s), "{modes:?}");
        // A first part, or a session in one file, keeps everything.
        let one = SessionPart { number: 1, previous: None, from_s: 0.0, ..part };
        assert_eq!(one.window(whole.decisions(), whole.modes()), (whole.decisions().to_vec(), whole.modes().to_vec()));
    }

    #[test]
    fn the_modes_read_off_the_recorded_decisions_are_the_flows_own() {
        let (inputs, events) = logged_trial(120.0);
        let rerun = rerun(&inputs, ThresholdsPatch::default());
        let flows: Vec<(f64, Mode)> = rerun.modes().iter().map(|m| (m.session_s, m.mode)).collect();
        let mut read: Vec<(f64, Mode)> = recorded_modes(&[0.0], &decisions(&events));
        read.dedup_by_key(|(_, mode)| *mode);
        let mut flows = flows;
        flows.dedup_by_key(|(_, mode)| *mode);
        assert!(flows.len() >= 4, "the trial should change modes: {flows:?}");
        assert_eq!(read, flows);
    }

    #[test]
    fn a_session_rerun_from_its_packed_log_compares_every_trials_decisions() {
        let (inputs, events) = logged_trial(40.0);
        // Two trials, in batches of 16 calls as the live loop logs them.
        let batches: Vec<FlowInputs> = [0.0, 100.0]
            .into_iter()
            .flat_map(|start| inputs.chunks(16).map(move |c| FlowInputs { trial_start_s: start, inputs: c.to_vec() }))
            .collect();
        let mut log = CallLog::default();
        batches.iter().for_each(|b| log.push(&PackedCalls::pack(b.trial_start_s, &b.inputs)).unwrap());
        let mut recorded = decisions(&events);
        recorded.extend(events.iter().map(|e| Decision { session_s: 100.0 + e.t, trial: 1, event: e.clone() }));
        let rerun = rerun_session(&log, WhatIf::default(), &recorded, None).unwrap();
        assert_eq!(rerun.decisions, recorded, "both trials, on the session clock, numbered");
        assert!(rerun.differences.is_empty(), "{:?}", rerun.differences);
        // The same as feeding the batches themselves.
        let mut direct = Rerun::new(WhatIf::default());
        batches.iter().flat_map(|b| b.inputs.iter().map(|i| (b.trial_start_s, i))).for_each(|(s, i)| {
            direct.feed(s, i).unwrap();
        });
        assert_eq!(direct.decisions(), rerun.decisions);
        assert_eq!(direct.modes(), rerun.modes);
        let patch = WhatIf::from(ThresholdsPatch { align_dwell_s: Some(4.0), ..Default::default() });
        let diffs = rerun_session(&log, patch, &recorded, None).unwrap().differences;
        let trials: std::collections::BTreeSet<usize> = diffs.iter().map(|d| d.trial).collect();
        assert_eq!(trials, [0, 1].into(), "a difference in each trial: {diffs:?}");
    }

    #[test]
    fn stricter_alignment_thresholds_lose_or_delay_alignments() {
        let (inputs, events) = logged_trial(40.0);
        let patch = ThresholdsPatch { align_dwell_s: Some(4.0), ..Default::default() };
        let rerun = rerun(&inputs, patch);
        let diffs = differences(&decisions(&events), rerun.decisions());
        assert!(!diffs.is_empty());
        assert!(
            diffs.iter().any(|d| matches!(d.kind, EventKind::AlignmentStarted { .. })
                && matches!(d.change, Change::Lost | Change::Later)),
            "{diffs:#?}"
        );
        assert!(diffs.iter().all(|d| d.change != Change::Earlier || d.rerun_s < d.recorded_s));
    }

    #[test]
    fn the_task_only_flow_never_detects_cooperation_where_the_recording_did() {
        let (inputs, events) = logged_trial(120.0);
        let recorded = decisions(&events);
        let cooperations = |d: &[Decision]| d.iter().filter(|d| d.event.kind == EventKind::CooperationDetected).count();
        assert!(cooperations(&recorded) > 0, "the trial should have a cooperation: {events:?}");
        let mut rerun = Rerun::new(WhatIf { flow: Some(Flow::TaskOnly), ..WhatIf::default() });
        for input in &inputs {
            rerun.feed(0.0, input).unwrap();
        }
        assert_eq!(cooperations(rerun.decisions()), 0);
        let diffs = differences(&recorded, rerun.decisions());
        assert!(diffs.iter().any(|d| d.kind == EventKind::CooperationDetected && d.change == Change::Lost));
    }

    #[test]
    fn a_kappa_outside_its_range_is_refused_at_the_start() {
        let (inputs, _) = logged_trial(0.1);
        let mut rerun = Rerun::new(WhatIf { kappa: Some(1.5), ..WhatIf::default() });
        assert!(matches!(rerun.feed(0.0, &inputs[0]), Err(RerunError::Config(_))));
    }

    fn decision(t: f64, kind: EventKind) -> Decision {
        Decision { session_s: t, trial: 0, event: Event { t, kind } }
    }

    #[test]
    fn matching_names_each_change_in_the_words_of_a_report() {
        let recorded = [
            decision(1.0, EventKind::CooperationDetected),
            decision(5.0, EventKind::AbnormalDetected),
            decision(9.0, EventKind::AlignmentStarted { region: "part_1".into() }),
        ];
        let rerun = [
            decision(0.5, EventKind::CooperationDetected),
            decision(9.0, EventKind::AlignmentStarted { region: "part_1".into() }),
            decision(20.0, EventKind::AbnormalDetected),
        ];
        let diffs = differences(&recorded, &rerun);
        let summaries: Vec<&str> = diffs.iter().map(|d| d.summary.as_str()).collect();
        assert_eq!(
            summaries,
            [
                "cooperation detected 0.50 s earlier (0.50 s instead of 1.00 s)",
                "abnormal case missed (was at 5.00 s)",
                "abnormal case caught at 20.00 s",
            ]
        );
    }

    #[test]
    fn inputs_before_any_start_are_refused() {
        let mut rerun = Rerun::new(ThresholdsPatch::default());
        assert_eq!(rerun.feed(0.0, &FlowInput::PopTask { t: 0.0 }), Err(RerunError::NoStart));
    }

    #[test]
    fn a_patch_that_contradicts_the_recorded_thresholds_is_an_error_that_says_so() {
        let (inputs, _) = logged_trial(0.1);
        let patch = ThresholdsPatch { release_force_n: Some(25.0), ..Default::default() };
        let mut rerun = Rerun::new(patch);
        let error = rerun.feed(0.0, &inputs[0]).unwrap_err();
        assert!(error.to_string().contains("what-if thresholds"), "{error}");
    }
}
