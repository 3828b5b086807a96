//! The `/tandem/flow_inputs` message as a session file holds it: a batch of
//! calls in protobuf, by column ([`PackedCalls`], schema
//! `tandem.FlowInputs`), whose descriptor the file carries
//! ([`descriptor_set`]) so that any protobuf reader (Foxglove, Python's
//! `mcap-protobuf-support`) decodes it.
//!
//! Why not JSON, as the other Tandem channels: the call log is nearly all
//! 500 Hz force samples, two million calls an hour, and only what-if reads
//! it, all of it at once. As JSON an hour was 87 MB for the browser to
//! parse, number by number; as columns of doubles it is 31 MB that decode
//! by copying, and compress better (a column of sample times is nearly
//! regular). Sessions recorded before this (JSON, schema encoding
//! `jsonschema`) still read: [`decode`] goes by the channel's message
//! encoding.
//!
//! A double keeps its bits: a re-run from the packed calls makes the
//! recorded decisions exactly, `-0.0` included. The two rare calls, a
//! trial's configuration and a threshold change, are their JSON (the
//! `tandem.Config` and `tandem.Thresholds` channels' forms) in string
//! columns.

use prost::Message;
use prost_types::field_descriptor_proto::{Label, Type};
use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto, FileDescriptorSet};

use super::{FlowInput, FlowInputs};

/// The schema's name in a session file (package `tandem`).
pub const SCHEMA_NAME: &str = "tandem.FlowInputs";

/// One batch of calls. `calls` names each call's kind, in order, one
/// [`Call`] byte each; a call's numbers are the next entries of its kind's
/// columns (a track's wrist, three entries of `wrist_m`).
#[derive(Clone, PartialEq, Message)]
pub struct PackedCalls {
    /// Session time at the start of the batch's trial (s): a call's session
    /// time is this plus its `t`.
    #[prost(double, tag = "1")]
    pub trial_start_s: f64,
    #[prost(bytes = "vec", tag = "2")]
    pub calls: Vec<u8>,
    #[prost(double, repeated, tag = "3")]
    pub force_t_s: Vec<f64>,
    #[prost(double, repeated, tag = "4")]
    pub force_n: Vec<f64>,
    /// Both kinds of track.
    #[prost(double, repeated, tag = "5")]
    pub track_t_s: Vec<f64>,
    /// x, y, z per track, in the workcell frame.
    #[prost(double, repeated, tag = "6")]
    pub wrist_m: Vec<f64>,
    /// x, y, z per track with an end effector.
    #[prost(double, repeated, tag = "7")]
    pub end_effector_m: Vec<f64>,
    #[prost(double, repeated, tag = "8")]
    pub pop_task_t_s: Vec<f64>,
    #[prost(double, repeated, tag = "9")]
    pub thresholds_t_s: Vec<f64>,
    /// Each change's thresholds, as JSON.
    #[prost(string, repeated, tag = "10")]
    pub thresholds_json: Vec<String>,
    /// Each trial start's configuration, as JSON.
    #[prost(string, repeated, tag = "11")]
    pub start_config_json: Vec<String>,
}

/// The kind of a call, as its byte in [`PackedCalls::calls`]. The numbers
/// are the file format's: never renumber one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum Call {
    Start = 1,
    Force = 2,
    Track = 3,
    TrackWithEndEffector = 4,
    PopTask = 5,
    Thresholds = 6,
}

impl Call {
    pub fn from_byte(byte: u8) -> Result<Call, CallsError> {
        Ok(match byte {
            1 => Call::Start,
            2 => Call::Force,
            3 => Call::Track,
            4 => Call::TrackWithEndEffector,
            5 => Call::PopTask,
            6 => Call::Thresholds,
            other => return Err(CallsError::UnknownCall(other)),
        })
    }
}

/// A flow-inputs message that does not read.
#[derive(Debug, thiserror::Error)]
pub enum CallsError {
    #[error("not JSON flow inputs: {0}")]
    Json(#[from] serde_json::Error),
    #[error("not protobuf flow inputs: {0}")]
    Protobuf(#[from] prost::DecodeError),
    #[error("flow inputs in an unknown message encoding `{0}` (json or protobuf)")]
    Encoding(String),
    #[error("a call of unknown kind {0}")]
    UnknownCall(u8),
    #[error("the {column} column holds {held} entries where the calls need {needed}")]
    Columns { column: &'static str, held: usize, needed: usize },
    #[error("a call's JSON: {0}")]
    CallJson(serde_json::Error),
}

/// A `/tandem/flow_inputs` message in its channel's message encoding:
/// `protobuf` (today's sessions) or `json` (older ones), packed either way.
/// Its columns are checked when it is read ([`PackedCalls::unpack`],
/// [`super::CallLog::push`]).
pub fn decode(message_encoding: &str, data: &[u8]) -> Result<PackedCalls, CallsError> {
    match message_encoding {
        "protobuf" => Ok(PackedCalls::decode(data)?),
        "json" => {
            let batch: FlowInputs = serde_json::from_slice(data)?;
            Ok(PackedCalls::pack(batch.trial_start_s, &batch.inputs))
        }
        other => Err(CallsError::Encoding(other.into())),
    }
}

impl PackedCalls {
    /// A batch of calls of the trial that starts at `trial_start_s`
    /// (session time, s), by column.
    pub fn pack(trial_start_s: f64, inputs: &[FlowInput]) -> PackedCalls {
        let mut p = PackedCalls { trial_start_s, ..PackedCalls::default() };
        for input in inputs {
            let call = match input {
                FlowInput::Start { config } => {
                    // A config is plain data: serialising it cannot fail.
                    p.start_config_json.push(serde_json::to_string(config).unwrap_or_default());
                    Call::Start
                }
                FlowInput::Force { t, force_n } => {
                    p.force_t_s.push(*t);
                    p.force_n.push(*force_n);
                    Call::Force
                }
                FlowInput::Track { t, wrist, end_effector } => {
                    p.track_t_s.push(*t);
                    p.wrist_m.extend([wrist.x, wrist.y, wrist.z]);
                    match end_effector {
                        Some(e) => {
                            p.end_effector_m.extend([e.x, e.y, e.z]);
                            Call::TrackWithEndEffector
                        }
                        None => Call::Track,
                    }
                }
                FlowInput::PopTask { t } => {
                    p.pop_task_t_s.push(*t);
                    Call::PopTask
                }
                FlowInput::Thresholds { t, thresholds } => {
                    p.thresholds_t_s.push(*t);
                    p.thresholds_json.push(serde_json::to_string(thresholds).unwrap_or_default());
                    Call::Thresholds
                }
            };
            p.calls.push(call as u8);
        }
        p
    }

    /// The batch's calls, as the flow takes them: read as a one-batch
    /// [`super::CallLog`] reads them (checked, and the JSON parsed, alike).
    pub fn unpack(&self) -> Result<FlowInputs, CallsError> {
        let mut log = super::CallLog::default();
        log.push(self)?;
        Ok(FlowInputs { trial_start_s: self.trial_start_s, inputs: log.calls().map(|(_, input)| input).collect() })
    }

    /// How many calls of each kind the batch names (a track with an end
    /// effector counts as a track, and again as its own kind).
    pub fn counts(&self) -> Result<[usize; 7], CallsError> {
        let mut n = [0; 7];
        for &byte in &self.calls {
            let call = Call::from_byte(byte)?;
            n[call as usize] += 1;
            if call == Call::TrackWithEndEffector {
                n[Call::Track as usize] += 1;
            }
        }
        Ok(n)
    }

    /// Every column holds what the calls need: after this, reading the
    /// calls cannot run off a column (a damaged or hostile file is an
    /// error, never a panic).
    pub fn check(&self) -> Result<(), CallsError> {
        let n = self.counts()?;
        let columns: [(&'static str, usize, usize); 10] = [
            ("start_config_json", self.start_config_json.len(), n[Call::Start as usize]),
            ("force_t_s", self.force_t_s.len(), n[Call::Force as usize]),
            ("force_n", self.force_n.len(), n[Call::Force as usize]),
            ("track_t_s", self.track_t_s.len(), n[Call::Track as usize]),
            ("wrist_m", self.wrist_m.len(), 3 * n[Call::Track as usize]),
            ("end_effector_m", self.end_effector_m.len(), 3 * n[Call::TrackWithEndEffector as usize]),
            ("pop_task_t_s", self.pop_task_t_s.len(), n[Call::PopTask as usize]),
            ("thresholds_t_s", self.thresholds_t_s.len(), n[Call::Thresholds as usize]),
            ("thresholds_json", self.thresholds_json.len(), n[Call::Thresholds as usize]),
            ("calls", self.calls.len(), n.iter().sum::<usize>() - n[Call::TrackWithEndEffector as usize]),
        ];
        match columns.into_iter().find(|(_, held, needed)| held != needed) {
            Some((column, held, needed)) => Err(CallsError::Columns { column, held, needed }),
            None => Ok(()),
        }
    }
}

/// A call's JSON column entry (a configuration, thresholds), read.
pub(super) fn call_json<T: serde::de::DeserializeOwned>(json: &str) -> Result<T, CallsError> {
    serde_json::from_str(json).map_err(CallsError::CallJson)
}

/// The fields of [`PackedCalls`] as its descriptor declares them: name,
/// number, type, repeated. The tests hold them to the derive's encoding.
const FIELDS: [(&str, i32, Type, bool); 11] = [
    ("trial_start_s", 1, Type::Double, false),
    ("calls", 2, Type::Bytes, false),
    ("force_t_s", 3, Type::Double, true),
    ("force_n", 4, Type::Double, true),
    ("track_t_s", 5, Type::Double, true),
    ("wrist_m", 6, Type::Double, true),
    ("end_effector_m", 7, Type::Double, true),
    ("pop_task_t_s", 8, Type::Double, true),
    ("thresholds_t_s", 9, Type::Double, true),
    ("thresholds_json", 10, Type::String, true),
    ("start_config_json", 11, Type::String, true),
];

/// The schema's data in a session file: a `FileDescriptorSet` holding
/// `tandem/flow_inputs.proto` (proto3, package `tandem`, message
/// `FlowInputs`), encoded, as MCAP's protobuf profile asks.
pub fn descriptor_set() -> Vec<u8> {
    let field = |(name, number, kind, repeated): (&str, i32, Type, bool)| FieldDescriptorProto {
        name: Some(name.into()),
        number: Some(number),
        label: Some(if repeated { Label::Repeated } else { Label::Optional } as i32),
        r#type: Some(kind as i32),
        json_name: Some(lower_camel(name)),
        ..FieldDescriptorProto::default()
    };
    let message = DescriptorProto {
        name: Some("FlowInputs".into()),
        field: FIELDS.into_iter().map(field).collect(),
        ..DescriptorProto::default()
    };
    let file = FileDescriptorProto {
        name: Some("tandem/flow_inputs.proto".into()),
        package: Some("tandem".into()),
        message_type: vec![message],
        syntax: Some("proto3".into()),
        ..FileDescriptorProto::default()
    };
    FileDescriptorSet { file: vec![file] }.encode_to_vec()
}

/// A field's JSON name, as protoc makes it: `force_t_s` is `forceTS`.
fn lower_camel(name: &str) -> String {
    let mut out = String::new();
    let mut upper = false;
    for c in name.chars() {
        match c {
            '_' => upper = true,
            c if upper => {
                out.extend(c.to_uppercase());
                upper = false;
            }
            c => out.push(c),
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::flow::itvt::ItvtConfig;
    use crate::flow::thresholds::Thresholds;
    use nalgebra::Point3;
    use prost::encoding::{DecodeContext, WireType, decode_key, skip_field};

    /// A batch with every kind of call, and doubles whose bits a careless
    /// encoding would lose.
    fn every_call() -> FlowInputs {
        let config = ItvtConfig { kappa: 0.5, ..ItvtConfig::new(Vec::new()) };
        let inputs = vec![
            FlowInput::Start { config },
            FlowInput::Force { t: 1e-300, force_n: -0.0 },
            FlowInput::Track { t: 0.033, wrist: Point3::new(0.1, -0.2, 0.30000000000000004), end_effector: None },
            FlowInput::Force { t: 0.034, force_n: f64::MAX },
            FlowInput::Track {
                t: 0.066,
                wrist: Point3::new(1.0, 2.0, 3.0),
                end_effector: Some(Point3::new(f64::MIN_POSITIVE, -1.5, 0.25)),
            },
            FlowInput::PopTask { t: 0.07 },
            FlowInput::Thresholds { t: 0.08, thresholds: Thresholds { align_dwell_s: 4.5, ..Thresholds::default() } },
        ];
        FlowInputs { trial_start_s: 190.25, inputs }
    }

    fn bits(batch: &FlowInputs) -> String {
        serde_json::to_string(batch).unwrap()
    }

    #[test]
    fn a_batch_packed_encoded_and_decoded_gives_back_every_call_with_the_same_bits() {
        let batch = every_call();
        let packed = PackedCalls::pack(batch.trial_start_s, &batch.inputs);
        assert_eq!(packed.calls, [1, 2, 3, 2, 4, 5, 6]);
        assert_eq!((packed.force_t_s.len(), packed.wrist_m.len(), packed.end_effector_m.len()), (2, 6, 3));
        let read = decode("protobuf", &packed.encode_to_vec()).unwrap().unpack().unwrap();
        assert_eq!(read, batch);
        assert_eq!(bits(&read), bits(&batch), "-0.0 is not 0.0");
        // An older session's JSON message reads as the same packed batch.
        assert_eq!(decode("json", bits(&batch).as_bytes()).unwrap(), packed);
        // An empty batch, and one whose trial starts at 0 (the field then
        // left out of the encoding, as proto3 does).
        let empty = PackedCalls::pack(0.0, &[]);
        assert!(empty.encode_to_vec().is_empty());
        assert_eq!(
            decode("protobuf", &[]).unwrap().unpack().unwrap(),
            FlowInputs { trial_start_s: 0.0, inputs: vec![] }
        );
    }

    #[test]
    fn a_damaged_batch_is_an_error_that_says_what_is_wrong_never_a_panic() {
        let batch = every_call();
        let packed = PackedCalls::pack(batch.trial_start_s, &batch.inputs);
        let short = PackedCalls { wrist_m: packed.wrist_m[..5].to_vec(), ..packed.clone() };
        let e = short.unpack().unwrap_err().to_string();
        assert_eq!(e, "the wrist_m column holds 5 entries where the calls need 6");
        let more_calls = PackedCalls { calls: [packed.calls.clone(), vec![2]].concat(), ..packed.clone() };
        assert!(matches!(more_calls.check(), Err(CallsError::Columns { column: "force_t_s", held: 2, needed: 3 })));
        let unknown = PackedCalls { calls: vec![9], ..PackedCalls::default() };
        assert_eq!(unknown.unpack().unwrap_err().to_string(), "a call of unknown kind 9");
        let bad_json =
            PackedCalls { start_config_json: vec!["{".into()], ..PackedCalls::pack(0.0, &batch.inputs[..1]) };
        assert!(matches!(bad_json.unpack(), Err(CallsError::CallJson(_))));
        assert!(matches!(decode("protobuf", &[0x0a, 0x05, 0x01]), Err(CallsError::Protobuf(_))));
        assert!(matches!(decode("json", b"[1]"), Err(CallsError::Json(_))));
        assert_eq!(
            decode("cbor", b"").unwrap_err().to_string(),
            "flow inputs in an unknown message encoding `cbor` (json or protobuf)"
        );
        // Every cut of a good message: an error or a batch, never a panic.
        let bytes = packed.encode_to_vec();
        for end in 0..bytes.len() {
            if let Ok(cut) = decode("protobuf", &bytes[..end]) {
                let _ = cut.unpack();
            }
        }
    }

    #[test]
    fn the_descriptor_declares_the_fields_the_derive_encodes() {
        let batch = every_call();
        let packed = PackedCalls::pack(batch.trial_start_s, &batch.inputs);
        // On the wire: each field once, with the wire type its declared
        // type has (a repeated double packed, length-delimited).
        let bytes = packed.encode_to_vec();
        let mut buf = bytes.as_slice();
        let mut seen = Vec::new();
        while !buf.is_empty() {
            let (tag, wire) = decode_key(&mut buf).unwrap();
            skip_field(wire, tag, &mut buf, DecodeContext::default()).unwrap();
            seen.push((tag as i32, wire));
        }
        let declared: Vec<(i32, WireType)> = FIELDS
            .iter()
            .map(|&(_, number, kind, repeated)| {
                let wire = match (kind, repeated) {
                    (Type::Double, false) => WireType::SixtyFourBit,
                    _ => WireType::LengthDelimited,
                };
                (number, wire)
            })
            .collect();
        assert_eq!(seen, declared);
        // And by name, in order (prost's Debug names the struct's fields).
        let debug = format!("{packed:?}");
        let mut at = 0;
        for (name, ..) in FIELDS {
            let found = debug[at..].find(&format!(" {name}: ")).unwrap_or_else(|| panic!("{name} in {debug}"));
            at += found + name.len();
        }
        // The descriptor set itself: one proto3 file, package tandem,
        // message FlowInputs, whose full name is the schema's.
        let set = FileDescriptorSet::decode(descriptor_set().as_slice()).unwrap();
        let file = &set.file[0];
        assert_eq!((file.package(), file.syntax(), file.message_type[0].name()), ("tandem", "proto3", "FlowInputs"));
        assert_eq!(format!("{}.{}", file.package(), file.message_type[0].name()), SCHEMA_NAME);
        let names: Vec<(&str, &str)> = file.message_type[0].field.iter().map(|f| (f.name(), f.json_name())).collect();
        assert_eq!(names[2], ("force_t_s", "forceTS"));
        assert_eq!(names.len(), FIELDS.len());
    }
}
