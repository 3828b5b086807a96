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

mod files;
mod inspect;
#[cfg(test)]
mod mutation_tests;
mod recorder;
mod writer;

pub use files::*;
pub use inspect::*;
pub use recorder::*;
pub use writer::*;

#[cfg(test)]
mod tests {
    use std::path::Path;
    use std::time::{Duration, Instant};

    use tandem_shared::flow::itvt::Event;
    use tandem_shared::robot::workcell::Workcell;

    use super::*;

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
        let said = heard.recv_timeout(Duration::from_secs(5)).expect("the clients are told");
        assert_eq!(said, why);
        for _ in 0..2 * QUEUE {
            handle.record(Record::Event(event.clone()));
        }
        assert!(recorder.status().lost > 0, "a stopped recorder loses, it does not block");
        recorder.stop();
    }
}
