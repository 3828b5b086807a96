//! The live simulated workcell: a [`World`] stepped in real time on its own
//! thread, at the UR5e's 500 Hz, taking commands and publishing its state.
//! This is the core that `tandem serve` puts a network around.
//!
//! Data flow: commands (one channel, typed and validated) → the control
//! thread → state frames (a latest-value cell, 30 Hz of simulated time) and
//! events and threshold changes (a broadcast) → readers.
//!
//! Real-time rules: the control thread runs at real-time priority and
//! touches nothing that a reader could hold. It polls its command channel
//! (`try_recv`), publishes a frame by swapping a pointer (`arc-swap`:
//! lock-free for readers and writer), and pushes everything else (frame
//! wake-ups, events, threshold changes, command replies) onto a lock-free
//! queue, then rings a doorbell (one byte on a socket pair). A relay task
//! on the tokio runtime wakes on the doorbell and drains the queue into the
//! tokio channels, whose internal mutexes the web tasks also take: were the
//! control thread to take them itself, a preempted web task holding one
//! would stall the robot (priority inversion). The doorbell is a plain
//! syscall, so the frame reaches the web workers in one wake-up.
//!
//! | module | what it is |
//! |---|---|
//! | this one | [`Live`], the handle: commands in, frames, events and replies out |
//! | `plant` | [`Plant`], what the loop steps |
//! | `sim_plant` | [`SimPlant`], the simulated workcell as a plant |
//! | `control_loop` | the control thread: one period every 2 ms, faults held |
//! | `outbox` | what the thread shares with readers, lock-free, and the relay |
//! | `realtime` | priority, deadline waits, wake-up latency, lateness |

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Sender};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use arc_swap::{ArcSwap, ArcSwapOption};
use crossbeam_queue::ArrayQueue;
use tandem_shared::Thresholds;
use tandem_shared::flow::itvt::Event;
use tandem_shared::flow::thresholds::ThresholdsPatch;
use tandem_shared::protocol::trial::{Mark, TrialMark};
use tandem_shared::protocol::{ErrorCode, ProtocolError, StateFrame, ThresholdsMessage};
use tandem_shared::robot::controller::System;
use tandem_shared::robot::streams::SafetyEvent;
use tandem_shared::robot::workcell::Workcell;
use tokio::sync::{broadcast, oneshot};

use crate::record::RecorderHandle;

mod control_loop;
mod outbox;
mod plant;
mod realtime;
mod sim_plant;

use control_loop::ControlLoop;
use outbox::{OUTBOX_CAPACITY, Outlets};
pub use plant::*;
use realtime::raise_to_real_time;
pub use realtime::{LoopTiming, WakeLatency};
pub use sim_plant::*;

/// What the live workcell is built from.
#[derive(Debug, Clone)]
pub struct LiveConfig {
    pub cell: Workcell,
    pub thresholds: Thresholds,
    pub system: System,
    pub seed: u64,
}

/// A command for the control thread. Validated there as well: the thread
/// trusts no caller.
#[derive(Debug, Clone, PartialEq)]
pub enum Command {
    SetThresholds {
        patch: ThresholdsPatch,
        by: String,
    },
    Estop,
    Resume,
    ResetTrial,
    Pause,
    Play,
    /// Advance this many control periods while paused.
    Step(u32),
    /// Step the simulation, paused, as fast as the machine allows, until a
    /// frame shows its human finished the open trial.
    Finish,
    /// Run at this multiple of real time.
    Speed(f64),
    /// Switch the system: only while held, with no trial open.
    SetSystem(System),
    /// Open a trial (`tandem_shared::protocol::trial`); its start records
    /// the study in force (the web tasks keep it) and the system.
    TrialStart {
        by: String,
        study: Option<tandem_shared::protocol::study::Study>,
    },
    /// End the open trial (a checked [`Mark::End`]).
    TrialEnd {
        mark: Mark,
        by: String,
    },
    /// Mark a part left unassembled in the open trial (a region of the cell, checked by the caller).
    MarkFailure {
        part: Option<String>,
        by: String,
    },
    /// Test builds: a fault, to check that it holds the arm.
    #[cfg(feature = "fault-injection")]
    InjectFault(Fault),
}

impl Command {
    /// What an action set, where its type alone does not say.
    pub fn detail(&self) -> Option<String> {
        match self {
            Command::SetSystem(system) => Some(system.as_str().to_owned()),
            _ => None,
        }
    }

    /// The protocol's command type when this is one whose sender is
    /// recorded and announced (who did what): `estop`, `resume`,
    /// `reset_trial`, `sim_control`, `set_system`. Threshold changes and
    /// trial marks carry their sender in what they record.
    pub fn action(&self) -> Option<&'static str> {
        match self {
            Command::Estop => Some("estop"),
            Command::Resume => Some("resume"),
            Command::ResetTrial => Some("reset_trial"),
            Command::Pause | Command::Play | Command::Step(_) | Command::Speed(_) | Command::Finish => {
                Some("sim_control")
            }
            Command::SetSystem(_) => Some("set_system"),
            // These carry their sender in what they record.
            Command::SetThresholds { .. }
            | Command::TrialStart { .. }
            | Command::TrialEnd { .. }
            | Command::MarkFailure { .. } => None,
            #[cfg(feature = "fault-injection")]
            Command::InjectFault(_) => None,
        }
    }
}

/// The faults a test build can inject (`POST /api/faults/{kind}`).
#[cfg(feature = "fault-injection")]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Fault {
    /// The next control step panics.
    ControlPanic,
    /// The ROS 2 node's thread fails.
    NodeFailure,
}

/// What the control thread broadcasts besides state frames.
#[derive(Debug, Clone, PartialEq)]
pub enum Published {
    Event(Event),
    Thresholds(ThresholdsMessage),
    /// From outside the loop (the recorder): never recorded.
    Notice(tandem_shared::protocol::Notice),
    /// A real robot's input stream went stale or came back.
    Safety(SafetyEvent),
    /// From outside the loop (the web tasks, which record it): the study
    /// the session belongs to, as set.
    Study(tandem_shared::protocol::study::StudyMessage),
    /// From outside the loop (the web tasks, which record it): a note.
    Note(tandem_shared::protocol::study::Note),
    /// A trial's start, end or failure mark (recorded from the outbox).
    Trial(TrialMark),
    /// From outside the loop (`tandem serve --study`): where the plan
    /// stands; derived from what is recorded, so never recorded itself.
    StudyProgress(tandem_shared::protocol::study::StudyProgress),
}

/// What a command did, as the control thread saw it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Applied {
    /// It was carried out.
    Done,
    /// An e-stop of a robot the operators had already e-stopped (since the
    /// last resume): carried out again, but nothing changed, so it is not
    /// announced again (a flood of e-stops is not a flood of notices).
    AlreadyStopped,
}

struct Request {
    command: Command,
    reply: oneshot::Sender<Result<Applied, ProtocolError>>,
}

/// How long a caller waits for the control thread to answer a command.
const COMMAND_TIMEOUT: Duration = Duration::from_secs(2);

/// Capacity of the broadcast of events: a reader more than this far behind
/// loses the oldest.
const PUBLISHED_CAPACITY: usize = 4096;

/// Handle to the running control thread.
pub struct Live {
    requests: Sender<Request>,
    outlets: Arc<Outlets>,
    thread: std::sync::Mutex<Option<JoinHandle<()>>>,
}

impl Live {
    /// Starts the control thread on `plant`, and on `runtime` the task that
    /// relays its output (to the clients and the recorder).
    pub fn start(
        plant: Box<dyn Plant>,
        runtime: &tokio::runtime::Handle,
        recorder: Option<RecorderHandle>,
        wake: WakeLatency,
    ) -> anyhow::Result<Live> {
        let (doorbell, bell) = std::os::unix::net::UnixStream::pair()?;
        // The control thread must never block on a full doorbell: a bell
        // already full of rings wakes the relay anyway.
        doorbell.set_nonblocking(true)?;
        bell.set_nonblocking(true)?;
        let (requests, inbox) = mpsc::channel();
        let outlets = Arc::new(Outlets {
            outbox: ArrayQueue::new(OUTBOX_CAPACITY),
            doorbell,
            outbox_lost: AtomicU64::new(0),
            finished: AtomicBool::new(false),
            latest: ArcSwapOption::empty(),
            thresholds: ArcSwap::from_pointee(plant.thresholds()),
            system: ArcSwap::from_pointee(plant.system()),
            published: broadcast::channel(PUBLISHED_CAPACITY).0,
            frames: broadcast::channel(4).0,
            timing: LoopTiming::new(),
            stop: AtomicBool::new(false),
            hold_now: Arc::new(AtomicBool::new(false)),
            fault: ArcSwapOption::empty(),
            paused: AtomicBool::new(false),
            relayed: AtomicBool::new(false),
        });
        let mut control = ControlLoop {
            outlets: outlets.clone(),
            plant,
            trial: 0,
            inbox,
            speed: 1.0,
            paused: false,
            pending_steps: 0,
            finishing: false,
            seq: 0,
            next_frame_t: 0.0,
            wake,
            last_frame_at: Instant::now(),
            held_for_signal: false,
            estopped: false,
            trial_open: false,
            #[cfg(feature = "fault-injection")]
            panic_next_step: false,
            recorder: recorder.clone(),
        };
        let relay = runtime.spawn(outlets.clone().relay(bell, recorder));
        let thread = std::thread::Builder::new().name("tandem-control".into()).spawn(move || {
            raise_to_real_time();
            control.run()
        })?;
        // The relay ends by itself after the control thread's last push.
        drop(relay);
        Ok(Live { requests, outlets, thread: std::sync::Mutex::new(Some(thread)) })
    }

    fn send(&self, command: Command) -> Result<oneshot::Receiver<Result<Applied, ProtocolError>>, ProtocolError> {
        let (reply, answer) = oneshot::channel();
        self.requests.send(Request { command, reply }).map_err(|_| not_running())?;
        Ok(answer)
    }

    /// Sends a command and waits (briefly) for the control thread's answer.
    /// For threads (the tests); async code uses [`Live::command_async`].
    #[cfg(test)]
    pub fn command(&self, command: Command) -> Result<Applied, ProtocolError> {
        let answer = self.send(command)?;
        let start = Instant::now();
        let mut answer = answer;
        loop {
            match answer.try_recv() {
                Ok(result) => return result,
                Err(oneshot::error::TryRecvError::Closed) => return Err(not_running()),
                Err(oneshot::error::TryRecvError::Empty) if start.elapsed() > COMMAND_TIMEOUT => {
                    return Err(not_running());
                }
                Err(oneshot::error::TryRecvError::Empty) => std::thread::sleep(Duration::from_micros(200)),
            }
        }
    }

    /// Sends a command and awaits the control thread's answer.
    pub async fn command_async(&self, command: Command) -> Result<Applied, ProtocolError> {
        let answer = self.send(command)?;
        match tokio::time::timeout(COMMAND_TIMEOUT, answer).await {
            Ok(Ok(result)) => result,
            _ => Err(not_running()),
        }
    }

    /// A flag that holds the robot within a period of being set, without
    /// the async runtime: for the SIGTERM/SIGINT handler.
    pub fn hold_flag(&self) -> Arc<AtomicBool> {
        self.outlets.hold_now.clone()
    }

    /// Why the control loop faulted, once it has (a step panicked): it then
    /// only holds the robot.
    pub fn fault(&self) -> Option<Arc<Failure>> {
        self.outlets.fault.load_full()
    }

    /// After [`Live::stop`]: waits (up to `limit`) until the relay has handed
    /// the control thread's last messages to the clients and the recorder,
    /// so that stopping the recorder then loses none of them.
    pub async fn relayed(&self, limit: Duration) {
        let deadline = tokio::time::Instant::now() + limit;
        while !self.outlets.relayed.load(Ordering::SeqCst) && tokio::time::Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }

    /// Whether the control thread still runs.
    pub fn running(&self) -> bool {
        !self.outlets.finished.load(Ordering::SeqCst)
            && self.thread.lock().ok().is_some_and(|t| t.as_ref().is_some_and(|t| !t.is_finished()))
    }

    /// Whether the simulation is paused (it publishes no frames then).
    pub fn paused(&self) -> bool {
        self.outlets.paused.load(Ordering::Relaxed)
    }

    /// How late the control loop's recent periods started.
    pub fn timing(&self) -> &LoopTiming {
        &self.outlets.timing
    }

    /// Messages the control thread's outbox lost to a stalled relay.
    pub fn outbox_lost(&self) -> u64 {
        self.outlets.outbox_lost.load(Ordering::Relaxed)
    }

    /// The thresholds in force.
    pub fn thresholds(&self) -> Thresholds {
        **self.outlets.thresholds.load()
    }

    /// The system in force.
    pub fn system(&self) -> System {
        **self.outlets.system.load()
    }

    /// The newest state frame.
    pub fn latest(&self) -> Option<Arc<StateFrame>> {
        // Lock-free: readers never hold up the control thread.
        self.outlets.latest.load_full()
    }

    /// [`latest`](Self::latest), for a task that outlives this borrow.
    pub fn latest_reader(&self) -> impl Fn() -> Option<Arc<StateFrame>> + Send + 'static {
        let outlets = self.outlets.clone();
        move || outlets.latest.load_full()
    }

    /// Events and threshold changes from now on.
    /// Tells every client something: for other threads than the control
    /// loop's (the recorder's).
    pub fn notifier(&self) -> impl Fn(tandem_shared::protocol::Notice) + Send + 'static {
        let published = self.outlets.published.clone();
        move |notice| drop(published.send(Published::Notice(notice)))
    }

    /// Tells every client a study or a note (from the web tasks, never the
    /// control loop's): not recorded here, the sender records it.
    pub fn announce(&self, message: Published) {
        let _ = self.outlets.published.send(message);
    }

    pub fn subscribe(&self) -> broadcast::Receiver<Published> {
        self.outlets.published.subscribe()
    }

    /// A wake-up (the frame's `seq`) each time a new frame is published.
    pub fn subscribe_frames(&self) -> broadcast::Receiver<u64> {
        self.outlets.frames.subscribe()
    }

    /// Stops the control thread: the robot is commanded to zero first.
    /// Through a shared reference (open connections may hold the server's
    /// state); safe to repeat.
    pub fn stop(&self) {
        self.outlets.stop.store(true, Ordering::SeqCst);
        let thread = self.thread.lock().ok().and_then(|mut t| t.take());
        if let Some(thread) = thread {
            let _ = thread.join();
        }
    }
}

impl Drop for Live {
    fn drop(&mut self) {
        self.stop();
    }
}

fn not_running() -> ProtocolError {
    ProtocolError::new(ErrorCode::Unavailable, "the control loop is not running")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Where the relay tasks of the tests' live workcells run.
    static RUNTIME: std::sync::LazyLock<tokio::runtime::Runtime> =
        std::sync::LazyLock::new(|| tokio::runtime::Builder::new_multi_thread().enable_all().build().unwrap());

    fn live(speed: f64) -> Live {
        let config = LiveConfig {
            cell: Workcell::default(),
            thresholds: Thresholds::default(),
            system: System::HitItvt,
            seed: 1,
        };
        let plant = Box::new(SimPlant::new(config).unwrap());
        let live = Live::start(plant, RUNTIME.handle(), None, WakeLatency::none()).unwrap();
        live.command(Command::Speed(speed)).unwrap();
        live
    }

    /// Waits (bounded) until a frame satisfies `ok`.
    fn wait_for(live: &Live, what: &str, ok: impl Fn(&StateFrame) -> bool) -> Arc<StateFrame> {
        let start = Instant::now();
        loop {
            if let Some(frame) = live.latest()
                && ok(&frame)
            {
                return frame;
            }
            assert!(start.elapsed() < Duration::from_secs(20), "timed out waiting for {what}");
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    #[test]
    fn frames_flow_with_time_and_the_robot_moves() {
        let live = live(10.0);
        let first = wait_for(&live, "a first frame", |_| true);
        let later = wait_for(&live, "5 s of simulated time", |f| f.t > first.t + 5.0);
        assert!(later.seq > first.seq);
        assert_eq!(later.posteriors.len(), 8, "every IT node but the root");
        assert!(later.truth.is_some());
        assert!(!later.forces.is_empty(), "500 Hz force samples batched into frames");
        live.stop();
    }

    #[test]
    fn estop_zeroes_every_joint_and_resume_restores_motion() {
        let live = live(10.0);
        wait_for(&live, "the robot to move", |f| f.joints.velocity.iter().any(|v| v.abs() > 0.02));
        assert_eq!(live.command(Command::Estop), Ok(Applied::Done));
        let held = wait_for(&live, "an e-stopped frame", |f| f.estopped);
        assert_eq!(held.joints.velocity, [0.0; 6]);
        // A second e-stop is carried out, and says it changed nothing.
        assert_eq!(live.command(Command::Estop), Ok(Applied::AlreadyStopped));
        let later = wait_for(&live, "time to pass", |f| f.t > held.t + 1.0);
        assert_eq!(later.joints.velocity, [0.0; 6], "held while e-stopped");
        assert_eq!(later.joints.position, held.joints.position);
        assert_eq!(live.command(Command::Resume), Ok(Applied::Done));
        wait_for(&live, "motion after resume", |f| !f.estopped && f.joints.velocity.iter().any(|v| v.abs() > 0.0));
        assert_eq!(live.command(Command::Estop), Ok(Applied::Done), "the first after a resume");
        live.stop();
    }

    #[test]
    fn threshold_changes_are_validated_applied_and_published() {
        let live = live(1.0);
        let mut published = live.subscribe();
        let patch = ThresholdsPatch { align_dwell_s: Some(3.0), ..Default::default() };
        live.command(Command::SetThresholds { patch, by: "test".into() }).unwrap();
        let message = loop {
            if let Published::Thresholds(m) = published.blocking_recv().unwrap() {
                break m;
            }
        };
        assert_eq!(message.thresholds.align_dwell_s, 3.0);
        assert_eq!(message.changed_by, "test");
        let bad = ThresholdsPatch { release_force_n: Some(50.0), ..Default::default() };
        let error = live.command(Command::SetThresholds { patch: bad, by: "test".into() }).unwrap_err();
        assert_eq!(error.field.as_deref(), Some("release_force_n"));
        live.stop();
    }

    /// The next trial mark published, skipping everything else.
    fn next_mark(published: &mut broadcast::Receiver<Published>) -> TrialMark {
        loop {
            if let Published::Trial(mark) = published.blocking_recv().unwrap() {
                return mark;
            }
        }
    }

    #[test]
    fn the_system_changes_only_while_held_with_no_trial_open() {
        let live = live(10.0);
        wait_for(&live, "a first frame", |f| f.system == System::HitItvt);
        let running = live.command(Command::SetSystem(System::Cooperation)).unwrap_err();
        assert!(running.message.contains("held"), "{running}");
        assert_eq!(live.system(), System::HitItvt, "nothing changed");
        live.command(Command::Estop).unwrap();
        live.command(Command::TrialStart { by: "test".into(), study: None }).unwrap();
        let open = live.command(Command::SetSystem(System::Cooperation)).unwrap_err();
        assert!(open.message.contains("trial"), "{open}");
        let end = Mark::End { outcome: tandem_shared::protocol::trial::Outcome::Completed, reason: None };
        live.command(Command::TrialEnd { mark: end, by: "test".into() }).unwrap();
        live.command(Command::SetSystem(System::Cooperation)).unwrap();
        assert_eq!(live.system(), System::Cooperation);
        let frame = wait_for(&live, "a frame of the new system", |f| f.system == System::Cooperation);
        assert!(frame.posteriors.is_empty(), "the Cooperation baseline tracks nothing");
        assert!(frame.estopped, "still held: a switch releases nothing");
        live.command(Command::SetSystem(System::HitIt)).unwrap();
        let frame = wait_for(&live, "HIT-IT's frames", |f| f.system == System::HitIt && !f.posteriors.is_empty());
        assert_eq!(frame.tree, tandem_shared::Tree::It);
        live.stop();
    }

    #[test]
    fn a_trial_opens_and_ends_once_and_its_marks_are_published_in_order() {
        let live = live(10.0);
        let mut published = live.subscribe();
        wait_for(&live, "a first frame", |_| true);
        let end = |outcome, reason: Option<&str>| Mark::end(outcome, reason).unwrap();
        use tandem_shared::protocol::trial::Outcome;
        let e = live.command(Command::TrialEnd { mark: end(Outcome::Completed, None), by: "a".into() }).unwrap_err();
        assert!(e.message.contains("no trial is open"), "{e}");
        let e = live.command(Command::MarkFailure { part: None, by: "a".into() }).unwrap_err();
        assert!(e.message.contains("no trial is open"), "{e}");
        live.command(Command::TrialStart { by: "a".into(), study: None }).unwrap();
        let start = next_mark(&mut published);
        assert_eq!(
            (start.mark.clone(), start.t),
            (Mark::Start { system: Some(System::HitItvt), study: None }, 0.0),
            "a simulated trial starts at 0"
        );
        wait_for(&live, "an open trial's frames", |f| f.trial_open);
        assert!(live.command(Command::TrialStart { by: "a".into(), study: None }).is_err(), "one trial at a time");
        assert!(live.command(Command::ResetTrial).is_err(), "a redo is a deviation, never silent");
        live.command(Command::MarkFailure { part: Some("2".into()), by: "b".into() }).unwrap();
        let failure = next_mark(&mut published);
        assert_eq!((failure.mark, failure.by.as_str()), (Mark::Failure { part: Some("2".into()) }, "b"));
        live.command(Command::TrialEnd { mark: end(Outcome::Invalid, Some("sensor off")), by: "a".into() }).unwrap();
        let ended = next_mark(&mut published);
        assert_eq!(ended.mark, end(Outcome::Invalid, Some("sensor off")));
        assert!(ended.t >= failure.t);
        wait_for(&live, "frames without a trial", |f| !f.trial_open);
        live.stop();
    }

    #[test]
    fn an_open_trial_waits_for_its_end_when_the_simulated_human_is_done() {
        let live = live(100.0);
        wait_for(&live, "a first frame", |_| true);
        live.command(Command::TrialStart { by: "a".into(), study: None }).unwrap();
        let done = wait_for(&live, "the human to finish", |f| f.truth.as_ref().is_some_and(|t| t.finished));
        let later = wait_for(&live, "time to pass", |f| f.t > done.t + 3.0);
        assert!(later.trial_open && later.truth.as_ref().unwrap().finished, "no new simulated trial began");
        let end = Mark::end(tandem_shared::protocol::trial::Outcome::Completed, None).unwrap();
        live.command(Command::TrialEnd { mark: end, by: "a".into() }).unwrap();
        wait_for(&live, "the next simulated trial", |f| f.truth.as_ref().is_some_and(|t| !t.finished) && f.t < 1.0);
        live.stop();
    }

    #[test]
    fn finish_runs_the_open_trial_to_its_first_finished_frame_then_holds_time() {
        let live = live(1.0);
        wait_for(&live, "a first frame", |_| true);
        let refused = live.command(Command::Finish).unwrap_err();
        assert!(refused.message.contains("open trial"), "{refused}");
        live.command(Command::TrialStart { by: "a".into(), study: None }).unwrap();
        live.command(Command::Finish).unwrap();
        // At real-time speed a trial takes minutes: within the wait's 20 s,
        // only if finish runs as fast as the machine allows.
        let done = wait_for(&live, "the human to finish", |f| f.truth.as_ref().is_some_and(|t| t.finished));
        assert!(done.t > 20.0 && done.trial_open, "a whole trial ran: {}", done.t);
        std::thread::sleep(Duration::from_millis(200));
        let after = live.latest().unwrap();
        assert_eq!((after.seq, after.t), (done.seq, done.t), "paused at the first finished frame");
        live.stop();
    }

    #[test]
    fn a_study_participant_is_a_person_of_their_own_on_the_simulated_cell() {
        let finished_at = |participant: &str| {
            let live = live(1.0);
            wait_for(&live, "a first frame", |_| true);
            let study = tandem_shared::protocol::study::Study {
                participant: participant.into(),
                condition: "hit-itvt".into(),
                trial: Some(1),
            };
            live.command(Command::TrialStart { by: "a".into(), study: Some(study) }).unwrap();
            live.command(Command::Finish).unwrap();
            let t = wait_for(&live, "the human to finish", |f| f.truth.as_ref().is_some_and(|t| t.finished)).t;
            live.stop();
            t
        };
        let p01 = finished_at("P01");
        assert_eq!(finished_at("P01"), p01, "the same person, the same trial");
        assert_ne!(finished_at("P02"), p01, "another person");
    }

    #[test]
    fn pause_holds_time_and_step_advances_exactly() {
        let live = live(1.0);
        wait_for(&live, "a first frame", |_| true);
        live.command(Command::Pause).unwrap();
        std::thread::sleep(Duration::from_millis(50));
        let paused = live.latest().unwrap();
        std::thread::sleep(Duration::from_millis(200));
        assert_eq!(live.latest().unwrap().seq, paused.seq, "no frames while paused");
        // 1 s of simulated time is 500 periods and 30 frames.
        live.command(Command::Step(500)).unwrap();
        let stepped = wait_for(&live, "the steps", |f| f.seq >= paused.seq + 30);
        assert!((stepped.t - paused.t - 1.0).abs() < 0.05, "{} -> {}", paused.t, stepped.t);
        assert!(live.command(Command::Speed(1000.0)).is_err());
        live.command(Command::Play).unwrap();
        assert!(live.command(Command::Step(1)).is_err(), "step needs a pause");
        live.stop();
    }
}
