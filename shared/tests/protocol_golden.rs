//! Golden files for the websocket protocol: one example of each message,
//! built here and compared with `docs/protocol/*.json` byte for byte, so that
//! a change of the wire format is always a deliberate one (and the examples
//! in the documentation are always true). Run with `BLESS=1` to rewrite them
//! after an intended change, and say so in `docs/protocol.md`.

use std::path::PathBuf;

use nalgebra::Point3;

use tandem_shared::flow::itvt::{Event, EventKind, Mode, Timers, Tree};
use tandem_shared::flow::thresholds::{Thresholds, ThresholdsPatch};
use tandem_shared::protocol::study::{
    Note, QuestionnaireDue, QuestionnaireLink, Study, StudyMessage, StudyProgress, StudyStep,
};
use tandem_shared::protocol::tables::{
    ParticipantLine, ReportRow, ReportTable, StripPlot, StripPoint, StudyTables, TrialLink,
};
use tandem_shared::protocol::trial::{Mark, Outcome, TrialMark};
use tandem_shared::protocol::*;
use tandem_shared::robot::controller::System;
use tandem_shared::robot::workcell::Workcell;

fn golden(name: &str, message: &impl serde::Serialize) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../docs/protocol").join(name);
    let text = serde_json::to_string_pretty(message).unwrap() + "\n";
    if std::env::var_os("BLESS").is_some() {
        std::fs::write(&path, &text).unwrap();
        return;
    }
    let stored = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("{}: {e}; run with BLESS=1 to create it", path.display()));
    assert_eq!(stored, text, "{} changed; if intended, run with BLESS=1", path.display());
}

#[test]
fn hello() {
    let cell = Workcell::default();
    let message = ServerMessage::Hello(Box::new(Hello {
        protocol: PROTOCOL_VERSION,
        role: Role::Observer,
        simulated: true,
        workcell: WorkcellLayout::of(&cell),
        trees: Trees::of(&cell.region).unwrap(),
        thresholds: Thresholds::default(),
        threshold_ranges: ThresholdRange::all(),
        state_rate_hz: 30.0,
        study: None,
        system: System::HitItvt,
        study_progress: None,
    }));
    golden("hello.json", &message);
}

#[test]
fn state() {
    let message = ServerMessage::State(Box::new(StateFrame {
        seq: 41,
        t: 12.5,
        created_us: 1_797_000_000_000_000,
        wrist: Some(Point3::new(0.45, -0.1, 0.09)),
        detections: vec![DetectionReport {
            camera: "top".into(),
            stamp: 12.45,
            position: Point3::new(0.452, -0.101, 0.094),
        }],
        end_effector: Point3::new(0.3, 0.05, 0.3),
        joints: JointState { position: [3.1, -1.4, 1.6, -1.77, -1.57, 0.0], velocity: [0.0; 6] },
        tree: Tree::It,
        mode: Mode::Coexistence,
        posteriors: vec![
            ("coexistence".into(), 0.97),
            ("0".into(), 0.01),
            ("1".into(), 0.93),
            ("2".into(), 0.01),
            ("3".into(), 0.01),
            ("prep".into(), 0.01),
            ("cooperation".into(), 0.03),
            ("failure_recovery".into(), 0.03),
        ],
        timers: Timers {
            alignment_region: Some("1".into()),
            alignment_s: 1.2,
            aligning: None,
            cooperation_s: 0.0,
            abnormal_s: 0.0,
            release_s: 0.0,
        },
        queue: vec!["2".into()],
        forces: vec![ForceSample { t: 12.498, force_n: 0.4 }, ForceSample { t: 12.5, force_n: 0.3 }],
        estopped: false,
        stale: Vec::new(),
        dropped: 0,
        truth: Some(Truth {
            task: "1".into(),
            cooperation: false,
            activity: "aligning 1".into(),
            finished: false,
            unassembled: vec!["1".into(), "3".into()],
            labels: Some(tandem_shared::sim::score::Labels { task: "1".into(), reach: "1".into(), cooperation: false }),
        }),
        system: System::HitItvt,
        trial_open: true,
    }));
    golden("state.json", &message);
}

#[test]
fn event_thresholds_and_replies() {
    golden(
        "event.json",
        &ServerMessage::Event(EventMessage {
            event: Event { t: 14.1, kind: EventKind::AlignmentStarted { region: "1".into() } },
        }),
    );
    golden(
        "thresholds.json",
        &ServerMessage::Thresholds(ThresholdsMessage {
            thresholds: Thresholds { align_dwell_s: 2.5, ..Thresholds::default() },
            changed_by: "operator@127.0.0.1:50122".into(),
            t: 30.0,
        }),
    );
    golden("reply_ok.json", &ServerMessage::Reply(Reply::ok(Some(7))));
    golden(
        "notice.json",
        &ServerMessage::Notice(Notice {
            level: NoticeLevel::Error,
            code: "recording_stopped".into(),
            message: "recording stopped: cannot write sessions/session-1797290673420.mcap: No space left on device (os error 28); the robot keeps working".into(),
        }),
    );
    golden(
        "safety.json",
        &ServerMessage::Safety(tandem_shared::robot::streams::SafetyEvent {
            t: 84.312,
            stream: tandem_shared::robot::streams::HoldCause::JointStates,
            fresh: false,
            silent_s: Some(0.102),
            detail: None,
        }),
    );
    golden(
        "safety_protective_stop.json",
        &ServerMessage::Safety(tandem_shared::robot::streams::SafetyEvent {
            t: 91.004,
            stream: tandem_shared::robot::streams::HoldCause::SafetyMode,
            fresh: false,
            silent_s: None,
            detail: Some("the safety mode is PROTECTIVE_STOP (3)".into()),
        }),
    );
    golden(
        "study.json",
        &ServerMessage::Study(StudyMessage {
            study: Study { participant: "P07".into(), condition: "hit_itvt".into(), trial: Some(3) },
            changed_by: "operator@127.0.0.1:50122".into(),
            t: 2.4,
        }),
    );
    golden(
        "note.json",
        &ServerMessage::Note(Note { t: 41.2, text: "part dropped".into(), by: "operator@127.0.0.1:50122".into() }),
    );
    golden(
        "trial.json",
        &ServerMessage::Trial(TrialMark {
            t: 96.3,
            mark: Mark::End { outcome: Outcome::Invalid, reason: Some("the participant dropped the sensor".into()) },
            by: "operator@127.0.0.1:50122".into(),
        }),
    );
    let next = StudyStep {
        participant: "P03".into(),
        period: 2,
        periods: 4,
        system: System::HitIt,
        trial: 4,
        trials: 6,
        label: "P03 · 2nd of 4 systems: HIT-IT · trial 4 of 6".into(),
    };
    golden(
        "study_progress.json",
        &ServerMessage::StudyProgress(StudyProgress {
            study: "replication".into(),
            ended: 15,
            planned: 240,
            next: Some(next),
            deviations: vec!["P02's Coexistence block already had its trials: done again".into()],
            questionnaires_due: vec![QuestionnaireDue {
                participant: "P03".into(),
                questionnaire: "post".into(),
                system: Some(System::Coexistence),
                label: "P03 · After working with this system · Coexistence".into(),
            }],
        }),
    );
    let trial = TrialLink { file: "session-1798200000000-part3".into(), start_s: 412.733 };
    golden(
        "study_tables.json",
        &ServerMessage::StudyTables(Box::new(StudyTables {
            study: "replication".into(),
            trials: 15,
            valid: 14,
            error: None,
            tables: vec![ReportTable {
                title: "Table I: each system's valid trials, mean ± SD".into(),
                note: None,
                columns: vec!["metric".into(), "Coexistence (n = 6)".into(), "HIT-IT (n = 5)".into()],
                rows: vec![ReportRow {
                    cells: vec!["completion time (s)".into(), "171.12 ± 45.41".into(), "132.80 ± 20.17".into()],
                    trial: None,
                }],
            }],
            plots: vec![StripPlot {
                metric: "completion_s".into(),
                label: "completion time (s)".into(),
                systems: vec![System::Coexistence, System::HitIt],
                points: vec![StripPoint {
                    participant: "P03".into(),
                    system: System::HitIt,
                    value: 128.4,
                    trial: trial.clone(),
                }],
                participants: vec![ParticipantLine { participant: "P03".into(), means: vec![None, Some(128.4)] }],
            }],
            trial_list: ReportTable {
                title: "Trials".into(),
                note: None,
                columns: vec!["participant".into(), "system".into(), "completion (s)".into()],
                rows: vec![ReportRow {
                    cells: vec!["P03".into(), "HIT-IT".into(), "128.40".into()],
                    trial: Some(trial),
                }],
            },
        })),
    );
    golden(
        "reply_link.json",
        &ServerMessage::Reply(Reply {
            link: Some(QuestionnaireLink {
                participant: "P03".into(),
                questionnaire: "post".into(),
                system: Some(System::Coexistence),
                path: "/q/5c0ffee5c0ffee5c0ffee5c0ffee5c0f".into(),
                expires_unix_ms: 1_798_200_000_000,
            }),
            ..Reply::ok(Some(15))
        }),
    );
    let error =
        parse_client_message(r#"{"type":"set_thresholds","id":8,"thresholds":{"coop_enter":1.5}}"#).unwrap_err();
    golden("reply_error.json", &ServerMessage::Reply(Reply::error(Some(8), error)));
}

#[test]
fn client_commands() {
    let commands = vec![
        ClientMessage::Auth { id: Some(1), token: "s3cret".into() },
        ClientMessage::SetThresholds {
            id: Some(2),
            thresholds: ThresholdsPatch { align_dwell_s: Some(2.5), ..Default::default() },
        },
        ClientMessage::Estop { id: Some(3) },
        ClientMessage::Resume { id: Some(4) },
        ClientMessage::ResetTrial { id: Some(5) },
        ClientMessage::SimControl { id: Some(6), action: SimAction::Speed, periods: None, factor: Some(2.0) },
        ClientMessage::Subscribe { id: Some(7), state_rate_hz: 10.0 },
        ClientMessage::SetStudy {
            id: Some(8),
            session: None,
            study: Study { participant: "P07".into(), condition: "hit_itvt".into(), trial: Some(3) },
        },
        ClientMessage::Note { id: Some(9), text: "participant paused".into(), t: Some(41.2) },
        ClientMessage::SetSystem { id: Some(10), system: System::HitIt },
        ClientMessage::TrialStart { id: Some(11) },
        ClientMessage::MarkFailure { id: Some(12), part: Some("2".into()) },
        ClientMessage::TrialEnd { id: Some(13), outcome: Outcome::Completed, reason: None },
        ClientMessage::StudyNext { id: Some(14) },
        ClientMessage::QuestionnaireLink {
            id: Some(15),
            participant: "P03".into(),
            questionnaire: "post".into(),
            system: Some(System::Coexistence),
        },
    ];
    // Every example parses back to itself through the real parser.
    for command in &commands {
        let text = serde_json::to_string(command).unwrap();
        assert_eq!(&parse_client_message(&text).unwrap(), command, "{text}");
    }
    golden("commands.json", &commands);
}
