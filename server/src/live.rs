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

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{self, Receiver, Sender, TryRecvError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use arc_swap::ArcSwap;
use arc_swap::ArcSwapOption;
use crossbeam_queue::ArrayQueue;
use tandem_shared::Thresholds;
use tandem_shared::flow::calls::FlowInput;
use tandem_shared::flow::cell::names;
use tandem_shared::flow::itvt::Event;
use tandem_shared::flow::thresholds::ThresholdsPatch;
use tandem_shared::protocol::{
    DetectionReport, ErrorCode, ForceSample, PlantFrame, ProtocolError, SPEED_RANGE, StateFrame, ThresholdsMessage,
    Truth,
};
use tandem_shared::robot::controller::System;
use tandem_shared::robot::core::{CONTROL_PERIOD_S, TRACKING_PERIOD_S};
use tandem_shared::robot::real_cell::{SafetyEvent, Stream};
use tandem_shared::robot::workcell::Workcell;
use tandem_shared::sim::human::Intent;
use tandem_shared::sim::trial::TrialSpec;
use tandem_shared::sim::world::World;
use tokio::sync::{broadcast, oneshot};

use crate::record::{Record, RecorderHandle};
use crate::rtlog::{self, Level};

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
    /// Run at this multiple of real time.
    Speed(f64),
    /// Test builds: a fault, to check that it holds the arm.
    #[cfg(feature = "fault-injection")]
    InjectFault(Fault),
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
}

struct Request {
    command: Command,
    reply: oneshot::Sender<Result<(), ProtocolError>>,
}

/// How long a caller waits for the control thread to answer a command.
const COMMAND_TIMEOUT: Duration = Duration::from_secs(2);

/// Capacity of the broadcast of events: a reader more than this far behind
/// loses the oldest.
const PUBLISHED_CAPACITY: usize = 4096;

/// How many control periods of lateness the loop remembers (8 s at 500 Hz).
const TIMING_RING: usize = 4096;

/// The control loop's lateness, period by period: how long after its
/// deadline each period started (µs). Lock-free: the loop writes, any
/// reader copies.
pub struct LoopTiming {
    lateness_us: Vec<AtomicU32>,
    next: AtomicUsize,
}

impl Default for LoopTiming {
    fn default() -> Self {
        Self::new()
    }
}

impl LoopTiming {
    pub fn new() -> Self {
        LoopTiming { lateness_us: (0..TIMING_RING).map(|_| AtomicU32::new(0)).collect(), next: AtomicUsize::new(0) }
    }

    pub fn record(&self, lateness: Duration) {
        let i = self.next.fetch_add(1, Ordering::Relaxed) % TIMING_RING;
        self.lateness_us[i].store(lateness.as_micros().min(u32::MAX as u128) as u32, Ordering::Relaxed);
    }

    /// The median, 99th percentile and largest of the recent samples (µs),
    /// and how many there are.
    pub fn summary(&self) -> TimingSummary {
        let mut recent = self.recent_us();
        recent.sort_unstable();
        let percentile = |p: f64| recent.get(((recent.len() as f64 - 1.0) * p).round() as usize).copied();
        TimingSummary { count: recent.len(), p50: percentile(0.5), p99: percentile(0.99), max: recent.last().copied() }
    }

    /// The last (up to) `TIMING_RING` latenesses, oldest first (µs).
    pub fn recent_us(&self) -> Vec<u32> {
        let n = self.next.load(Ordering::Relaxed);
        let count = n.min(TIMING_RING);
        (n - count..n).map(|i| self.lateness_us[i % TIMING_RING].load(Ordering::Relaxed)).collect()
    }
}

/// [`LoopTiming::summary`]: `None`s while there are no samples.
#[derive(Debug, Clone, Copy)]
pub struct TimingSummary {
    pub count: usize,
    pub p50: Option<u32>,
    pub p99: Option<u32>,
    pub max: Option<u32>,
}

/// What the control thread hands to the relay thread.
enum Outgoing {
    /// A new frame, also in `latest`.
    Frame(Arc<StateFrame>),
    Published(Published),
    /// The world's calls into the decision flow since the last batch, for
    /// the recorder (what-if replay re-runs them).
    FlowInputs(Vec<FlowInput>),
    Reply(oneshot::Sender<Result<(), ProtocolError>>, Result<(), ProtocolError>),
}

/// Room in the control thread's outbox: seconds of traffic, so only a relay
/// stalled for that long loses (the oldest) messages.
const OUTBOX_CAPACITY: usize = 8192;

/// What the control thread shares with its readers. The thread writes;
/// readers only load, subscribe and (for `stop`) set the flag.
struct Outlets {
    /// The control thread's lock-free outbox, drained by the relay thread.
    outbox: ArrayQueue<Outgoing>,
    /// Rung after each push: wakes the relay task.
    doorbell: std::os::unix::net::UnixStream,
    /// Messages lost because the relay fell more than the outbox behind.
    outbox_lost: AtomicU64,
    /// Set by the control thread after its last push.
    finished: AtomicBool,
    latest: ArcSwapOption<StateFrame>,
    thresholds: ArcSwap<Thresholds>,
    published: broadcast::Sender<Published>,
    /// The sequence number of each new frame: a wake-up for readers, who
    /// then load the newest frame. A reader that lags just skips frames.
    frames: broadcast::Sender<u64>,
    timing: LoopTiming,
    stop: AtomicBool,
    /// Set by the SIGTERM/SIGINT handler: hold the robot in the next period.
    hold_now: Arc<AtomicBool>,
    /// Why the control loop faulted (a panic in a step), once it has.
    fault: ArcSwapOption<String>,
    /// Whether the simulation is paused (no frames then, by design).
    paused: AtomicBool,
    /// Set when the relay has handed on the control thread's last message.
    relayed: AtomicBool,
}

impl Outlets {
    /// From the control thread: lock-free, never blocks. A full outbox
    /// loses its oldest message rather than wait.
    fn emit(&self, message: Outgoing) {
        if self.outbox.force_push(message).is_some() {
            self.outbox_lost.fetch_add(1, Ordering::Relaxed);
        }
        self.ring();
    }

    fn ring(&self) {
        use std::io::Write;
        // WouldBlock means the bell is already full of rings: enough.
        let _ = (&self.doorbell).write(&[1]);
    }

    /// The relay task: outbox → tokio channels, until the control thread
    /// has finished and the outbox is empty.
    /// Everything also goes to the session recorder, if there is one.
    async fn relay(self: Arc<Self>, bell: std::os::unix::net::UnixStream, recorder: Option<RecorderHandle>) {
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
                            Published::Notice(_) => None,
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
            seq: 0,
            next_frame_t: 0.0,
            wake,
            last_frame_at: Instant::now(),
            held_for_signal: false,
            #[cfg(feature = "fault-injection")]
            panic_next_step: false,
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

    fn send(&self, command: Command) -> Result<oneshot::Receiver<Result<(), ProtocolError>>, ProtocolError> {
        let (reply, answer) = oneshot::channel();
        self.requests.send(Request { command, reply }).map_err(|_| not_running())?;
        Ok(answer)
    }

    /// Sends a command and waits (briefly) for the control thread's answer.
    /// For threads (the tests); async code uses [`Live::command_async`].
    #[cfg(test)]
    pub fn command(&self, command: Command) -> Result<(), ProtocolError> {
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
    pub async fn command_async(&self, command: Command) -> Result<(), ProtocolError> {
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
    pub fn fault(&self) -> Option<Arc<String>> {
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

    /// The newest state frame.
    pub fn latest(&self) -> Option<Arc<StateFrame>> {
        // Lock-free: readers never hold up the control thread.
        self.outlets.latest.load_full()
    }

    /// Events and threshold changes from now on.
    /// Tells every client something: for other threads than the control
    /// loop's (the recorder's).
    pub fn notifier(&self) -> impl Fn(tandem_shared::protocol::Notice) + Send + 'static {
        let published = self.outlets.published.clone();
        move |notice| drop(published.send(Published::Notice(notice)))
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

/// What the control loop steps: the simulated workcell ([`SimPlant`]), or
/// a real one over ROS 2 (`ros::plant`). Every method runs on the control
/// thread, once per period at most, and must not block.
pub trait Plant: Send {
    /// True for the simulated workcell: time is simulated (pause, step and
    /// speed apply), and a trial ends when the simulated human is done.
    fn simulated(&self) -> bool;
    /// One control period; the flow's events of it.
    fn step(&mut self) -> Vec<Event>;
    /// The session time of the next step (s).
    fn t(&self) -> f64;
    /// True once the trial is over (the loop then starts the next).
    fn trial_over(&self) -> bool {
        false
    }
    /// Starts trial `index`, from the start (a reset, or the next trial).
    /// The hold (e-stop) stays as it was.
    fn start_trial(&mut self, index: u64) -> anyhow::Result<()>;
    /// Holds the robot, or releases it (which a plant may refuse).
    fn set_estop(&mut self, estopped: bool) -> Result<(), ProtocolError>;
    fn thresholds(&self) -> Thresholds;
    /// Replaces the thresholds from the next tracking step, in this trial
    /// and the next ones.
    fn set_thresholds(&mut self, thresholds: Thresholds) -> Result<(), ProtocolError>;
    /// The calls into the decision flow since the last take.
    fn take_flow_inputs(&mut self) -> Vec<FlowInput>;
    /// After a fault (a step panicked, so the plant's model may be broken):
    /// hold the robot without stepping anything. Called every period from
    /// then on.
    fn fail_safe(&mut self);
    /// Test builds: make the ROS 2 node's thread fail.
    #[cfg(feature = "fault-injection")]
    fn inject_node_failure(&mut self) -> Result<(), ProtocolError> {
        Err(ProtocolError::new(ErrorCode::Unavailable, "this plant has no ROS 2 node"))
    }
    /// Changes in the inputs' freshness since the last take.
    fn take_safety_events(&mut self) -> Vec<SafetyEvent> {
        Vec::new()
    }
    /// The protocol's view now (`seq` and `created_us` are the loop's).
    fn frame(&mut self) -> StateFrame;
    /// Called with each published frame.
    fn published(&mut self, _frame: &Arc<StateFrame>) {}
}

/// Microseconds since the Unix epoch: a frame's creation time, which
/// clients compare with their own clock.
pub fn unix_now_us() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_micros() as u64)
}

/// The simulated workcell: a [`World`] per trial.
pub struct SimPlant {
    config: LiveConfig,
    world: World,
    /// Force samples since the last frame.
    forces: Vec<ForceSample>,
}

impl SimPlant {
    pub fn new(config: LiveConfig) -> anyhow::Result<Self> {
        let world = new_world(&config, 0)?;
        Ok(SimPlant { config, world, forces: Vec::new() })
    }
}

fn new_world(config: &LiveConfig, trial: u64) -> anyhow::Result<World> {
    let spec = TrialSpec { system: config.system, seed: config.seed, index: trial, record: false };
    let mut world = World::new(&config.cell, &config.thresholds, &spec).map_err(|e| anyhow::anyhow!("{e}"))?;
    world.log_flow_inputs();
    Ok(world)
}

impl Plant for SimPlant {
    fn simulated(&self) -> bool {
        true
    }

    fn step(&mut self) -> Vec<Event> {
        let events = self.world.step().to_vec();
        if let Some(state) = self.world.state() {
            self.forces.push(ForceSample { t: state.t, force_n: state.sensed_force.norm() });
        }
        events
    }

    fn t(&self) -> f64 {
        self.world.t()
    }

    fn trial_over(&self) -> bool {
        self.world.done()
    }

    fn start_trial(&mut self, index: u64) -> anyhow::Result<()> {
        let estopped = self.world.estopped();
        self.world = new_world(&self.config, index)?;
        self.world.set_estop(estopped);
        Ok(())
    }

    fn set_estop(&mut self, estopped: bool) -> Result<(), ProtocolError> {
        self.world.set_estop(estopped);
        Ok(())
    }

    fn thresholds(&self) -> Thresholds {
        self.world.itvt().map_or(self.config.thresholds, |i| *i.thresholds())
    }

    fn set_thresholds(&mut self, thresholds: Thresholds) -> Result<(), ProtocolError> {
        self.world.set_thresholds(thresholds)?;
        self.config.thresholds = thresholds;
        Ok(())
    }

    fn take_flow_inputs(&mut self) -> Vec<FlowInput> {
        self.world.take_flow_inputs()
    }

    fn fail_safe(&mut self) {
        self.world.set_estop(true);
    }

    fn frame(&mut self) -> StateFrame {
        let world = &self.world;
        let state = world.state();
        let labels = world.regions();
        let truth = state.map(|s| Truth {
            task: match s.human.intent {
                Intent::Region(r) => labels[r].name.clone(),
                Intent::Help => names::FAILURE_RECOVERY.to_owned(),
            },
            cooperation: s.human.intent == Intent::Help,
            activity: world.human_activity(),
        });
        let plant = PlantFrame {
            t: state.map_or(0.0, |s| s.t),
            wrist: world.fused_wrist(),
            detections: world.detections().map(|(camera, d)| DetectionReport::new(camera, &d)).collect(),
            end_effector: state.map(|s| s.tool),
            joints: Some(*world.joints()),
            velocities: *world.joint_velocities(),
            forces: std::mem::take(&mut self.forces),
            estopped: world.estopped(),
            stale: Vec::new(),
            truth,
        };
        StateFrame::assemble(world.itvt(), plant)
    }
}

/// The control thread's state.
struct ControlLoop {
    plant: Box<dyn Plant>,
    trial: u64,
    inbox: Receiver<Request>,
    outlets: Arc<Outlets>,
    speed: f64,
    paused: bool,
    pending_steps: u32,
    seq: u64,
    next_frame_t: f64,
    wake: WakeLatency,
    /// When the last frame went out (wall time).
    last_frame_at: Instant,
    /// The stop signal's hold has been applied.
    held_for_signal: bool,
    #[cfg(feature = "fault-injection")]
    panic_next_step: bool,
}

/// The most simulated time the loop catches up on after a stall.
const MAX_BACKLOG: Duration = Duration::from_secs(1);

/// Sleep this close to a deadline, then spin: thread sleeps overshoot by
/// tens of microseconds, a 500 Hz loop cannot afford more.
const SPIN_BEFORE_DEADLINE: Duration = Duration::from_micros(300);

impl ControlLoop {
    fn run(&mut self) {
        let mut deadline = Instant::now();
        loop {
            if self.outlets.stop.load(Ordering::SeqCst) {
                // Held before leaving (after a fault, the hold alone).
                if self.faulted() {
                    self.fail_safe();
                } else {
                    let _ = self.plant.set_estop(true);
                    let last = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                        self.step();
                        self.publish_frame();
                    }));
                    if last.is_err() {
                        self.fail_safe();
                    }
                }
                self.outlets.finished.store(true, Ordering::SeqCst);
                self.outlets.ring();
                return;
            }
            self.serve_requests();
            self.hold_for_signal();
            if self.faulted() {
                self.fail_safe();
                deadline += Duration::from_secs_f64(CONTROL_PERIOD_S);
                wait_until(deadline);
                deadline = deadline.max(Instant::now());
                continue;
            }
            let running = !self.paused || self.pending_steps > 0;
            if !running {
                std::thread::sleep(Duration::from_millis(1));
                deadline = Instant::now();
                continue;
            }
            self.pending_steps = self.pending_steps.saturating_sub(1);
            // A panic in a step must hold the robot, not kill the thread
            // and leave the arm on its last command.
            let stepped = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.step()));
            if let Err(panic) = stepped {
                self.on_panic(&*panic);
                continue;
            }
            if self.plant.trial_over() {
                // The human has finished: the next trial starts.
                self.flush_flow_inputs();
                match self.plant.start_trial(self.trial + 1) {
                    Ok(()) => {
                        self.trial += 1;
                        self.next_frame_t = 0.0;
                    }
                    Err(e) => rtlog::log(Level::Error, format!("cannot start trial {}: {e}", self.trial + 1)),
                }
            }
            if !self.paused {
                deadline += Duration::from_secs_f64(CONTROL_PERIOD_S / self.speed);
                wait_until(deadline);
                self.outlets.timing.record(Instant::now().saturating_duration_since(deadline));
                // A simulation that fell behind (the process was descheduled)
                // catches up, its steps take microseconds: frames keep their
                // count. Only past a whole second of backlog does it give the
                // time up. A real robot's periods are real time: missed ones
                // are gone.
                let now = Instant::now();
                let backlog = if self.plant.simulated() { MAX_BACKLOG } else { Duration::ZERO };
                if now > deadline + backlog {
                    deadline = now;
                }
            }
        }
    }

    /// A step panicked: hold the robot, say why (the clients, `/api/health`,
    /// the log), and from now on only hold.
    fn on_panic(&mut self, panic: &(dyn std::any::Any + Send)) {
        let reason = format!("a control step panicked: {}", rtlog::panic_message(panic));
        rtlog::log(Level::Error, format!("{reason}; the robot is held, and stays held until Tandem restarts"));
        self.outlets.fault.store(Some(Arc::new(reason.clone())));
        self.fail_safe();
        self.emit_hold(Stream::ControlLoop, reason);
    }

    /// Whether a step has panicked: from then on the loop only holds.
    fn faulted(&self) -> bool {
        self.outlets.fault.load().is_some()
    }

    /// Tells the clients (and the recording) that `stream` holds the robot.
    fn emit_hold(&self, stream: Stream, detail: String) {
        let event = SafetyEvent { t: self.plant.t(), stream, fresh: false, silent_s: None, detail: Some(detail) };
        self.outlets.emit(Outgoing::Published(Published::Safety(event)));
    }

    /// The hold after a fault; a plant that panics even here is left to the
    /// ROS node's watchdog, which holds the arm when commands stop.
    fn fail_safe(&mut self) {
        let plant = &mut self.plant;
        if std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| plant.fail_safe())).is_err() {
            rtlog::log(Level::Error, "the plant's hold panicked too".into());
        }
    }

    /// A stop signal arrived: hold the robot now, before the server drains
    /// its connections.
    fn hold_for_signal(&mut self) {
        if self.held_for_signal || !self.outlets.hold_now.load(Ordering::SeqCst) {
            return;
        }
        self.held_for_signal = true;
        let _ = self.plant.set_estop(true);
        // The flow's calls so far go first: records stay in time order.
        self.flush_flow_inputs();
        self.emit_hold(Stream::Shutdown, "Tandem is stopping (SIGTERM or Ctrl-C)".into());
    }

    fn step(&mut self) {
        #[cfg(feature = "fault-injection")]
        if std::mem::take(&mut self.panic_next_step) {
            panic!("an injected fault (test build)");
        }
        let events = self.plant.step();
        let safety = self.plant.take_safety_events();
        if !events.is_empty() || !safety.is_empty() {
            // The calls that led to an event are recorded before it: the
            // recorder takes a time that goes back for a new trial.
            self.flush_flow_inputs();
        }
        for event in safety {
            self.outlets.emit(Outgoing::Published(Published::Safety(event)));
        }
        for event in events {
            self.outlets.emit(Outgoing::Published(Published::Event(event)));
        }
        if self.plant.t() + 1e-12 >= self.next_frame_t {
            // Real time may jump (a stalled period): one frame, not a burst.
            self.next_frame_t = (self.next_frame_t + TRACKING_PERIOD_S).max(self.plant.t() - TRACKING_PERIOD_S);
            self.publish_frame();
            self.last_frame_at = Instant::now();
        }
        let until_frame = Duration::from_secs_f64(((self.next_frame_t - self.plant.t()) / self.speed).max(0.0));
        self.wake.hold(until_frame <= WAKE_LEAD || self.last_frame_at.elapsed() <= WAKE_TAIL);
    }

    fn serve_requests(&mut self) {
        loop {
            match self.inbox.try_recv() {
                Ok(request) => {
                    let answer = self.apply(request.command);
                    self.outlets.emit(Outgoing::Reply(request.reply, answer));
                }
                Err(TryRecvError::Empty | TryRecvError::Disconnected) => return,
            }
        }
    }

    fn apply(&mut self, command: Command) -> Result<(), ProtocolError> {
        if let Some(fault) = self.outlets.fault.load_full() {
            // Only holding is left; everything else would step a broken model.
            return match command {
                Command::Estop => Ok(()),
                _ => Err(ProtocolError::new(ErrorCode::Unavailable, format!("{fault}: restart Tandem"))),
            };
        }
        let sim_only = matches!(command, Command::Pause | Command::Play | Command::Step(_) | Command::Speed(_));
        if sim_only && !self.plant.simulated() {
            return Err(ProtocolError::new(ErrorCode::Unavailable, "sim_control needs the simulated workcell"));
        }
        match command {
            Command::SetThresholds { patch, by } => {
                let next = patch.apply(&self.plant.thresholds())?;
                self.plant.set_thresholds(next)?;
                self.outlets.thresholds.store(Arc::new(next));
                let message = ThresholdsMessage { thresholds: next, changed_by: by, t: self.plant.t() };
                self.outlets.emit(Outgoing::Published(Published::Thresholds(message)));
            }
            Command::Estop => self.plant.set_estop(true)?,
            Command::Resume => self.plant.set_estop(false)?,
            Command::ResetTrial => {
                self.flush_flow_inputs();
                self.plant
                    .start_trial(self.trial)
                    .map_err(|e| ProtocolError::new(ErrorCode::Unavailable, e.to_string()))?;
                if self.plant.simulated() {
                    self.next_frame_t = 0.0;
                }
            }
            Command::Pause => self.paused = true,
            Command::Play => {
                self.paused = false;
                self.pending_steps = 0;
            }
            Command::Step(periods) => {
                if !self.paused {
                    return Err(ProtocolError::new(ErrorCode::Unavailable, "step needs a paused simulation"));
                }
                self.pending_steps = self.pending_steps.saturating_add(periods);
            }
            Command::Speed(factor) => {
                let (lo, hi) = SPEED_RANGE;
                if !(factor.is_finite() && (lo..=hi).contains(&factor)) {
                    return Err(ProtocolError::out_of_range("factor", factor, format!("[{lo}, {hi}]")));
                }
                self.speed = factor;
            }
            #[cfg(feature = "fault-injection")]
            Command::InjectFault(Fault::ControlPanic) => self.panic_next_step = true,
            #[cfg(feature = "fault-injection")]
            Command::InjectFault(Fault::NodeFailure) => self.plant.inject_node_failure()?,
        }
        self.outlets.paused.store(self.paused, Ordering::Relaxed);
        Ok(())
    }

    /// Hands the flow calls logged so far to the recorder. Called before
    /// every frame, every event and every change of world, so that a
    /// recording keeps them in order (and each batch within one trial).
    fn flush_flow_inputs(&mut self) {
        let inputs = self.plant.take_flow_inputs();
        if !inputs.is_empty() {
            self.outlets.emit(Outgoing::FlowInputs(inputs));
        }
    }

    fn publish_frame(&mut self) {
        self.flush_flow_inputs();
        self.seq += 1;
        let frame = Arc::new(StateFrame { seq: self.seq, created_us: unix_now_us(), ..self.plant.frame() });
        self.plant.published(&frame);
        self.outlets.latest.store(Some(frame.clone()));
        self.outlets.emit(Outgoing::Frame(frame));
    }
}

/// Real-time priority for the control thread (SCHED_FIFO, as the UR driver's
/// own control thread runs): without it, on a small machine, the web workers
/// and the clients preempt the loop and periods start hundreds of
/// microseconds late. Where the system refuses (no CAP_SYS_NICE), the loop
/// runs at normal priority and says so once.
fn raise_to_real_time() {
    use thread_priority::{
        RealtimeThreadSchedulePolicy, ThreadPriority, ThreadSchedulePolicy, set_thread_priority_and_policy,
        thread_native_id,
    };
    let priority = ThreadPriority::Crossplatform(CONTROL_PRIORITY.try_into().expect("a valid priority"));
    let policy = ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo);
    match set_thread_priority_and_policy(thread_native_id(), priority, policy) {
        Ok(()) => rtlog::log(Level::Info, format!("control loop runs at SCHED_FIFO priority {CONTROL_PRIORITY}")),
        Err(e) => rtlog::log(
            Level::Warn,
            format!("control loop runs at normal priority ({e:?}): grant CAP_SYS_NICE for steadier periods"),
        ),
    }
}

/// How long before a frame is due, and after it is published, idle CPUs
/// are held awake (wall time): the fan-out to 50 clients takes about 1 ms.
const WAKE_LEAD: Duration = Duration::from_millis(3);
const WAKE_TAIL: Duration = Duration::from_millis(4);

/// The CPUs' wake-up latency around each frame (Linux PM QoS: a value
/// written to `/dev/cpu_dma_latency`, held open, as `cyclictest` does).
/// From a little before a frame is due until it has gone out to the
/// clients, the loop asks for 0 µs: idle CPUs poll instead of halting, so
/// the threads the frame wakes (the relay, then each client's writer) run
/// within tens of microseconds, not the hundreds a halted (virtual) CPU
/// takes: on this 2-core VM a lone client's frames arrive in about 0.25 ms
/// instead of 0.45 ms (p50). Between frames it lifts the request, so that
/// idle CPUs sleep for the other ~80 % of the time: holding it always cost
/// this VM multi-millisecond stalls (its host throttles busy vCPUs) and,
/// once, a control jitter p99 of 0.35 ms.
pub struct WakeLatency {
    file: Option<std::fs::File>,
    held: bool,
}

impl WakeLatency {
    /// No request: the kernel's default (idle CPUs sleep as they like).
    const LOOSE_US: i32 = 2_000_000_000;

    /// Opens the device where the system allows it (root, or write access);
    /// else says once what it costs and goes on without.
    pub fn open() -> Self {
        let mut wake = WakeLatency { file: None, held: true };
        match std::fs::OpenOptions::new().write(true).open("/dev/cpu_dma_latency") {
            Ok(file) => wake.file = Some(file),
            Err(e) => tracing::warn!(
                "cannot ask for low CPU wake-up latency (/dev/cpu_dma_latency: {e}): state frames may reach \
                 clients a few hundred microseconds later"
            ),
        }
        wake.hold(false);
        wake
    }

    /// No requests at all: for `--allow-deep-idle` and the unit tests.
    pub fn none() -> Self {
        WakeLatency { file: None, held: false }
    }

    /// Asks for 0 µs (or lifts the request). A plain write: it never waits
    /// on another thread.
    fn hold(&mut self, held: bool) {
        use std::io::Write;
        if held == self.held {
            return;
        }
        self.held = held;
        if let Some(file) = &mut self.file {
            let value = if held { 0 } else { Self::LOOSE_US };
            let _ = file.write_all(&value.to_ne_bytes());
        }
    }
}

/// The control thread's SCHED_FIFO priority: above the kernel's threaded
/// interrupt handlers' default of 50 would starve them, so below.
const CONTROL_PRIORITY: u8 = 40;

fn wait_until(deadline: Instant) {
    let now = Instant::now();
    if deadline <= now {
        return;
    }
    if deadline - now > SPIN_BEFORE_DEADLINE {
        std::thread::sleep(deadline - now - SPIN_BEFORE_DEADLINE);
    }
    while Instant::now() < deadline {
        std::hint::spin_loop();
    }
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
        live.command(Command::Estop).unwrap();
        let held = wait_for(&live, "an e-stopped frame", |f| f.estopped);
        assert_eq!(held.joints.velocity, [0.0; 6]);
        let later = wait_for(&live, "time to pass", |f| f.t > held.t + 1.0);
        assert_eq!(later.joints.velocity, [0.0; 6], "held while e-stopped");
        assert_eq!(later.joints.position, held.joints.position);
        live.command(Command::Resume).unwrap();
        wait_for(&live, "motion after resume", |f| !f.estopped && f.joints.velocity.iter().any(|v| v.abs() > 0.0));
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
