//! The websocket protocol between `tandem serve` and its clients (the
//! operator UI, scripts, tests): JSON text frames, one message each, tagged
//! by `"type"`. `docs/protocol.md` documents every message and field.
//!
//! Data flow: server loops → [`ServerMessage`] → clients; client frames →
//! [`parse_client_message`] → a typed, validated [`ClientMessage`] → the
//! server's one command path.
//!
//! Parsing is strict and total: any frame, however malformed, yields either a
//! command or a [`ProtocolError`] that names what was wrong (the field, and
//! the allowed range for values out of range). Nothing here panics on input.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::flow::cell::{CellError, ITVT_KAPPA, Region, build_it_tree, build_vt_tree};
use crate::flow::itvt::{Event, Itvt, Mode, Snapshot, Timers, Tree};
use crate::flow::thresholds::{FieldError, Range, Thresholds, ThresholdsPatch};
use crate::hit::tree::NodeSpec;
use crate::robot::camera::CameraConfig;
use crate::robot::controller::System;
use crate::robot::fusion::Detection;
use crate::robot::ur5e::Joints;
use crate::robot::workcell::Workcell;

pub mod study;
pub mod tables;
pub mod trial;

use study::{Note, Study, StudyMessage, StudyProgress};
use trial::{Mark, Outcome, TrialMark};

/// Bumped on any incompatible change to the messages.
pub const PROTOCOL_VERSION: u32 = 1;

/// Client frames larger than this are refused unread (bytes).
pub const MAX_CLIENT_MESSAGE_BYTES: usize = 64 * 1024;

/// What a client may do.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Serialize,
    Deserialize,
    strum::IntoStaticStr,
    strum::VariantArray,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
#[strum(serialize_all = "snake_case")]
pub enum Role {
    /// Watches; may trigger an e-stop, nothing else.
    Observer,
    /// Has signed in with the operator token: may change things.
    Operator,
}

impl Role {
    /// The serde tag.
    pub fn as_str(self) -> &'static str {
        self.into()
    }
}

// ----------------------------------------------------------------------------
// Server to client

/// Every message the server sends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum ServerMessage {
    /// The first frame on every connection.
    Hello(Box<Hello>),
    /// The system's state, at the client's rate (30 Hz by default).
    State(Box<StateFrame>),
    /// A decision of the ITVT flow.
    Event(EventMessage),
    /// The thresholds, whenever they change.
    Thresholds(ThresholdsMessage),
    /// The answer to one client command.
    Reply(Reply),
    /// Something the operator should know that is not a decision (the
    /// recording stopped, say).
    Notice(Notice),
    /// On a real robot: an input stream went stale (the robot is held) or
    /// came back.
    Safety(crate::robot::streams::SafetyEvent),
    /// The study the session belongs to, whenever it is set.
    Study(StudyMessage),
    /// A researcher's note about a moment of the session.
    Note(Note),
    /// A trial's start, end or failure mark.
    Trial(TrialMark),
    /// With `tandem serve --study`: where the plan stands, when it changes.
    StudyProgress(StudyProgress),
    /// With `tandem serve --study`, to operators: the study's tables, when
    /// they change ([`tables`]).
    StudyTables(Box<tables::StudyTables>),
}

/// How much a notice matters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum NoticeLevel {
    Info,
    Warning,
    Error,
}

/// A notice: a level, a code for programs, and a sentence for people.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Notice {
    pub level: NoticeLevel,
    /// `recording_stopped`, [`Notice::ACTION`].
    pub code: String,
    pub message: String,
}

impl Notice {
    /// The code of "who did what": a command that took effect, with the
    /// sender's role and address (`estop by observer@127.0.0.1:50123`).
    pub const ACTION: &str = "action";
}

/// The first frame: everything a client needs to draw the workcell and
/// interpret the states that follow.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Hello {
    pub protocol: u32,
    pub role: Role,
    /// `true` on the simulated workcell, `false` with a real robot.
    pub simulated: bool,
    pub workcell: WorkcellLayout,
    pub trees: Trees,
    pub thresholds: Thresholds,
    /// The valid range of every threshold, for sliders.
    pub threshold_ranges: Vec<ThresholdRange>,
    /// The rate of state frames, unless the client subscribes to a lower one.
    pub state_rate_hz: f64,
    /// The study the session being recorded belongs to, once it is set.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub study: Option<StudyMessage>,
    /// The system in force (state frames say when it changes).
    #[serde(default)]
    pub system: System,
    /// With `tandem serve --study`: where the plan stands.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub study_progress: Option<StudyProgress>,
}

/// The valid range of one threshold (the cross-field bounds
/// `align_exit < align_enter` and `release_force_n < contact_force_n` apply
/// on top).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ThresholdRange {
    pub field: String,
    pub min: f64,
    pub max: f64,
    pub min_inclusive: bool,
    pub unit: String,
}

impl ThresholdRange {
    /// Every threshold's range.
    pub fn all() -> Vec<ThresholdRange> {
        Thresholds::RANGES.iter().map(ThresholdRange::from).collect()
    }
}

impl From<&Range> for ThresholdRange {
    fn from(r: &Range) -> Self {
        ThresholdRange {
            field: r.field.to_owned(),
            min: r.min,
            max: r.max,
            min_inclusive: r.min_inclusive,
            unit: r.unit.to_owned(),
        }
    }
}

/// The geometry a client draws.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct WorkcellLayout {
    pub regions: Vec<Region>,
    pub cameras: Vec<CameraLayout>,
}

impl WorkcellLayout {
    /// What a client draws of `cell`, in whichever frame `cell` is written.
    pub fn of(cell: &Workcell) -> Self {
        let camera = |c: &CameraConfig| CameraLayout { name: c.name.clone(), position: c.position, look_at: c.look_at };
        WorkcellLayout { regions: cell.region.clone(), cameras: cell.camera.iter().map(camera).collect() }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct CameraLayout {
    pub name: String,
    #[serde(with = "crate::xyz::point")]
    #[schemars(with = "[f64; 3]")]
    pub position: Point3<f64>,
    #[serde(with = "crate::xyz::point")]
    #[schemars(with = "[f64; 3]")]
    pub look_at: Point3<f64>,
}

/// The two trees of the flow, in their JSON form.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Trees {
    pub it: NodeSpec,
    pub vt: NodeSpec,
}

impl Trees {
    /// The IT and VT trees that the flow builds for `regions`.
    pub fn of(regions: &[Region]) -> Result<Self, CellError> {
        Ok(Trees {
            it: build_it_tree(regions, ITVT_KAPPA)?.to_spec(),
            vt: build_vt_tree(regions, ITVT_KAPPA)?.to_spec(),
        })
    }
}

/// One state frame. Positions are metres in the robot base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct StateFrame {
    /// Counts state frames from 0 for this connection's stream.
    pub seq: u64,
    /// State frames this client missed because it read too slowly. Next to
    /// `seq` so that the server can write both per client in front of a
    /// frame serialised once for all.
    pub dropped: u64,
    /// Sample time (s, the system's clock).
    pub t: f64,
    /// When the control loop made this frame: microseconds since the Unix
    /// epoch on the server's wall clock (for latency displays).
    pub created_us: u64,
    /// The fused wrist, when the track is fresh.
    #[serde(with = "crate::xyz::option_point")]
    #[schemars(with = "Option<[f64; 3]>")]
    pub wrist: Option<Point3<f64>>,
    /// Each camera's raw detections since the last frame.
    pub detections: Vec<DetectionReport>,
    /// The tool point (the origin before the first joint reading).
    #[serde(with = "crate::xyz::point")]
    #[schemars(with = "[f64; 3]")]
    pub end_effector: Point3<f64>,
    pub joints: JointState,
    pub tree: Tree,
    pub mode: Mode,
    /// Marginal posterior of every node of the active tree but its root, in
    /// depth-first pre-order.
    #[serde(with = "crate::ordered_map")]
    #[schemars(with = "std::collections::BTreeMap<String, f64>")]
    pub posteriors: Vec<(String, f64)>,
    pub timers: Timers,
    /// Regions waiting for a push, first in line first.
    pub queue: Vec<String>,
    /// The 500 Hz force samples since the last frame.
    pub forces: Vec<ForceSample>,
    /// True while the robot is held: an e-stop, or (on a real robot) a
    /// stale input stream, until the operator resumes.
    pub estopped: bool,
    /// On a real robot, the input streams that are stale now (and hold it).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub stale: Vec<crate::robot::streams::HoldCause>,
    /// In simulation, what the simulated human truly intends.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub truth: Option<Truth>,
    /// The system in force (sessions before the field: HIT-ITVT).
    #[serde(default)]
    pub system: System,
    /// Whether a trial is open (between `trial_start` and `trial_end`:
    /// [`trial`]). The loop's to set, like `seq`.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub trial_open: bool,
}

/// What a plant knows of a frame beside its flow: the one input of
/// [`StateFrame::assemble`], so that every plant (simulated, real,
/// imported) builds its frames the same way.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlantFrame {
    /// Sample time (s).
    pub t: f64,
    /// The fused wrist, when the track is fresh.
    pub wrist: Option<Point3<f64>>,
    pub detections: Vec<DetectionReport>,
    /// The tool point (m, base frame), once known.
    pub end_effector: Option<Point3<f64>>,
    /// The joints (rad), once known.
    pub joints: Option<Joints>,
    /// The joint velocities (rad/s): see [`JointState::velocity`].
    pub velocities: Joints,
    pub forces: Vec<ForceSample>,
    pub estopped: bool,
    pub stale: Vec<crate::robot::streams::HoldCause>,
    pub truth: Option<Truth>,
    pub system: System,
}

impl StateFrame {
    /// A frame of the plant's state and the flow's (tree, mode, posteriors,
    /// timers, queue; without a flow, as the baselines have none: Guidance
    /// on the IT tree, nothing tracked). `seq`, `dropped` and `created_us`
    /// are the publisher's to set.
    pub fn assemble(flow: Option<&Itvt>, plant: PlantFrame) -> StateFrame {
        let snapshot = flow.map(Itvt::snapshot);
        let (tree, mode, posteriors, timers, queue) = match snapshot {
            Some(s) => (s.tree, s.mode, s.posteriors, s.timers, s.queue),
            None => (Tree::It, Mode::Guidance, Vec::new(), Timers::default(), Vec::new()),
        };
        StateFrame {
            seq: 0,
            dropped: 0,
            t: plant.t,
            created_us: 0,
            wrist: plant.wrist,
            detections: plant.detections,
            end_effector: plant.end_effector.unwrap_or_else(Point3::origin),
            joints: JointState { position: plant.joints.unwrap_or_default().into(), velocity: plant.velocities.into() },
            tree,
            mode,
            posteriors,
            timers,
            queue,
            forces: plant.forces,
            estopped: plant.estopped,
            stale: plant.stale,
            truth: plant.truth,
            system: plant.system,
            trial_open: false,
        }
    }

    /// The flow's part of the frame, as the flow gave it
    /// (`/tandem/intentions` in sessions and live for Foxglove).
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            t: self.t,
            tree: self.tree,
            mode: self.mode,
            posteriors: self.posteriors.clone(),
            timers: self.timers.clone(),
            queue: self.queue.clone(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct DetectionReport {
    pub camera: String,
    pub stamp: f64,
    #[serde(with = "crate::xyz::point")]
    #[schemars(with = "[f64; 3]")]
    pub position: Point3<f64>,
}

impl DetectionReport {
    /// `camera`'s detection as a frame reports it (base frame).
    pub fn new(camera: &str, detection: &Detection) -> Self {
        DetectionReport { camera: camera.to_owned(), stamp: detection.stamp, position: detection.position }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct JointState {
    /// Base to wrist 3 (rad).
    pub position: [f64; 6],
    /// The joint velocities (rad/s): on the simulated robot the commanded
    /// ones after the limit, which it follows exactly; on a real robot the
    /// measured ones (the driver's joint states).
    pub velocity: [f64; 6],
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ForceSample {
    pub t: f64,
    pub force_n: f64,
}

/// The simulated human's true intentions (simulation only).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Truth {
    /// A region name, or `failure_recovery`.
    pub task: String,
    pub cooperation: bool,
    /// What the human is doing, in words.
    pub activity: String,
    /// The simulated human has finished the trial's work (or run out of
    /// time): while a trial is open it then stands still until the trial's end.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub finished: bool,
    /// The task regions whose parts are not assembled (yet): once
    /// `finished`, the parts left unassembled, which a simulated study's
    /// driver marks as failures (`mark_failure`).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub unassembled: Vec<String>,
    /// What the frame-wise accuracies score this moment against
    /// (`crate::sim::score`; left out by sessions before 0.2).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub labels: Option<crate::sim::score::Labels>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct EventMessage {
    #[serde(flatten)]
    pub event: Event,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct ThresholdsMessage {
    pub thresholds: Thresholds,
    /// Who changed them: `"config"` at start, else the client's name.
    pub changed_by: String,
    pub t: f64,
}

/// The answer to a command: `ok`, or an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
pub struct Reply {
    /// The command's `id`, when it had one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub id: Option<u64>,
    pub ok: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<ProtocolError>,
    /// `questionnaire_link`'s answer: the link, for the sender only.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link: Option<study::QuestionnaireLink>,
}

impl Reply {
    pub fn ok(id: Option<u64>) -> Self {
        Reply { id, ok: true, error: None, link: None }
    }

    pub fn error(id: Option<u64>, error: ProtocolError) -> Self {
        Reply { id, ok: false, error: Some(error), link: None }
    }
}

// ----------------------------------------------------------------------------
// Client to server

/// Every command a client may send, each with an optional `id` that its
/// reply repeats.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, strum::VariantNames, schemars::JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
#[strum(serialize_all = "snake_case")]
pub enum ClientMessage {
    /// Sign in as operator.
    Auth {
        #[serde(default)]
        id: Option<u64>,
        token: String,
    },
    /// Change some thresholds; the others keep their values.
    SetThresholds {
        #[serde(default)]
        id: Option<u64>,
        thresholds: ThresholdsPatch,
    },
    /// Stop the robot now (allowed to every client).
    Estop {
        #[serde(default)]
        id: Option<u64>,
    },
    /// Release an e-stop.
    Resume {
        #[serde(default)]
        id: Option<u64>,
    },
    /// Start the trial afresh.
    ResetTrial {
        #[serde(default)]
        id: Option<u64>,
    },
    /// Control the simulated workcell's clock: `pause`, `play`, `step` (with
    /// `periods`) or `speed` (with `factor`).
    SimControl {
        #[serde(default)]
        id: Option<u64>,
        action: SimAction,
        /// For `step`: how many control periods (2 ms each) to advance.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        periods: Option<u32>,
        /// For `speed`: the multiple of real time.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        factor: Option<f64>,
    },
    /// Receive state frames at a lower rate.
    Subscribe {
        #[serde(default)]
        id: Option<u64>,
        state_rate_hz: f64,
    },
    /// Say which participant, condition and trial a session belongs to
    /// (all of it: a field left out is cleared): the session being
    /// recorded, or, with `session`, a recorded one corrected after the
    /// fact (its id, as `/api/sessions` lists it).
    SetStudy {
        #[serde(default)]
        id: Option<u64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        session: Option<String>,
        study: Study,
    },
    /// Note a moment: `t` is the sample time the note is about (s, the
    /// trial's clock; the newest frame's when left out, and never later).
    Note {
        #[serde(default)]
        id: Option<u64>,
        text: String,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        t: Option<f64>,
    },
    /// Switch to another of the study's systems: only while the robot is
    /// held and no trial is open (the refusal says which is not so).
    SetSystem {
        #[serde(default)]
        id: Option<u64>,
        system: System,
    },
    /// Open a trial ([`trial`]: the flow starts afresh).
    TrialStart {
        #[serde(default)]
        id: Option<u64>,
    },
    /// End the open trial: `completed`, or `invalid` with its reason.
    TrialEnd {
        #[serde(default)]
        id: Option<u64>,
        outcome: Outcome,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        reason: Option<String>,
    },
    /// Mark a part left unassembled in the open trial (its region, if known).
    MarkFailure {
        #[serde(default)]
        id: Option<u64>,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        part: Option<String>,
    },
    /// With `tandem serve --study`: begin the plan's next trial. The server
    /// sets its system (only while the robot is held, as `set_system`), its
    /// study (participant, the system as condition, the trial within its
    /// block) and starts it (`trial_start`); a refusal says which step
    /// failed, and the steps before it stand.
    StudyNext {
        #[serde(default)]
        id: Option<u64>,
    },
    /// With `tandem serve --study`: a one-time link to a questionnaire of
    /// the plan for one participant (and block: `system`, none for a
    /// presurvey). The reply carries it, to the sender only.
    QuestionnaireLink {
        #[serde(default)]
        id: Option<u64>,
        participant: String,
        questionnaire: String,
        #[serde(default, skip_serializing_if = "Option::is_none")]
        system: Option<System>,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SimAction {
    Pause,
    Play,
    /// Advance by `periods` control periods while paused.
    Step,
    /// Run at `factor` times real time.
    Speed,
    /// Run the open trial to its end as fast as the machine allows, then
    /// pause: step, paused, until the first frame that shows the simulated
    /// human finished (`truth.finished`). For a simulated study's driver.
    Finish,
}

/// Ranges of the commands' own numbers.
pub const MAX_STEP_PERIODS: u32 = 500_000;
pub const SPEED_RANGE: (f64, f64) = (0.01, 100.0);
pub const STATE_RATE_RANGE: (f64, f64) = (0.1, 30.0);

impl ClientMessage {
    pub fn id(&self) -> Option<u64> {
        match self {
            ClientMessage::Auth { id, .. }
            | ClientMessage::SetThresholds { id, .. }
            | ClientMessage::Estop { id }
            | ClientMessage::Resume { id }
            | ClientMessage::ResetTrial { id }
            | ClientMessage::SimControl { id, .. }
            | ClientMessage::Subscribe { id, .. }
            | ClientMessage::SetStudy { id, .. }
            | ClientMessage::Note { id, .. }
            | ClientMessage::SetSystem { id, .. }
            | ClientMessage::TrialStart { id }
            | ClientMessage::TrialEnd { id, .. }
            | ClientMessage::MarkFailure { id, .. }
            | ClientMessage::StudyNext { id }
            | ClientMessage::QuestionnaireLink { id, .. } => *id,
        }
    }

    /// The message's `"type"`.
    pub fn kind(&self) -> &'static str {
        match self {
            ClientMessage::Auth { .. } => "auth",
            ClientMessage::SetThresholds { .. } => "set_thresholds",
            ClientMessage::Estop { .. } => "estop",
            ClientMessage::Resume { .. } => "resume",
            ClientMessage::ResetTrial { .. } => "reset_trial",
            ClientMessage::SimControl { .. } => "sim_control",
            ClientMessage::Subscribe { .. } => "subscribe",
            ClientMessage::SetStudy { .. } => "set_study",
            ClientMessage::Note { .. } => "note",
            ClientMessage::SetSystem { .. } => "set_system",
            ClientMessage::TrialStart { .. } => "trial_start",
            ClientMessage::TrialEnd { .. } => "trial_end",
            ClientMessage::MarkFailure { .. } => "mark_failure",
            ClientMessage::StudyNext { .. } => "study_next",
            ClientMessage::QuestionnaireLink { .. } => "questionnaire_link",
        }
    }

    /// Whether the command changes anything (and so needs an operator).
    pub fn needs_operator(&self) -> bool {
        !matches!(self, ClientMessage::Auth { .. } | ClientMessage::Estop { .. } | ClientMessage::Subscribe { .. })
    }

    /// Checks the command's own numbers.
    pub fn validate(&self) -> Result<(), ProtocolError> {
        let range = |field: &str, v: f64, (lo, hi): (f64, f64)| {
            if v.is_finite() && (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(ProtocolError::out_of_range(field, v, format!("[{lo}, {hi}]")))
            }
        };
        match self {
            ClientMessage::SimControl { action, periods, factor, .. } => match (action, periods, factor) {
                (SimAction::Step, Some(p), None) if (1..=MAX_STEP_PERIODS).contains(p) => Ok(()),
                (SimAction::Step, Some(p), None) => {
                    Err(ProtocolError::out_of_range("periods", *p as f64, format!("1..={MAX_STEP_PERIODS}")))
                }
                (SimAction::Speed, None, Some(f)) => range("factor", *f, SPEED_RANGE),
                (SimAction::Pause | SimAction::Play | SimAction::Finish, None, None) => Ok(()),
                (SimAction::Step, _, _) => Err(bad_field("periods", "is required with step (and factor is not)")),
                (SimAction::Speed, _, _) => Err(bad_field("factor", "is required with speed (and periods is not)")),
                _ => Err(bad_field("action", "pause, play and finish take neither periods nor factor")),
            },
            ClientMessage::Subscribe { state_rate_hz, .. } => range("state_rate_hz", *state_rate_hz, STATE_RATE_RANGE),
            ClientMessage::SetStudy { study, .. } => study.checked().map(drop),
            ClientMessage::TrialEnd { outcome, reason, .. } => Mark::end(*outcome, reason.as_deref()).map(drop),
            ClientMessage::MarkFailure { part: Some(part), .. }
                if part.trim().is_empty() || part.chars().count() > study::MAX_FIELD_CHARS =>
            {
                Err(bad_field("part", "must name a part (a task region), or be left out"))
            }
            ClientMessage::Note { text, t, .. } => {
                Note::checked_text(text)?;
                match t {
                    Some(t) => range("t", *t, (0.0, f64::MAX)),
                    None => Ok(()),
                }
            }
            ClientMessage::SetThresholds { thresholds, .. } => {
                thresholds.apply(&Thresholds::default()).map(|_| ()).or_else(|e| {
                    // Cross-field bounds depend on the live values; only a
                    // field outside its own range is an error here.
                    if Thresholds::RANGES.iter().any(|r| r.field == e.field && !r.contains(e.value)) {
                        Err(e.into())
                    } else {
                        Ok(())
                    }
                })
            }
            _ => Ok(()),
        }
    }
}

/// What kind of error a reply carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ErrorCode {
    /// Not JSON, or not an object.
    BadJson,
    TooLarge,
    /// No `type`, or one the server does not know.
    UnknownType,
    /// A field missing, unknown, or of the wrong type.
    BadField,
    OutOfRange,
    /// The command needs the operator role.
    Forbidden,
    /// A wrong operator token.
    BadToken,
    /// The command does not apply here (e.g. `sim_control` with a real robot).
    Unavailable,
    /// REST, and `set_study` naming a session: no such thing (a session, a fault kind).
    NotFound,
    /// REST, and `set_study` naming a session: the server failed (a disk, a
    /// blocking task); the message says how.
    Internal,
    /// REST: a one-time link already used, or expired.
    Gone,
}

/// An error, as sent in a reply and as returned by the parser.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, thiserror::Error, schemars::JsonSchema)]
#[error("{message}")]
pub struct ProtocolError {
    pub code: ErrorCode,
    /// The field at fault, when there is one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub field: Option<String>,
    /// The allowed range or values, when the field has one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub allowed: Option<String>,
    pub message: String,
}

impl ProtocolError {
    pub fn new(code: ErrorCode, message: impl Into<String>) -> Self {
        ProtocolError { code, field: None, allowed: None, message: message.into() }
    }

    /// A command that cannot be carried out now, and why.
    pub fn unavailable(message: impl Into<String>) -> Self {
        ProtocolError::new(ErrorCode::Unavailable, message)
    }

    pub fn out_of_range(field: &str, value: f64, allowed: String) -> Self {
        ProtocolError {
            code: ErrorCode::OutOfRange,
            field: Some(field.to_owned()),
            message: format!("{field} = {value} is out of range: expected {allowed}"),
            allowed: Some(allowed),
        }
    }

    pub fn forbidden(command: &str) -> Self {
        ProtocolError::new(
            ErrorCode::Forbidden,
            format!("{command} needs the operator role: send an auth message first"),
        )
    }
}

impl From<FieldError> for ProtocolError {
    fn from(e: FieldError) -> Self {
        ProtocolError {
            code: ErrorCode::OutOfRange,
            field: Some(e.field.to_owned()),
            message: e.to_string(),
            allowed: Some(e.expected),
        }
    }
}

/// The command types a client may send, for error messages: the serde
/// tags of [`ClientMessage`].
pub const CLIENT_MESSAGE_TYPES: &[&str] = <ClientMessage as strum::VariantNames>::VARIANTS;

/// Parses and validates one client frame.
pub fn parse_client_message(text: &str) -> Result<ClientMessage, ProtocolError> {
    if text.len() > MAX_CLIENT_MESSAGE_BYTES {
        return Err(ProtocolError::new(
            ErrorCode::TooLarge,
            format!("a message of {} bytes is over the limit of {MAX_CLIENT_MESSAGE_BYTES}", text.len()),
        ));
    }
    let value: Value =
        serde_json::from_str(text).map_err(|e| ProtocolError::new(ErrorCode::BadJson, format!("not JSON: {e}")))?;
    let Some(object) = value.as_object() else {
        return Err(ProtocolError::new(ErrorCode::BadJson, "a message must be a JSON object"));
    };
    let kind = match object.get("type") {
        Some(Value::String(kind)) => kind.clone(),
        Some(_) => return Err(bad_field("type", "must be a string")),
        None => return Err(ProtocolError::new(ErrorCode::UnknownType, "the message has no \"type\"")),
    };
    if !CLIENT_MESSAGE_TYPES.contains(&kind.as_str()) {
        return Err(ProtocolError {
            code: ErrorCode::UnknownType,
            field: Some("type".into()),
            allowed: Some(CLIENT_MESSAGE_TYPES.join(", ")),
            message: format!("unknown message type \"{kind}\"; expected one of {}", CLIENT_MESSAGE_TYPES.join(", ")),
        });
    }
    let message: ClientMessage = serde_json::from_value(value.clone()).map_err(|e| {
        let text = e.to_string();
        let field = faulty_field(&value, &text);
        ProtocolError { code: ErrorCode::BadField, field, allowed: None, message: format!("{kind}: {text}") }
    })?;
    message.validate()?;
    Ok(message)
}

/// The field a serde error is about. serde names a field that is missing or
/// unknown (in backticks), but not the place of a bad value (an internally
/// tagged enum loses the path), so a bad string value (an unknown variant,
/// a string where a number belongs) is found by its value: the first field
/// that holds it, as a dotted path (`thresholds.align_enter`).
fn faulty_field(message: &Value, text: &str) -> Option<String> {
    let named = text.split('`').nth(1);
    let bad_string = if text.starts_with("unknown variant") {
        named
    } else {
        text.strip_prefix("invalid type: string \"").and_then(|rest| rest.split('"').next())
    };
    let Some(bad) = bad_string else { return named.map(str::to_owned) };
    fn find(value: &Value, bad: &str, path: &str) -> Option<String> {
        let object = value.as_object()?;
        object.iter().find_map(|(key, v)| {
            let here = if path.is_empty() { key.clone() } else { format!("{path}.{key}") };
            if v.as_str() == Some(bad) && key != "type" { Some(here) } else { find(v, bad, &here) }
        })
    }
    find(message, bad, "").or_else(|| named.map(str::to_owned))
}

pub(crate) fn bad_field(field: &str, problem: &str) -> ProtocolError {
    ProtocolError {
        code: ErrorCode::BadField,
        field: Some(field.to_owned()),
        allowed: None,
        message: format!("{field} {problem}"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_role_name_is_its_serde_tag() {
        for role in <Role as strum::VariantArray>::VARIANTS {
            assert_eq!(serde_json::to_value(role).unwrap(), role.as_str());
        }
    }

    #[test]
    fn the_client_message_types_are_the_serde_tags() {
        let samples = [
            ClientMessage::Auth { id: None, token: "t".into() },
            ClientMessage::SetThresholds { id: None, thresholds: ThresholdsPatch::default() },
            ClientMessage::Estop { id: None },
            ClientMessage::Resume { id: None },
            ClientMessage::ResetTrial { id: None },
            ClientMessage::SimControl { id: None, action: SimAction::Pause, periods: None, factor: None },
            ClientMessage::Subscribe { id: None, state_rate_hz: 5.0 },
            ClientMessage::SetStudy { id: None, session: None, study: Study::default() },
            ClientMessage::Note { id: None, text: "n".into(), t: None },
            ClientMessage::SetSystem { id: None, system: System::HitIt },
            ClientMessage::TrialStart { id: None },
            ClientMessage::TrialEnd { id: None, outcome: Outcome::Completed, reason: None },
            ClientMessage::MarkFailure { id: None, part: None },
            ClientMessage::StudyNext { id: None },
            ClientMessage::QuestionnaireLink {
                id: None,
                participant: "P01".into(),
                questionnaire: "post".into(),
                system: None,
            },
        ];
        let tags: Vec<String> =
            samples.iter().map(|m| serde_json::to_value(m).unwrap()["type"].as_str().unwrap().to_owned()).collect();
        assert_eq!(tags, CLIENT_MESSAGE_TYPES);
    }

    fn error_of(text: &str) -> ProtocolError {
        parse_client_message(text).unwrap_err()
    }

    #[test]
    fn study_and_note_commands_need_an_operator_and_say_what_is_wrong() {
        let m = parse_client_message(r#"{"type":"set_study","study":{"participant":"P07"}}"#).unwrap();
        assert!(m.needs_operator());
        let m = parse_client_message(r#"{"type":"note","text":"paused","t":3.5}"#).unwrap();
        assert_eq!(m, ClientMessage::Note { id: None, text: "paused".into(), t: Some(3.5) });
        assert!(m.needs_operator());
        let e = error_of(r#"{"type":"note","text":"paused","t":-1}"#);
        assert_eq!((e.code, e.field.as_deref()), (ErrorCode::OutOfRange, Some("t")), "{e}");
        let e = error_of(r#"{"type":"note","text":""}"#);
        assert_eq!((e.code, e.field.as_deref()), (ErrorCode::BadField, Some("text")), "{e}");
        let e = error_of(r#"{"type":"set_study","study":{"name":"Ann"}}"#);
        assert_eq!(e.code, ErrorCode::BadField, "a study has no name field: {e}");
        let e = error_of(r#"{"type":"set_study","study":{"trial":200000}}"#);
        assert_eq!((e.code, e.field.as_deref()), (ErrorCode::OutOfRange, Some("trial")), "{e}");
    }

    #[test]
    fn commands_parse_with_and_without_ids() {
        assert_eq!(parse_client_message(r#"{"type":"estop"}"#).unwrap(), ClientMessage::Estop { id: None });
        let m = parse_client_message(r#"{"type":"set_thresholds","id":7,"thresholds":{"align_enter":0.7}}"#).unwrap();
        assert_eq!(m.id(), Some(7));
        assert!(m.needs_operator());
        let m = parse_client_message(r#"{"type":"sim_control","action":"speed","factor":4}"#).unwrap();
        assert_eq!(
            m,
            ClientMessage::SimControl { id: None, action: SimAction::Speed, periods: None, factor: Some(4.0) }
        );
        let e = error_of(r#"{"type":"sim_control","action":"step"}"#);
        assert_eq!(e.field.as_deref(), Some("periods"));
        let e = error_of(r#"{"type":"sim_control","action":"rewind"}"#);
        assert_eq!(e.code, ErrorCode::BadField, "{e}");
        assert!(!parse_client_message(r#"{"type":"estop"}"#).unwrap().needs_operator(), "e-stop is for everyone");
    }

    #[test]
    fn malformed_frames_say_what_is_wrong() {
        assert_eq!(error_of("not json").code, ErrorCode::BadJson);
        assert_eq!(error_of("[1, 2]").code, ErrorCode::BadJson);
        assert_eq!(error_of(r#"{"id": 1}"#).code, ErrorCode::UnknownType);
        let e = error_of(r#"{"type":"launch"}"#);
        assert_eq!((e.code, e.field.as_deref()), (ErrorCode::UnknownType, Some("type")));
        assert!(e.message.contains("set_thresholds"), "{e}");
        let e = error_of(r#"{"type":"auth"}"#);
        assert_eq!((e.code, e.field.as_deref()), (ErrorCode::BadField, Some("token")), "{e}");
        let e = error_of(r#"{"type":"set_thresholds","thresholds":{"align_enter":"high"}}"#);
        assert_eq!((e.code, e.field.as_deref()), (ErrorCode::BadField, Some("thresholds.align_enter")), "{e}");
        let e = error_of(r#"{"type":"set_system","system":"hit-itv"}"#);
        assert_eq!(
            (e.code, e.field.as_deref()),
            (ErrorCode::BadField, Some("system")),
            "the field, not the value: {e}"
        );
        let e = error_of(r#"{"type":"trial_end","outcome":"done"}"#);
        assert_eq!(e.field.as_deref(), Some("outcome"), "{e}");
        let e = error_of(r#"{"type":"set_thresholds","thresholds":{"align_entr":0.5}}"#);
        assert_eq!((e.code, e.field.as_deref()), (ErrorCode::BadField, Some("align_entr")), "{e}");
        assert_eq!(error_of(&"x".repeat(MAX_CLIENT_MESSAGE_BYTES + 1)).code, ErrorCode::TooLarge);
    }

    #[test]
    fn out_of_range_values_name_the_field_and_range() {
        let e = error_of(r#"{"type":"set_thresholds","thresholds":{"coop_enter":1.5}}"#);
        assert_eq!(
            (e.code, e.field.as_deref(), e.allowed.as_deref()),
            (ErrorCode::OutOfRange, Some("coop_enter"), Some("a number in (0, 1]"))
        );
        let e = error_of(r#"{"type":"sim_control","action":"speed","factor":1000}"#);
        assert_eq!((e.field.as_deref(), e.allowed.as_deref()), (Some("factor"), Some("[0.01, 100]")));
        let e = error_of(r#"{"type":"subscribe","state_rate_hz":0}"#);
        assert_eq!(e.field.as_deref(), Some("state_rate_hz"));
        let e = error_of(r#"{"type":"sim_control","action":"step","periods":0}"#);
        assert_eq!(e.field.as_deref(), Some("periods"));
    }

    #[test]
    fn a_patch_changes_only_its_fields_and_keeps_cross_field_bounds() {
        let current = Thresholds::default();
        let patch = ThresholdsPatch { align_dwell_s: Some(3.0), ..Default::default() };
        let next = patch.apply(&current).unwrap();
        assert_eq!(next, Thresholds { align_dwell_s: 3.0, ..current });
        // Fine on its own, but not against the live align_enter of 0.8.
        let patch = ThresholdsPatch { align_exit: Some(0.85), ..Default::default() };
        assert!(parse_client_message(r#"{"type":"set_thresholds","thresholds":{"align_exit":0.85}}"#).is_ok());
        assert_eq!(patch.apply(&current).unwrap_err().field, "align_exit");
    }

    #[test]
    fn server_messages_are_tagged_by_type() {
        let reply = ServerMessage::Reply(Reply::error(Some(3), ProtocolError::forbidden("set_thresholds")));
        let json = serde_json::to_value(&reply).unwrap();
        assert_eq!(json["type"], "reply");
        assert_eq!(json["id"], 3);
        assert_eq!(json["ok"], false);
        assert_eq!(json["error"]["code"], "forbidden");
        let back: ServerMessage = serde_json::from_value(json).unwrap();
        assert_eq!(back, reply);
        let event = ServerMessage::Event(EventMessage {
            event: Event { t: 1.5, kind: crate::flow::itvt::EventKind::TaskQueued { region: "2".into() } },
        });
        assert_eq!(
            serde_json::to_string(&event).unwrap(),
            r#"{"type":"event","t":1.5,"event":"task_queued","region":"2"}"#
        );
    }

    #[test]
    fn kind_is_the_serialised_type() {
        let commands = [
            ClientMessage::Estop { id: None },
            ClientMessage::ResetTrial { id: None },
            ClientMessage::Subscribe { id: None, state_rate_hz: 5.0 },
        ];
        for command in commands {
            assert_eq!(serde_json::to_value(&command).unwrap()["type"], command.kind());
            assert!(CLIENT_MESSAGE_TYPES.contains(&command.kind()));
        }
    }

    #[test]
    fn threshold_ranges_cover_every_field() {
        let ranges = ThresholdRange::all();
        assert_eq!(ranges.len(), 10);
        let json = serde_json::to_string(&ranges).unwrap();
        let back: Vec<ThresholdRange> = serde_json::from_str(&json).unwrap();
        assert_eq!(back, ranges);
        assert!(ranges.iter().any(|r| r.field == "contact_force_n" && r.unit == "N" && r.max == 500.0));
    }

    #[test]
    fn no_frame_panics_the_parser() {
        // A crude fuzz over mutations of valid frames.
        let seeds = [
            r#"{"type":"set_thresholds","id":1,"thresholds":{"align_enter":0.7,"release_force_n":2}}"#,
            r#"{"type":"sim_control","action":"step","periods":10}"#,
            r#"{"type":"auth","token":"abc"}"#,
        ];
        let junk = ["", "null", "1e999", "-", "{", "}", "\"", "[]", "true", "\u{0}", "💥"];
        for seed in seeds {
            for cut in 0..seed.len() {
                if seed.is_char_boundary(cut) {
                    for j in junk {
                        let frame = format!("{}{}{}", &seed[..cut], j, &seed[cut..]);
                        let _ = parse_client_message(&frame);
                    }
                }
            }
        }
    }
}
