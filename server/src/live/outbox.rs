//! What the control thread shares with its readers ([`Outlets`]): the
//! lock-free outbox the relay drains, the doorbell that wakes it, the
//! newest frame and thresholds (pointer swaps), and the flags a reader may
//! read or set. The control thread never blocks on any of it.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use arc_swap::{ArcSwap, ArcSwapOption};
use crossbeam_queue::ArrayQueue;
use tandem_shared::Thresholds;
use tandem_shared::flow::calls::FlowInput;
use tandem_shared::protocol::{ProtocolError, StateFrame};
use tandem_shared::robot::controller::System;
use tokio::sync::{broadcast, oneshot};

use super::{Applied, Failure, LoopTiming, Published};
use crate::record::{Record, RecorderHandle};

/// What the control thread hands to the relay thread.
pub(super) enum Outgoing {
    /// A new frame, also in `latest`.
    Frame(Arc<StateFrame>),
    Published(Published),
    /// The world's calls into the decision flow since the last batch, for
    /// the recorder (what-if replay re-runs them).
    FlowInputs(Vec<FlowInput>),
    Reply(oneshot::Sender<Result<Applied, ProtocolError>>, Result<Applied, ProtocolError>),
}

/// Room in the control thread's outbox: seconds of traffic, so only a relay
/// stalled for that long loses (the oldest) messages.
pub(super) const OUTBOX_CAPACITY: usize = 8192;

/// What the control thread shares with its readers. The thread writes;
/// readers only load, subscribe and (for `stop`) set the flag.
pub(super) struct Outlets {
    /// The control thread's lock-free outbox, drained by the relay thread.
    pub(super) outbox: ArrayQueue<Outgoing>,
    /// Rung after each push: wakes the relay task.
    pub(super) doorbell: std::os::unix::net::UnixStream,
    /// Messages lost because the relay fell more than the outbox behind.
    pub(super) outbox_lost: AtomicU64,
    /// Set by the control thread after its last push.
    pub(super) finished: AtomicBool,
    pub(super) latest: ArcSwapOption<StateFrame>,
    pub(super) thresholds: ArcSwap<Thresholds>,
    /// The system in force, stored by the loop when it changes.
    pub(super) system: ArcSwap<System>,
    pub(super) published: broadcast::Sender<Published>,
    /// The sequence number of each new frame: a wake-up for readers, who
    /// then load the newest frame. A reader that lags just skips frames.
    pub(super) frames: broadcast::Sender<u64>,
    pub(super) timing: LoopTiming,
    pub(super) stop: AtomicBool,
    /// Set by the SIGTERM/SIGINT handler: hold the robot in the next period.
    pub(super) hold_now: Arc<AtomicBool>,
    /// Why the control loop faulted (a panic in a step), once it has.
    pub(super) fault: ArcSwapOption<Failure>,
    /// Whether the simulation is paused (no frames then, by design).
    pub(super) paused: AtomicBool,
    /// Set when the relay has handed on the control thread's last message.
    pub(super) relayed: AtomicBool,
}

impl Outlets {
    /// From the control thread: lock-free, never blocks. A full outbox
    /// loses its oldest message rather than wait.
    pub(super) fn emit(&self, message: Outgoing) {
        if self.outbox.force_push(message).is_some() {
            self.outbox_lost.fetch_add(1, Ordering::Relaxed);
        }
        self.ring();
    }

    pub(super) fn ring(&self) {
        use std::io::Write;
        // WouldBlock means the bell is already full of rings: enough.
        let _ = (&self.doorbell).write(&[1]);
    }

    /// The relay task: outbox → tokio channels, until the control thread
    /// has finished and the outbox is empty.
    /// Everything also goes to the session recorder, if there is one.
    pub(super) async fn relay(self: Arc<Self>, bell: std::os::unix::net::UnixStream, recorder: Option<RecorderHandle>) {
        /// Says the relay is done however it returns.
        struct Done<'a>(&'a AtomicBool);
        impl Drop for Done<'_> {
            fn drop(&mut self) {
                self.0.store(true, Ordering::SeqCst);
            }
        }
        let _done = Done(&self.relayed);
        let Ok(bell) = tokio::net::UnixStream::from_std(bell) else {
            tracing::error!("the relay cannot watch its doorbell: no state reaches the clients");
            return;
        };
        let mut rings = [0u8; 256];
        loop {
            while let Some(message) = self.outbox.pop() {
                match message {
                    Outgoing::Frame(frame) => {
                        let _ = self.frames.send(frame.seq);
                        if let Some(recorder) = &recorder {
                            recorder.record(Record::Frame(frame));
                        }
                    }
                    Outgoing::Published(message) => {
                        let record = match &message {
                            Published::Event(e) => Some(Record::Event(e.clone())),
                            Published::Thresholds(t) => Some(Record::Thresholds(t.clone())),
                            Published::Safety(e) => Some(Record::Safety(e.clone())),
                            Published::Trial(m) => Some(Record::Trial(m.clone())),
                            Published::Notice(_)
                            | Published::Study(_)
                            | Published::Note(_)
                            | Published::StudyProgress(_) => None,
                        };
                        if let (Some(recorder), Some(record)) = (&recorder, record) {
                            recorder.record(record);
                        }
                        let _ = self.published.send(message);
                    }
                    Outgoing::FlowInputs(inputs) => {
                        if let Some(recorder) = &recorder {
                            recorder.record(Record::FlowInputs(inputs));
                        }
                    }
                    Outgoing::Reply(to, answer) => {
                        let _ = to.send(answer);
                    }
                }
            }
            if self.finished.load(Ordering::SeqCst) && self.outbox.is_empty() {
                return;
            }
            // Rung after every push, so nothing pushed is left waiting.
            if bell.readable().await.is_err() {
                return;
            }
            let _ = bell.try_read(&mut rings);
        }
    }
}
