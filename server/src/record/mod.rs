//! Session recording: every input and output of the live loop into one MCAP
//! file per run, on its own thread behind a bounded queue.
//!
//! Data flow: the relay task (never the control thread) → `try_send` on a
//! bounded queue → the recorder thread → MCAP (chunked, indexed, JSON
//! messages with JSON Schemas, so the file opens in Foxglove).
//!
//! Rules:
//! - The recorder never slows the loops: a full queue loses the message
//!   (counted in `lost`), a failed disk stops the recording (logged, and the
//!   reason kept for `/api/health`), and the robot works on.
//! - A chunk is closed, flushed and fsynced at least every second, so a
//!   process killed mid-run, or a power loss, loses at most the last
//!   second: [`repair`] recovers the rest. The fsync is on the recorder's
//!   thread, never on a real-time one.
//! - No file is ever overwritten ([`create_new`], [`write_into_place`]).
//! - Log times are Unix epoch nanoseconds: the session's start plus the
//!   system's sample times on a session clock that keeps counting across
//!   simulated trials (a trial's own time restarts at 0; `t` inside each
//!   message is the trial's). The config message is logged at the session
//!   clock's zero, so it is the earliest ([`topics::session_ns`] reads it
//!   back; sessions from before counted from 0 and read the same way).

mod clock;
mod files;
mod inspect;
pub mod live;
mod recorder;
mod study;
mod writer;

pub use files::*;
pub use inspect::*;
pub use recorder::*;
pub use study::*;
pub use writer::*;

use std::sync::Arc;

use tandem_shared::flow::calls::FlowInput;
use tandem_shared::flow::itvt::Event;
use tandem_shared::protocol::study::{Note, StudyMessage};
use tandem_shared::protocol::trial::TrialMark;
use tandem_shared::protocol::{StateFrame, ThresholdsMessage};
use tandem_shared::robot::streams::SafetyEvent;
pub use tandem_shared::session::index::Action;

/// What the recorder is given.
#[derive(Debug, Clone)]
pub enum Record {
    Frame(Arc<StateFrame>),
    Event(Event),
    Thresholds(ThresholdsMessage),
    /// The calls into the decision flow, in order (see `tandem_shared::session::replay`).
    FlowInputs(Vec<FlowInput>),
    /// A real robot's input stream went stale or came back.
    Safety(SafetyEvent),
    /// A command a client sent, and who sent it.
    Action(Action),
    /// The study the session belongs to, as an operator set it.
    Study(StudyMessage),
    /// A researcher's note.
    Note(Note),
    /// A trial's start, end or failure mark.
    Trial(TrialMark),
}

/// The protocol's example frame at trial time `t`, without detections or
/// force samples: what the record tests write.
#[cfg(test)]
fn example_frame(t: f64) -> Arc<StateFrame> {
    let message = serde_json::from_str(include_str!("../../../docs/protocol/state.json"));
    let Ok(tandem_shared::protocol::ServerMessage::State(frame)) = message else { panic!("{message:?}") };
    Arc::new(StateFrame { t, detections: Vec::new(), forces: Vec::new(), ..*frame })
}

/// A complete session at `path` of `frames` example frames at 30 Hz.
#[cfg(test)]
fn write_example_session(path: &std::path::Path, frames: usize) {
    let (file, path) = create_new(path, OnCollision::Refuse).unwrap();
    let mut session = SessionWriter::new(file, &path, 1_800_000_000_000_000_000).unwrap();
    let config = session_config(&tandem_shared::robot::workcell::Workcell::default(), Default::default()).unwrap();
    session.write_config(&config).unwrap();
    for i in 0..frames {
        session.write(&Record::Frame(example_frame(i as f64 / 30.0))).unwrap();
    }
    session.finish().unwrap();
}

#[cfg(test)]
mod tests {
    use std::path::Path;
    use std::time::{Duration, Instant};

    use tandem_shared::flow::itvt::Event;
    use tandem_shared::robot::workcell::Workcell;

    use super::*;

    /// Parts of a second: the roll-over tests' sessions.
    const EVERY_SECOND: Parts = Parts { every_s: Some(1.0), after_trial: false };

    #[test]
    fn a_full_disk_stops_the_recording_and_says_why_without_blocking_anyone() {
        // /dev/full accepts the file's creation and fails every write with
        // ENOSPC, as a full disk does.
        let full = std::fs::OpenOptions::new().write(true).open("/dev/full").unwrap();
        let recorder = Recorder::start_into(
            full,
            Path::new("/dev/full"),
            0,
            &session_config(&Workcell::default(), Default::default()).unwrap(),
            Parts::default(),
        )
        .unwrap();
        let (told, heard) = std::sync::mpsc::channel();
        recorder.on_stop(move |why| told.send(why).unwrap());
        let handle = recorder.handle();
        let event = Event { t: 0.5, kind: tandem_shared::flow::itvt::EventKind::CooperationDetected };
        let started = Instant::now();
        while recorder.status().stopped.is_none() {
            // The sender never blocks, whatever the disk does.
            for _ in 0..100 {
                handle.record(Record::Event(event.clone()));
            }
            assert!(started.elapsed() < Duration::from_secs(10), "the failure was never noticed");
            std::thread::sleep(Duration::from_millis(10));
        }
        let why = recorder.status().stopped.unwrap();
        assert!(why.contains("No space left on device"), "{why}");
        // Clients are told the session's id; the host's path is the log's.
        assert!(why.contains("session full") && !why.contains("/dev/"), "{why}");
        let said = heard.recv_timeout(Duration::from_secs(5)).expect("the clients are told");
        assert_eq!(said, why);
        for _ in 0..2 * QUEUE {
            handle.record(Record::Event(event.clone()));
        }
        assert!(recorder.status().lost > 0, "a stopped recorder loses, it does not block");
        recorder.stop();
    }

    #[test]
    fn a_next_part_that_cannot_be_created_stops_the_recording_with_the_last_part_whole() {
        let dir = tempfile::tempdir().unwrap();
        let first = dir.path().join("session-1.mcap");
        // Every name the next part could take is taken (by a folder).
        std::fs::create_dir(dir.path().join("session-1-part2.mcap")).unwrap();
        for n in 2..1000 {
            std::fs::create_dir(dir.path().join(format!("session-1-part2-{n}.mcap"))).unwrap();
        }
        let (file, path) = create_new(&first, OnCollision::Refuse).unwrap();
        let config = session_config(&Workcell::default(), Default::default()).unwrap();
        let recorder = Recorder::start_into(file, &path, 1_800_000_000_000, &config, EVERY_SECOND).unwrap();
        let (told, heard) = std::sync::mpsc::channel();
        recorder.on_stop(move |why| told.send(why).unwrap());
        let handle = recorder.handle();
        for k in 0..60 {
            handle.record(Record::Frame(example_frame(f64::from(k) / 30.0)));
        }
        let why = heard.recv_timeout(Duration::from_secs(10)).expect("the clients are told");
        assert!(
            why.contains("cannot go on in the next part of session session-1") && why.contains("998 suffixed names"),
            "{why}"
        );
        let folder = dir.path().display().to_string();
        assert!(
            !why.contains(&folder) && why.contains("session-1-part2.mcap"),
            "no host path, the file by its name: {why}"
        );
        handle.record(Record::Frame(example_frame(2.0)));
        recorder.stop();
        // The file it ended is complete: a session in one file.
        let info = inspect(&path).unwrap();
        assert!(info.complete && info.part.is_none(), "{info:?}");
        assert!((info.counts["/tandem/state"] as f64 - 31.0).abs() <= 1.0, "to the frame at 1 s: {:?}", info.counts);
    }

    /// With `Parts::after_trial` (`serve --study`), a trial's end finishes
    /// the part at the next frame: the trial is then in a whole file, its
    /// end mark in it, and the count of finished parts moves on.
    #[test]
    fn a_trial_end_finishes_the_part_at_the_next_frame() {
        use tandem_shared::protocol::trial::{Mark, Outcome, TrialMark};
        let dir = tempfile::tempdir().unwrap();
        let (file, path) = create_new(&dir.path().join("session-1.mcap"), OnCollision::Refuse).unwrap();
        let config = session_config(&Workcell::default(), Default::default()).unwrap();
        let parts = Parts { every_s: None, after_trial: true };
        let recorder = Recorder::start_into(file, &path, 1_800_000_000_000, &config, parts).unwrap();
        let mut finished = recorder.parts_finished();
        let handle = recorder.handle();
        let mark = |t: f64, mark: Mark| Record::Trial(TrialMark { t, mark, by: "operator@test".into() });
        handle.record(mark(0.0, Mark::Start { system: None, study: None }));
        for k in 0..30 {
            handle.record(Record::Frame(example_frame(f64::from(k) / 30.0)));
        }
        handle.record(mark(1.0, Mark::End { outcome: Outcome::Completed, reason: None }));
        assert_eq!(*finished.borrow_and_update(), 0, "nothing finished before the next frame");
        handle.record(Record::Frame(example_frame(1.0)));
        let deadline = std::time::Instant::now() + Duration::from_secs(10);
        while *finished.borrow() == 0 {
            assert!(std::time::Instant::now() < deadline, "the part was not finished");
            std::thread::sleep(Duration::from_millis(5));
        }
        let info = inspect(&path).unwrap();
        assert!(info.complete, "the first part is a whole file: {info:?}");
        assert_eq!(info.counts["/tandem/trials"], 2, "its start and end marks: {:?}", info.counts);
        assert_eq!(info.counts["/tandem/state"], 31, "to the frame after the end: {:?}", info.counts);
        let next = recorder.status().file.unwrap();
        assert_ne!(next, path, "the session went on in its next part");
        // Frames without a trial's end roll nothing over.
        for k in 31..120 {
            handle.record(Record::Frame(example_frame(f64::from(k) / 30.0)));
        }
        recorder.stop();
        assert_eq!(*finished.borrow(), 1);
        assert_eq!(crate::record::session_files(dir.path()).unwrap().len(), 2);
    }

    /// The file being recorded has a view from its first moment, the first
    /// part and every later one: a reader is never served a part's raw,
    /// unflushed bytes, and the view it gets holds the config.
    #[test]
    fn every_part_has_a_view_from_its_first_moment() {
        let dir = tempfile::tempdir().unwrap();
        let (file, path) = create_new(&dir.path().join("session-1.mcap"), OnCollision::Refuse).unwrap();
        let config = session_config(&Workcell::default(), Default::default()).unwrap();
        let recorder = Recorder::start_into(file, &path, 1_800_000_000_000, &config, EVERY_SECOND).unwrap();
        let opened = recorder.status();
        let view = opened.views.latest().expect("a view before any frame");
        assert!(view.size() > 0, "with the config in it");
        let handle = recorder.handle();
        let mut seen = vec![path.clone()];
        let deadline = std::time::Instant::now() + Duration::from_secs(20);
        let mut k = 0;
        while seen.len() < 3 {
            assert!(std::time::Instant::now() < deadline, "no two roll-overs: {seen:?}");
            handle.record(Record::Frame(example_frame(f64::from(k) / 30.0)));
            k += 1;
            let status = recorder.status();
            let Some(file) = status.file.clone() else { continue };
            assert!(status.views.latest().is_some(), "{} has no view", file.display());
            if seen.last() != Some(&file) {
                seen.push(file);
            }
            std::thread::sleep(Duration::from_millis(2));
        }
        recorder.stop();
    }

    /// The index of `path` as written, and as gathered again from its
    /// messages (what a repair writes).
    fn index_written_and_gathered(
        path: &Path,
    ) -> (tandem_shared::session::index::SessionIndex, tandem_shared::session::index::SessionIndex) {
        let mut file = std::fs::File::open(path).unwrap();
        let size = file.metadata().unwrap().len();
        let summary = inspect::read_summary(&mut file, size).unwrap().unwrap();
        let written =
            inspect::read_metadata(&mut file, &summary, tandem_shared::session::index::INDEX_METADATA).unwrap();
        let written = serde_json::from_str(&written.metadata["index"]).unwrap();
        let mut flow = tandem_shared::session::replay::RecordedFlow::default();
        for m in FileMessages::open(path).unwrap() {
            flow.add(&m.channel, m.log_time, &m.data).unwrap();
        }
        (written, flow.index())
    }

    #[test]
    fn a_study_holds_for_every_later_part_and_a_note_keeps_its_moment_in_the_index_and_its_repair() {
        use tandem_shared::protocol::study::{Note, Study, StudyMessage};
        let dir = tempfile::tempdir().unwrap();
        let (file, path) = create_new(&dir.path().join("session-1.mcap"), OnCollision::Refuse).unwrap();
        let config = session_config(&Workcell::default(), Default::default()).unwrap();
        let recorder = Recorder::start_into(file, &path, 1_800_000_000_000, &config, EVERY_SECOND).unwrap();
        let handle = recorder.handle();
        let study = Study { participant: "P07".into(), condition: "hit_itvt".into(), trial: Some(3) };
        for k in 0..75 {
            let t = f64::from(k) / 30.0;
            handle.record(Record::Frame(example_frame(t)));
            if k == 10 {
                handle.record(Record::Study(StudyMessage { study: study.clone(), changed_by: "op".into(), t }));
            }
            if k == 50 {
                // About a moment a second back, in the part before.
                handle.record(Record::Note(Note { t: t - 1.0, text: "part dropped".into(), by: "op".into() }));
            }
        }
        // Parts roll over as the recorder writes (not while it closes).
        let started = Instant::now();
        while recorder.status().part.is_none_or(|p| p.number < 3) {
            assert!(started.elapsed() < Duration::from_secs(10), "never rolled over twice: {:?}", recorder.status());
            std::thread::sleep(Duration::from_millis(10));
        }
        recorder.stop();
        let mut parts: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().path()).collect();
        parts.sort_by_key(|p| inspect(p).unwrap().part.map_or(0, |p| p.number));
        assert_eq!(parts.len(), 3, "2.5 s in parts of 1 s: {parts:?}");
        for part in &parts {
            assert_eq!(inspect(part).unwrap().study.as_ref(), Some(&study), "{}", part.display());
        }
        // The note was made in part 2 about a moment of part 1: logged and
        // indexed at the part's start (nothing in a part is before it).
        let (written, gathered) = index_written_and_gathered(&parts[1]);
        assert_eq!(written.notes.len(), 1, "{written:?}");
        let part_from_s = written.part.as_ref().unwrap().from_s;
        assert!((written.notes[0].session_s - part_from_s.max(50.0 / 30.0 - 1.0)).abs() < 1e-9, "{:?}", written.notes);
        assert_eq!(gathered.notes.iter().map(|n| &n.note.text).collect::<Vec<_>>(), ["part dropped"]);
        assert!((gathered.notes[0].session_s - written.notes[0].session_s).abs() < 1e-6);
        let (written, gathered) = index_written_and_gathered(&parts[0]);
        assert_eq!((written.study.as_ref(), gathered.study.as_ref()), (Some(&study), Some(&study)));
    }
}

/// Chunks compressed by mcap's own encoders (the C zstd and lz4 libraries)
/// read back through the shared pure-Rust decoders, the browser's too.
#[cfg(test)]
mod codec_tests {
    use tandem_shared::session::file::{
        FileError, chunk_messages, chunks_in_window, decompress, messages_in, summary_from, summary_start,
    };

    /// A file of 3,000 JSON messages on two channels, 16 KiB chunks.
    fn file(compression: Option<mcap::Compression>) -> Vec<u8> {
        let mut out = std::io::Cursor::new(Vec::new());
        let options = mcap::WriteOptions::new().compression(compression).chunk_size(Some(16 << 10));
        let mut writer = options.create(&mut out).unwrap();
        let schema = writer.add_schema("Sample", "jsonschema", br#"{"type":"object"}"#).unwrap();
        let a = writer.add_channel(schema, "/a", "json", &Default::default()).unwrap();
        let b = writer.add_channel(schema, "/b", "json", &Default::default()).unwrap();
        for k in 0..3000u32 {
            let log_time = 1_800_000_000_000_000_000 + u64::from(k) * 1_000_000;
            let header = mcap::records::MessageHeader {
                channel_id: if k % 3 == 0 { b } else { a },
                sequence: k,
                log_time,
                publish_time: log_time,
            };
            let data = format!(r#"{{"k":{k},"x":{:.6}}}"#, f64::from(k).sin());
            writer.write_to_known_channel(&header, data.as_bytes()).unwrap();
        }
        writer.finish().unwrap();
        drop(writer);
        out.into_inner()
    }

    fn summary(bytes: &[u8]) -> mcap::Summary {
        let size = bytes.len() as u64;
        let start = summary_start(&bytes[bytes.len() - 37..], size).unwrap().unwrap();
        summary_from(&bytes[start as usize..], start, size).unwrap().unwrap()
    }

    type Read = Vec<(String, u64, Vec<u8>)>;

    /// Every message through the linear reader and through the chunks of
    /// the window `[from, to)` (log times).
    fn read(bytes: &[u8], from: u64, to: u64) -> (Read, Read) {
        let (linear, damage) = messages_in(bytes);
        assert!(damage.is_none(), "{damage:?}");
        let linear = linear.into_iter().map(|m| (m.channel.topic.clone(), m.log_time, m.data.into_owned())).collect();
        let summary = summary(bytes);
        let mut indexed = Vec::new();
        for chunk in chunks_in_window(&summary, from, to) {
            let range = chunk.chunk_start_offset as usize..(chunk.chunk_start_offset + chunk.chunk_length) as usize;
            for m in chunk_messages(&summary, chunk, &bytes[range]).unwrap() {
                if (from..to).contains(&m.log_time) {
                    indexed.push((m.channel.topic.clone(), m.log_time, m.data.into_owned()));
                }
            }
        }
        (linear, indexed)
    }

    #[test]
    fn zstd_and_lz4_chunks_read_the_same_as_uncompressed_ones_by_either_reader() {
        let plain = file(None);
        let (expected, expected_indexed) = read(&plain, 0, u64::MAX);
        assert_eq!(expected.len(), 3000);
        assert_eq!(expected_indexed, expected);
        for (compression, name) in [(mcap::Compression::Zstd, "zstd"), (mcap::Compression::Lz4, "lz4")] {
            let bytes = file(Some(compression));
            let chunks = summary(&bytes).chunk_indexes;
            assert!(chunks.len() > 4 && chunks.iter().all(|c| c.compression == name), "{name}: {chunks:?}");
            assert!(bytes.len() * 4 < plain.len() * 3, "{name}: {} bytes against {}", bytes.len(), plain.len());
            let (linear, indexed) = read(&bytes, 0, u64::MAX);
            assert_eq!(linear, expected, "{name}, front to back");
            assert_eq!(indexed, expected, "{name}, by the summary");
            // A window reads only the chunks it overlaps, and gives the
            // same messages as a filter over everything.
            let (from, to) = (1_800_000_001_000_000_000, 1_800_000_001_500_000_000);
            let (_, window) = read(&bytes, from, to);
            let filtered: Read = expected.iter().filter(|m| (from..to).contains(&m.1)).cloned().collect();
            assert_eq!(window, filtered, "{name}: the window's messages");
            let summary = summary(&bytes);
            assert!(chunks_in_window(&summary, from, to).len() * 3 < chunks.len(), "{name}: too many chunks read");
        }
    }

    #[test]
    fn a_compressed_chunk_that_holds_more_than_it_says_is_an_error_not_an_allocation() {
        let records = vec![b'x'; 1 << 20];
        let packed = zstd_frame(&records);
        // Unpacked into at most the stated size plus one: the caller sees
        // the mismatch, and nothing is allocated for the rest.
        let out = decompress("zstd", &packed, 1000).unwrap();
        assert_eq!(out.len(), 1001);
        assert_eq!(decompress("zstd", &packed, records.len()).unwrap(), records);
        assert!(decompress("brotli", &packed, 10).unwrap_err().contains("unknown compression 'brotli'"));
        assert!(decompress("zstd", &packed[..packed.len() / 2], records.len()).is_err(), "a frame cut short");
        assert!(decompress("lz4", &packed, records.len()).is_err(), "zstd bytes are not an lz4 frame");

        // In a file: the chunk's stated size is less than its records.
        let mut bytes = file(Some(mcap::Compression::Zstd));
        let chunk = summary(&bytes).chunk_indexes[0].clone();
        // A chunk record: opcode, length (8), message_start_time (8),
        // message_end_time (8), uncompressed_size (8), ...
        let at = chunk.chunk_start_offset as usize + 1 + 8 + 16;
        bytes[at..at + 8].copy_from_slice(&100u64.to_le_bytes());
        let range = chunk.chunk_start_offset as usize..(chunk.chunk_start_offset + chunk.chunk_length) as usize;
        let summary = summary(&bytes);
        // By the summary: the chunk is not the one its index describes.
        let error = chunk_messages(&summary, &chunk, &bytes[range]).unwrap_err();
        assert!(matches!(error, FileError::Chunk { offset, .. } if offset == chunk.chunk_start_offset), "{error}");
        let index = format!(
            "its index says zstd, {} bytes stored, {} unpacked;",
            chunk.compressed_size, chunk.uncompressed_size
        );
        let found = format!("the chunk says zstd, {} bytes stored, 100 unpacked", chunk.compressed_size);
        assert!(error.to_string().contains(&index) && error.to_string().contains(&found), "{error}");
        // Front to back, without the index: unpacked up to the stated size
        // plus one byte, and refused.
        let (read, damage) = messages_in(&bytes);
        assert!(read.is_empty(), "the first chunk is the damaged one");
        let damage = damage.expect("the linear reader finds it too").to_string();
        assert!(damage.contains(&format!("the chunk at byte {}", chunk.chunk_start_offset)), "{damage}");
        assert!(damage.contains("101 bytes of records where the header says 100"), "{damage}");
    }

    fn zstd_frame(bytes: &[u8]) -> Vec<u8> {
        zstd::bulk::compress(bytes, 3).unwrap()
    }
}
