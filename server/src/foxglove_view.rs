//! Foxglove's view of a session: Foxglove's well-known messages
//! (`foxglove.SceneUpdate`, `foxglove.FrameTransforms`, `foxglove.Log`),
//! made from Tandem's state frames, events and safety messages, for the
//! recordings (`record/`) and the live Foxglove server alike.
//!
//! The messages, their protobuf encoding and their schemas (each a
//! `FileDescriptorSet`) are the `foxglove` crate's: nothing here describes a
//! Foxglove type by hand. Tandem's own JSON channels stay beside these, and
//! they are what Foxglove's plot and state panels read: the posteriors
//! (`/tandem/intentions.posteriors.<node>`), the mode
//! (`/tandem/intentions.mode`), the force (an XY plot of
//! `/tandem/wrench.samples[:].t` against `.samples[:].force_n`).
//!
//! Conventions:
//! - Everything is in Tandem's robot base frame, `base` (the frame of
//!   every position in a frame); the tool's pose is `base` → `tool0` in
//!   [`TRANSFORMS`].
//! - Message timestamps are the log times (Unix epoch ns) the messages are
//!   logged at.
//! - Each topic's latest message is the whole of its part of the scene (a
//!   seek in Foxglove shows a topic's latest message): [`SCENE`] sends the
//!   arm, the tool and the wrist every frame (the wrist deleted when the
//!   track is not fresh; a camera's raw detections last
//!   [`DETECTION_LIFETIME_NS`]), [`REGIONS`] every region when a shade
//!   changes and at least once a second. The regions would otherwise be
//!   half of the scene's bytes, sent 30 times a second unchanged.
//! - Colours are the Okabe–Ito palette (distinguishable with every common
//!   colour-vision deficiency); a region goes from grey at posterior 0 to
//!   bluish green at 1, the same shading as RViz's markers
//!   (`ros::bridge::markers`).

use foxglove::Encode;
use foxglove::messages::{
    Color, CubePrimitive, Duration, FrameTransform, FrameTransforms, LinePrimitive, Log, Point3 as Point3Msg, Pose,
    Quaternion, SceneEntity, SceneEntityDeletion, SceneUpdate, SpherePrimitive, TextPrimitive, Timestamp, Vector3,
    line_primitive::Type as LineType, log::Level, scene_entity_deletion::Type as DeletionType,
};
use nalgebra::{Isometry3, Point3, Vector3 as V3};
use tandem_shared::Region;
use tandem_shared::flow::itvt::Event;
use tandem_shared::protocol::StateFrame;
use tandem_shared::robot::streams::SafetyEvent;
use tandem_shared::robot::ur5e::Ur5e;

/// What moves, every frame: the arm, the tool, the wrist, the detections.
pub const SCENE: &str = "/foxglove/scene";
/// The regions, shaded by posterior, when they change ([`Scene::regions`]).
pub const REGIONS: &str = "/foxglove/regions";
/// The tool's pose: `base` → `tool0`.
pub const TRANSFORMS: &str = "/foxglove/tf";
/// The flow's events and the safety messages, for Foxglove's log panel.
pub const LOG: &str = "/foxglove/log";

/// Tandem's frame (every position of a state frame), and the tool's.
pub const BASE_FRAME: &str = "base";
pub const TOOL_FRAME: &str = "tool0";

/// The UR5e's links are tubes of about 90 mm (its upper arm and forearm).
const LINK_DIAMETER_M: f64 = 0.09;
const TOOL_DIAMETER_M: f64 = 0.04;
/// A region drawn without a size ([`Region::half_size`]).
const DEFAULT_REGION_SIZE_M: f64 = 0.05;
/// How long a raw detection stays in the scene.
pub const DETECTION_LIFETIME_NS: u32 = 200_000_000;

/// Okabe–Ito.
const GREY: [f64; 3] = [0.6, 0.6, 0.6];
const BLUISH_GREEN: [f64; 3] = [0.0, 0.62, 0.45];
const VERMILLION: [f64; 3] = [0.84, 0.37, 0.0];
const YELLOW: [f64; 3] = [0.94, 0.89, 0.26];
const BLUE: [f64; 3] = [0.0, 0.45, 0.70];
/// One per camera, in the order of the cell file.
const CAMERA_COLORS: [[f64; 3]; 4] = [[0.34, 0.71, 0.91], [0.90, 0.62, 0.0], [0.80, 0.47, 0.65], [0.0, 0.0, 0.0]];

/// One of the channels this module fills: its topic and the `foxglove`
/// crate's schema and message encoding for its type.
pub struct Channel {
    pub topic: &'static str,
    pub schema: foxglove::Schema,
    pub message_encoding: String,
}

fn channel<T: Encode>(topic: &'static str) -> Channel {
    let schema = T::get_schema().expect("Foxglove's well-known messages have schemas");
    Channel { topic, schema, message_encoding: T::get_message_encoding() }
}

/// Every Foxglove channel, in the order the recorder registers them.
pub fn channels() -> Vec<Channel> {
    vec![
        channel::<SceneUpdate>(SCENE),
        channel::<SceneUpdate>(REGIONS),
        channel::<FrameTransforms>(TRANSFORMS),
        channel::<Log>(LOG),
    ]
}

/// A message's bytes, as its channel's encoding says.
pub fn encode(message: &impl Encode) -> Vec<u8> {
    let mut data = Vec::with_capacity(message.encoded_len().unwrap_or(256));
    // A Vec grows as needed: prost fails only on a buffer without room.
    message.encode(&mut data).expect("a Vec always has room");
    data
}

/// Foxglove's scene of one workcell, frame after frame. It keeps what it
/// last sent of the regions, which change only with the posteriors.
#[derive(Debug, Clone, Default)]
pub struct Scene {
    regions: Vec<Region>,
    cameras: Vec<String>,
    /// The region shades last sent ([`shade_step`]) and when (ns).
    sent_regions: Option<(Vec<u32>, u64)>,
}

impl Scene {
    /// The scene of `cell` (in any frame: it is turned into the base frame).
    pub fn new(cell: &tandem_shared::robot::workcell::Workcell) -> Scene {
        let cell = cell.in_base_frame();
        Scene { regions: cell.region, cameras: cell.camera.into_iter().map(|c| c.name).collect(), sent_regions: None }
    }

    /// What moves at `frame`, logged at `log_time_ns` on [`SCENE`]: the arm
    /// and its tool, the fused wrist (or its deletion), the cameras' raw
    /// detections.
    pub fn update(&self, frame: &StateFrame, log_time_ns: u64) -> SceneUpdate {
        let stamp = timestamp(log_time_ns);
        let entity =
            |id: String| SceneEntity { timestamp: Some(stamp), frame_id: BASE_FRAME.into(), id, ..Default::default() };
        let mut entities = vec![SceneEntity {
            lines: arm(&frame.joints.position, &frame.end_effector).into(),
            spheres: vec![sphere(&frame.end_effector, TOOL_DIAMETER_M, YELLOW, 1.0)],
            ..entity("arm".into())
        }];
        let mut deletions = Vec::new();
        match frame.wrist {
            Some(w) => entities
                .push(SceneEntity { spheres: vec![sphere(&w, 0.06, VERMILLION, 0.9)], ..entity("wrist".into()) }),
            None => deletions.push(SceneEntityDeletion {
                timestamp: Some(stamp),
                r#type: DeletionType::MatchingId as i32,
                id: "wrist".into(),
            }),
        }
        for (i, camera) in self.cameras.iter().enumerate() {
            let seen: Vec<_> = frame.detections.iter().filter(|d| &d.camera == camera).collect();
            if seen.is_empty() {
                continue;
            }
            let rgb = CAMERA_COLORS[i % CAMERA_COLORS.len()];
            entities.push(SceneEntity {
                lifetime: Some(Duration::new(0, DETECTION_LIFETIME_NS)),
                spheres: seen.iter().map(|d| sphere(&d.position, 0.03, rgb, 0.8)).collect(),
                ..entity(format!("detections/{camera}"))
            });
        }
        SceneUpdate { deletions, entities }
    }

    /// The regions at `frame`, for [`REGIONS`], when they look different
    /// from what was last sent (a shade a [`SHADE_STEPS`]th apart) or
    /// [`REGIONS_EVERY_NS`] has passed since (so a viewer that joins or
    /// seeks has them within that time); `None` otherwise. Each region is a
    /// cube shaded by its posterior, labelled with its name.
    pub fn regions(&mut self, frame: &StateFrame, log_time_ns: u64) -> Option<SceneUpdate> {
        let shades: Vec<u32> = self.regions.iter().map(|r| shade_step(posterior(frame, &r.name))).collect();
        if let Some((sent, at_ns)) = &self.sent_regions
            && *sent == shades
            && log_time_ns < at_ns + REGIONS_EVERY_NS
        {
            return None;
        }
        let stamp = timestamp(log_time_ns);
        let entities = self
            .regions
            .iter()
            .zip(&shades)
            .map(|(region, step)| {
                let size = region.half_size.map_or(V3::repeat(DEFAULT_REGION_SIZE_M), |h| h * 2.0);
                let above = region.center + V3::new(0.0, 0.0, size.z / 2.0 + 0.03);
                SceneEntity {
                    timestamp: Some(stamp),
                    frame_id: BASE_FRAME.into(),
                    id: format!("region/{}", region.name),
                    cubes: vec![CubePrimitive {
                        pose: Some(pose(&Isometry3::translation(region.center.x, region.center.y, region.center.z))),
                        size: Some(Vector3 { x: size.x, y: size.y, z: size.z.max(0.005) }),
                        color: Some(region_color(f64::from(*step) / f64::from(SHADE_STEPS))),
                    }],
                    texts: vec![TextPrimitive {
                        pose: Some(pose(&Isometry3::translation(above.x, above.y, above.z))),
                        billboard: true,
                        font_size: 14.0,
                        scale_invariant: true,
                        color: Some(color([0.1, 0.1, 0.1], 1.0)),
                        text: region.name.clone(),
                    }],
                    ..Default::default()
                }
            })
            .collect();
        self.sent_regions = Some((shades, log_time_ns));
        Some(SceneUpdate { deletions: Vec::new(), entities })
    }

    /// The tool's pose at `frame`: `base` → `tool0`.
    pub fn transforms(&self, frame: &StateFrame, log_time_ns: u64) -> FrameTransforms {
        let tool = Ur5e::default().forward(&frame.joints.position.into()).frames[6];
        let p = pose(&tool);
        FrameTransforms {
            transforms: vec![FrameTransform {
                timestamp: Some(timestamp(log_time_ns)),
                parent_frame_id: BASE_FRAME.into(),
                child_frame_id: TOOL_FRAME.into(),
                translation: p.position,
                rotation: p.orientation,
            }],
        }
    }
}

/// A region's shade is drawn in this many steps of posterior.
pub const SHADE_STEPS: u32 = 20;
/// The regions are sent at least this often (ns).
pub const REGIONS_EVERY_NS: u64 = 1_000_000_000;

/// The step of [`SHADE_STEPS`] nearest to posterior `p`.
fn shade_step(p: f64) -> u32 {
    (p * f64::from(SHADE_STEPS)).round() as u32
}

/// A flow event as a log line: its kind and its fields.
pub fn event_log(event: &Event, log_time_ns: u64) -> Log {
    let fields = serde_json::to_value(&event.kind).unwrap_or_default();
    let details: Vec<String> = fields
        .as_object()
        .into_iter()
        .flatten()
        .filter(|(k, _)| *k != "event")
        .map(|(k, v)| format!("{k}={}", v.as_str().map_or_else(|| v.to_string(), str::to_owned)))
        .collect();
    let message = if details.is_empty() {
        event.kind.as_str().to_owned()
    } else {
        format!("{} {}", event.kind.as_str(), details.join(" "))
    };
    log(Level::Info, "tandem.flow", message, log_time_ns)
}

/// A safety message as a log line: an error when it holds the robot, a
/// warning when its cause has cleared.
pub fn safety_log(event: &SafetyEvent, log_time_ns: u64) -> Log {
    let level = if event.fresh { Level::Warning } else { Level::Error };
    log(level, "tandem.safety", event.describe(), log_time_ns)
}

/// A researcher's note as a log line (`tandem.note`), at the moment it is about.
pub fn note_log(note: &tandem_shared::protocol::study::Note, log_time_ns: u64) -> Log {
    log(Level::Info, "tandem.note", note.describe(), log_time_ns)
}

/// A trial's start, end or failure mark as a log line (`tandem.trial`).
pub fn trial_log(mark: &tandem_shared::protocol::trial::TrialMark, log_time_ns: u64) -> Log {
    log(Level::Info, "tandem.trial", mark.describe(), log_time_ns)
}

fn log(level: Level, name: &str, message: String, log_time_ns: u64) -> Log {
    Log {
        timestamp: Some(timestamp(log_time_ns)),
        level: level as i32,
        message,
        name: name.into(),
        ..Default::default()
    }
}

/// The posterior `frame` gives the node `name` (0 when the active tree has none).
pub fn posterior(frame: &StateFrame, name: &str) -> f64 {
    frame.posteriors.iter().find(|(n, _)| n == name).map_or(0.0, |(_, p)| *p).clamp(0.0, 1.0)
}

/// A region's shade at posterior `p`: grey and faint at 0, bluish green
/// and nearly opaque at 1 (RGBA, each in 0..=1).
pub fn region_rgba(p: f64) -> [f64; 4] {
    let mix = |i: usize| GREY[i] + (BLUISH_GREEN[i] - GREY[i]) * p;
    [mix(0), mix(1), mix(2), 0.3 + 0.6 * p]
}

fn region_color(p: f64) -> Color {
    let [r, g, b, a] = region_rgba(p);
    Color { r, g, b, a }
}

/// The arm as a line of [`LINK_DIAMETER_M`] through every joint's origin
/// and the flange (Tandem's UR5e kinematics, `tandem_shared::robot::ur5e`),
/// the links as the operator UI draws them; then the tool, a line of
/// [`TOOL_DIAMETER_M`] from the flange to the tool point `tcp`.
fn arm(q: &[f64; 6], tcp: &Point3<f64>) -> [LinePrimitive; 2] {
    let origins = Ur5e::default().forward(&(*q).into()).joint_positions();
    let line = |points: &[Point3<f64>], thickness: f64, rgb: [f64; 3]| LinePrimitive {
        r#type: LineType::LineStrip as i32,
        pose: Some(pose(&Isometry3::identity())),
        thickness,
        scale_invariant: false,
        points: points.iter().map(|p| Point3Msg { x: p.x, y: p.y, z: p.z }).collect(),
        color: Some(color(rgb, 0.9)),
        ..Default::default()
    };
    [line(&origins, LINK_DIAMETER_M, BLUE), line(&[origins[6], *tcp], TOOL_DIAMETER_M, YELLOW)]
}

fn sphere(at: &Point3<f64>, diameter_m: f64, rgb: [f64; 3], alpha: f64) -> SpherePrimitive {
    SpherePrimitive {
        pose: Some(pose(&Isometry3::translation(at.x, at.y, at.z))),
        size: Some(Vector3 { x: diameter_m, y: diameter_m, z: diameter_m }),
        color: Some(color(rgb, alpha)),
    }
}

fn pose(iso: &Isometry3<f64>) -> Pose {
    let (t, q) = (iso.translation.vector, iso.rotation);
    Pose {
        position: Some(Vector3 { x: t.x, y: t.y, z: t.z }),
        orientation: Some(Quaternion { x: q.i, y: q.j, z: q.k, w: q.w }),
    }
}

fn color([r, g, b]: [f64; 3], a: f64) -> Color {
    Color { r, g, b, a }
}

/// A Unix epoch time (ns) as Foxglove's `Timestamp` (seconds fit until 2106).
pub fn timestamp(unix_ns: u64) -> Timestamp {
    let sec = u32::try_from(unix_ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (unix_ns % 1_000_000_000) as u32)
}

#[cfg(test)]
mod tests {
    use super::*;
    use foxglove::Decode;
    use tandem_shared::robot::workcell::Workcell;

    fn frame() -> StateFrame {
        let cell = Workcell::default();
        let message = serde_json::from_str(include_str!("../../docs/protocol/state.json"));
        let Ok(tandem_shared::protocol::ServerMessage::State(mut frame)) = message else { panic!("{message:?}") };
        frame.posteriors = vec![(cell.region[0].name.clone(), 0.75)];
        *frame
    }

    #[test]
    fn the_arm_runs_through_every_joint_origin_to_the_flange_and_its_tool_on_to_the_tool_point() {
        let q = [0.3, -1.2, 1.0, -1.4, -1.57, 0.2];
        let origins = Ur5e::default().forward(&q.into()).joint_positions();
        let tcp = Point3::new(0.35, 0.15, 0.26);
        let [line, tool] = arm(&q, &tcp);
        assert_eq!(line.points.len(), 7, "six links");
        for (point, origin) in line.points.iter().zip(&origins) {
            assert_eq!([point.x, point.y, point.z], [origin.x, origin.y, origin.z]);
        }
        assert_eq!(line.thickness, LINK_DIAMETER_M);
        assert_eq!(line.pose, Some(pose(&Isometry3::identity())));
        let ends: Vec<[f64; 3]> = tool.points.iter().map(|p| [p.x, p.y, p.z]).collect();
        assert_eq!(ends, [[origins[6].x, origins[6].y, origins[6].z], [tcp.x, tcp.y, tcp.z]], "flange to tool point");
        assert_eq!(tool.thickness, TOOL_DIAMETER_M);
    }

    #[test]
    fn a_frame_is_a_scene_that_decodes_as_foxglove_writes_it() {
        let scene = Scene::new(&Workcell::default());
        let mut frame = frame();
        let log_time_ns = 1_765_000_000_123_456_789;
        let update = scene.update(&frame, log_time_ns);
        assert_eq!(SceneUpdate::decode(encode(&update).as_slice()).unwrap(), update);
        assert_eq!(update.entities[0].id, "arm");
        assert_eq!(update.entities[0].spheres[0].pose.unwrap().position.unwrap().x, frame.end_effector.x);
        let stamp = update.entities[0].timestamp.unwrap();
        assert_eq!((stamp.sec(), stamp.nsec()), (1_765_000_000, 123_456_789));
        assert!(update.entities.iter().all(|e| e.frame_id == BASE_FRAME));

        // The wrist is there while fresh, deleted when not.
        frame.wrist = Some(Point3::new(0.4, 0.1, 0.2));
        let update = scene.update(&frame, log_time_ns);
        assert!(update.entities.iter().any(|e| e.id == "wrist") && update.deletions.is_empty());
        frame.wrist = None;
        let update = scene.update(&frame, log_time_ns);
        assert!(!update.entities.iter().any(|e| e.id == "wrist"));
        assert_eq!(update.deletions[0].id, "wrist");
    }

    #[test]
    fn regions_are_sent_when_their_shade_changes_and_every_second() {
        let cell = Workcell::default();
        let mut scene = Scene::new(&cell);
        let mut frame = frame();
        let first = scene.regions(&frame, 0).expect("the first frame sends them");
        assert_eq!(first.entities.len(), cell.region.len());
        let name = &cell.region[0].name;
        let shaded = first.entities.iter().find(|e| e.id == format!("region/{name}")).unwrap();
        assert_eq!(shaded.cubes[0].color, Some(region_color(0.75)));
        assert_eq!(shaded.texts[0].text, *name);
        // Less than a step: nothing new to draw.
        frame.posteriors[0].1 = 0.76;
        assert_eq!(scene.regions(&frame, 33_000_000), None);
        // A step: sent.
        frame.posteriors[0].1 = 0.80;
        let moved = scene.regions(&frame, 66_000_000).expect("a new shade");
        assert_eq!(moved.entities[0].cubes[0].color, Some(region_color(0.80)));
        // Unchanged, but a second has passed.
        assert_eq!(scene.regions(&frame, 1_000_000_000), None);
        assert!(scene.regions(&frame, 1_066_000_000).is_some());
    }

    #[test]
    fn detections_are_grouped_by_camera_and_fade() {
        let cell = Workcell::default();
        let scene = Scene::new(&cell);
        let mut frame = frame();
        let camera = cell.camera[0].name.clone();
        frame.detections = vec![
            tandem_shared::protocol::DetectionReport {
                camera: camera.clone(),
                stamp: 0.1,
                position: Point3::new(0.1, 0.2, 0.3),
            },
            tandem_shared::protocol::DetectionReport {
                camera: camera.clone(),
                stamp: 0.12,
                position: Point3::new(0.1, 0.2, 0.4),
            },
        ];
        let update = scene.update(&frame, 0);
        let seen = update.entities.iter().find(|e| e.id == format!("detections/{camera}")).unwrap();
        assert_eq!(seen.spheres.len(), 2);
        assert_eq!(seen.lifetime, Some(Duration::new(0, DETECTION_LIFETIME_NS)));
        assert_eq!(update.entities.iter().filter(|e| e.id.starts_with("detections/")).count(), 1);
    }

    #[test]
    fn a_hold_is_an_error_and_its_clearing_a_warning() {
        let mut event = SafetyEvent {
            t: 1.0,
            stream: tandem_shared::robot::streams::HoldCause::Wrist,
            fresh: false,
            silent_s: Some(0.31),
            detail: None,
        };
        assert_eq!(safety_log(&event, 5).level, Level::Error as i32);
        event.fresh = true;
        assert_eq!(safety_log(&event, 5).level, Level::Warning as i32);
        let contact = Event { t: 2.0, kind: tandem_shared::flow::itvt::EventKind::Contact { force_n: 6.5 } };
        assert_eq!(event_log(&contact, 5).message, "contact force_n=6.5");
        let aligned =
            Event { t: 2.0, kind: tandem_shared::flow::itvt::EventKind::AlignmentStarted { region: "bolt".into() } };
        assert_eq!(event_log(&aligned, 5).message, "alignment_started region=bolt");
    }

    #[test]
    fn channels_carry_the_crates_protobuf_descriptors() {
        for c in channels() {
            assert_eq!(c.message_encoding, "protobuf");
            assert_eq!(c.schema.encoding, "protobuf");
            assert!(c.schema.name.starts_with("foxglove."), "{}", c.schema.name);
            assert!(!c.schema.data.is_empty());
        }
    }
}
