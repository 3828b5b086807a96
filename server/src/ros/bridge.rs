//! The ROS 2 node of `tandem serve --ros`: `tandem`, on the pure-Rust
//! `ros2-client` (RustDDS), on its own thread.
//!
//! Data flow:
//!
//! ```text
//! /joint_states, wrench, speed scaling, camera wrists ─▶ decode ─▶ inputs (lock-free) ─▶ control thread
//! control thread ─▶ outbox (lock-free) + waker ─▶ commands, /tandem/intentions, /tandem/markers
//! ```
//!
//! The control thread never touches DDS: it pops decoded inputs and pushes
//! commands and frames, both on lock-free queues, and wakes this thread
//! with one `eventfd` write. This thread blocks in `mio` on the
//! subscriptions and the waker, publishes what the control thread left,
//! and builds the JSON and the markers itself.
//!
//! Fail-safe duties (the arm must stop whenever Tandem cannot steer it):
//! - **Watchdog.** When the control thread has handed it no command for
//!   [`COMMAND_WATCHDOG`] (10 ms), this thread publishes a hold itself: the
//!   measured position (position interface) or zero velocities, again every
//!   10 ms while the silence lasts. It does the same when it exits, however
//!   it exits, and a failure of this thread (an error, a panic) is reported
//!   to the control thread ([`Bridge::failure`]), which holds for good.
//! - **Driver state.** `robot_program_running`, robot mode and safety mode
//!   (reliable, transient-local, as the driver publishes them) are inputs.
//! - **Controller check.** Four times a second it asks the controller
//!   manager which controllers are active (`list_controllers`); the command
//!   controller must be active and subscribed to the command topic. With
//!   `--switch-controller` it activates that controller once, STRICT,
//!   deactivating whatever else claims the arm's joints.
//! - **Input checks.** Every decoded input passes [`Input::check`]; the
//!   rejected are counted per stream.
//!
//! DDS stays on the configured interfaces (loopback by default): the
//! participant is built with `with_only_networks`, and RustDDS also
//! announces itself to the well-known loopback ports, so peers on the same
//! host find it without multicast.

use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Result, anyhow};
use arc_swap::ArcSwapOption;
use crossbeam_queue::ArrayQueue;
use nalgebra::Vector3;
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token, Waker};
use ros2_client::dds::rustdds::{DomainParticipantBuilder, Topic};
use ros2_client::qos::{Durability, History, QosProfile, WhenFull};
use ros2_client::{
    Client, Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, RmwRequestId, ServiceTypeName,
    Subscription,
};
use serde::de::DeserializeOwned;
use tandem_shared::protocol::{ServerMessage, StateFrame};
use tandem_shared::robot::camera::CameraConfig;
use tandem_shared::robot::real_cell::{CommandInterface, HOLD_REANCHOR_RAD, JointCommand};
use tandem_shared::robot::streams::{Input, Stream};
use tandem_shared::robot::ur5e::Joints;
use tandem_shared::robot::workcell::Workcell;

use super::msgs::{
    Bool, ColorRgba, ControllerState, Duration as RosDuration, Float64, Float64MultiArray, Header, JointState,
    ListControllersRequest, ListControllersResponse, Marker, MarkerArray, PointStamped, Pose, RobotMode, RosType,
    SafetyMode, StringMessage, SwitchControllerRequest, SwitchControllerResponse, Time, WrenchStamped, Xyz,
};
use super::{BASE_FRAME, RosConfig, UR_JOINTS, command_order, in_base_frame, ur_order, wrist_detection};
use crate::live::LoopTiming;

/// The longest the command topic may stay silent before the node publishes
/// a hold itself.
pub const COMMAND_WATCHDOG: Duration = Duration::from_millis(10);

/// How often the node asks the controller manager for its controllers.
const CONTROLLER_CHECK_PERIOD: Duration = Duration::from_millis(250);

/// A service call unanswered for this long is given up (and asked again).
const SERVICE_TIMEOUT: Duration = Duration::from_secs(1);

/// One decoded message for the control thread.
#[derive(Debug, Clone)]
pub struct Received {
    pub input: Input,
    /// For a wrench: its header stamp (ns since the Unix epoch), so that the
    /// command that reacts to it can be timed.
    pub wrench_stamp_ns: Option<i64>,
}

/// What the control thread hands the node.
#[derive(Debug, Clone)]
pub enum Outgoing {
    /// One period's command in Tandem's joint order, and the stamp of the
    /// newest wrench it reacts to (if a new one came since the last).
    Command {
        command: JointCommand,
        wrench_stamp_ns: Option<i64>,
    },
    /// Hold at once: the node publishes the measured position (or zero
    /// velocities) from the newest joint state it decoded.
    Hold,
    Frame(Arc<StateFrame>),
}

/// Room for two seconds of every input at 500 Hz: only a control thread
/// stalled that long loses (the oldest) messages.
const INPUT_CAPACITY: usize = 4096;
const OUTBOX_CAPACITY: usize = 1024;
const WAKE: Token = Token(0);

/// Counters of the node's traffic, for `/api/ros` and the benchmark.
#[derive(Default)]
pub struct BridgeStats {
    pub joint_states: AtomicU64,
    pub wrenches: AtomicU64,
    pub speed_scalings: AtomicU64,
    pub wrist_points: AtomicU64,
    pub driver_states: AtomicU64,
    /// Messages that did not make sense (a joint state without the UR
    /// joints, NaN, a joint outside its limits, a force beyond the sensor's
    /// range), per stream (`REJECTED` order); the first of each thousand is
    /// also logged.
    pub rejected: [AtomicU64; REJECTED.len()],
    /// Holds the watchdog published because the control thread was silent.
    pub watchdog_holds: AtomicU64,
    /// Answers of the controller manager, and the calls it left unanswered.
    pub controller_checks: AtomicU64,
    pub service_timeouts: AtomicU64,
    /// Set when the node thread has failed: why (read lock-free by the
    /// control thread and `/api/health`).
    pub failure: ArcSwapOption<String>,
    /// Inputs lost because the control thread fell behind.
    pub inputs_lost: AtomicU64,
    pub commands: AtomicU64,
    pub intentions: AtomicU64,
    pub markers: AtomicU64,
    pub publish_failures: AtomicU64,
    /// From a wrench's header stamp to the publication of the first command
    /// computed with it (µs).
    pub wrench_to_command: LoopTiming,
}

/// What rejected messages are counted by, in `rejected` order.
const REJECTED: [&str; 5] = ["joint_states", "wrench", "speed_scaling", "wrist", "driver_state"];

impl BridgeStats {
    fn reject(&self, stream: Stream) -> u64 {
        let i = match stream {
            Stream::JointStates => 0,
            Stream::Wrench => 1,
            Stream::SpeedScaling => 2,
            Stream::Wrist => 3,
            _ => 4,
        };
        self.rejected[i].fetch_add(1, Ordering::Relaxed)
    }

    /// The counters and the latency percentiles, as JSON. Rates are for
    /// the reader: the difference of two snapshots over their interval.
    pub fn to_json(&self) -> serde_json::Value {
        let count = |c: &AtomicU64| c.load(Ordering::Relaxed);
        let latency = self.wrench_to_command.summary();
        let rejected: serde_json::Map<String, serde_json::Value> =
            REJECTED.iter().zip(&self.rejected).map(|(s, c)| (s.to_string(), count(c).into())).collect();
        serde_json::json!({
            "received": {
                "joint_states": count(&self.joint_states),
                "wrench": count(&self.wrenches),
                "speed_scaling": count(&self.speed_scalings),
                "wrist": count(&self.wrist_points),
                "driver_state": count(&self.driver_states),
            },
            "published": {
                "commands": count(&self.commands),
                "intentions": count(&self.intentions),
                "markers": count(&self.markers),
            },
            // Per stream; "driver_state" counts the driver's state messages
            // and the controller manager's answers.
            "rejected": rejected,
            "watchdog_holds": count(&self.watchdog_holds),
            "controller_checks": count(&self.controller_checks),
            "service_timeouts": count(&self.service_timeouts),
            "failure": self.failure.load_full().map(|f| (*f).clone()),
            "inputs_lost": count(&self.inputs_lost),
            "publish_failures": count(&self.publish_failures),
            "wrench_to_command_us": {
                "samples": latency.count,
                "p50": latency.p50,
                "p99": latency.p99,
                "max": latency.max,
            },
        })
    }
}

/// What the node thread and the control thread share besides the queues.
#[derive(Default)]
struct Shared {
    stop: AtomicBool,
    /// Test builds: makes the node thread fail, as a crashed one would.
    #[cfg(feature = "fault-injection")]
    fail: AtomicBool,
}

/// The running node, as the control thread sees it.
pub struct Bridge {
    inputs: Arc<ArrayQueue<Received>>,
    outbox: Arc<ArrayQueue<Outgoing>>,
    waker: Arc<Waker>,
    shared: Arc<Shared>,
    stats: Arc<BridgeStats>,
    thread: Option<JoinHandle<()>>,
}

/// How the node commands the arm.
#[derive(Debug, Clone)]
pub struct ControlOptions {
    pub interface: CommandInterface,
    /// Activate the command controller through `switch_controller` if it is
    /// not active (`--switch-controller`).
    pub switch_controller: bool,
}

impl Bridge {
    /// Joins the ROS 2 graph as node `tandem` and starts its thread.
    /// `start` is the session's time zero. Without `control` the node
    /// never creates the command publisher, nor checks the controllers.
    pub fn start(
        config: &RosConfig,
        cell: &Workcell,
        start: Instant,
        control: Option<ControlOptions>,
    ) -> Result<Bridge> {
        config.validate()?;
        let domain = config.domain()?;
        let participant = DomainParticipantBuilder::new(domain)
            .with_only_networks(config.interfaces.iter().copied())
            .build()
            .map_err(|e| anyhow!("cannot join DDS domain {domain} on {:?}: {e:?}", config.interfaces))?;
        let context = Context::from_domain_participant(participant).map_err(|e| anyhow!("ROS 2 context: {e:?}"))?;
        let mut node = context
            .new_node(NodeName::new("/", "tandem").expect("a valid node name"), NodeOptions::new())
            .map_err(|e| anyhow!("cannot create node tandem: {e:?}"))?;
        let spinner = node.spinner().map_err(|e| anyhow!("node tandem's spinner: {e:?}"))?;
        std::thread::Builder::new().name("tandem-ros-graph".into()).spawn(move || {
            if let Err(e) = futures_executor::block_on(spinner.spin()) {
                tracing::error!("the ROS 2 graph spinner stopped: {e:?}");
            }
        })?;

        let poll = Poll::new()?;
        let waker = Arc::new(Waker::new(poll.registry(), WAKE)?);
        let endpoints = Endpoints::new(&mut node, config, cell, control.as_ref())?;
        let mut bridge = Bridge {
            inputs: Arc::new(ArrayQueue::new(INPUT_CAPACITY)),
            outbox: Arc::new(ArrayQueue::new(OUTBOX_CAPACITY)),
            waker,
            shared: Arc::new(Shared::default()),
            stats: Arc::new(BridgeStats::default()),
            thread: None,
        };
        let base = cell.in_base_frame();
        let now = Instant::now();
        let controlled = control.is_some();
        let mut io = NodeThread {
            endpoints,
            _node: node,
            _context: context,
            poll,
            start,
            inputs: bridge.inputs.clone(),
            outbox: bridge.outbox.clone(),
            shared: bridge.shared.clone(),
            stats: bridge.stats.clone(),
            cameras: base.camera,
            regions: base.region,
            interface: control.as_ref().map_or(CommandInterface::Position, |c| c.interface),
            last_q: None,
            hold_anchor: None,
            last_command_at: now,
            last_hold_at: now,
            controller: config.controller(),
            command_topic: config.command_topic(),
            switch: control.as_ref().is_some_and(|c| c.switch_controller),
            next_check_at: now,
            pending_list: None,
            pending_switch: None,
        };
        bridge.thread = Some(std::thread::Builder::new().name("tandem-ros".into()).spawn(move || io.run())?);
        tracing::info!(domain, interfaces = ?config.interfaces, controlled, "joined the ROS 2 graph as node tandem");
        Ok(bridge)
    }

    /// Why the node thread failed, once it has (lock-free).
    pub fn failure(&self) -> Option<Arc<String>> {
        self.stats.failure.load_full()
    }

    /// Test builds: the node thread fails at its next wake-up.
    #[cfg(feature = "fault-injection")]
    pub fn inject_failure(&self) {
        self.shared.fail.store(true, Ordering::SeqCst);
        let _ = self.waker.wake();
    }

    /// The next decoded message (lock-free; for the control thread).
    pub fn pop(&self) -> Option<Received> {
        self.inputs.pop()
    }

    /// Hands the node something to publish (lock-free, never blocks; a full
    /// outbox drops its oldest entry).
    pub fn send(&self, message: Outgoing) {
        if self.outbox.force_push(message).is_some() {
            self.stats.publish_failures.fetch_add(1, Ordering::Relaxed);
        }
        let _ = self.waker.wake();
    }

    pub fn stats(&self) -> Arc<BridgeStats> {
        self.stats.clone()
    }
}

impl Drop for Bridge {
    /// Publishes what is left (the last, zero command) and leaves the graph.
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        let _ = self.waker.wake();
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// The node's subscriptions and publishers.
struct Endpoints {
    joint_states: Subscription<JointState>,
    wrench: Subscription<WrenchStamped>,
    speed_scaling: Subscription<Float64>,
    program_running: Subscription<Bool>,
    robot_mode: Subscription<RobotMode>,
    safety_mode: Subscription<SafetyMode>,
    /// One per camera, in the cell's camera order.
    wrists: Vec<Subscription<PointStamped>>,
    /// `None` with `--no-control`.
    commands: Option<Publisher<Float64MultiArray>>,
    /// The controller manager's services; `None` with `--no-control`.
    list_controllers: Option<Client<ListControllersRequest, ListControllersResponse>>,
    switch_controller: Option<Client<SwitchControllerRequest, SwitchControllerResponse>>,
    /// Command slot → Tandem's joint index.
    command_order: [usize; 6],
    intentions: Publisher<StringMessage>,
    markers: Publisher<MarkerArray>,
}

impl Endpoints {
    fn new(
        node: &mut Node,
        config: &RosConfig,
        cell: &Workcell,
        control: Option<&ControlOptions>,
    ) -> Result<Endpoints> {
        let topics = &config.topics;
        // Sensor streams: the newest samples matter, and a late one must
        // never hold up the next. Best effort matches reliable writers too.
        let sensor = QosProfile::subscription_default().history(History::KeepLast { depth: 16 });
        // Outputs: reliable (what ros2_control's and RViz's subscriptions
        // ask for), the newest only, and a full window fails at once.
        let output = QosProfile::publisher_default()
            .reliability_reliable(WhenFull::Fail)
            .history(History::KeepLast { depth: 1 });
        // The driver's state: published on change, reliable and
        // transient-local, so a late subscriber still hears the current one.
        let latched = QosProfile::publisher_default()
            .reliability_reliable(WhenFull::Fail)
            .durability(Durability::TransientLocal)
            .history(History::KeepLast { depth: 1 });
        // Services: ROS 2's default (reliable, volatile, the last 10).
        let service = QosProfile::publisher_default().history(History::KeepLast { depth: 10 });
        let (list_controllers, switch_controller) = match control {
            Some(options) => {
                let list = client(node, config, "list_controllers", "ListControllers", &service, config.rmw)?;
                let switch = if options.switch_controller {
                    Some(client(node, config, "switch_controller", "SwitchController", &service, config.rmw)?)
                } else {
                    None
                };
                (Some(list), switch)
            }
            None => (None, None),
        };
        let wrists = cell
            .camera
            .iter()
            .map(|c| subscribe(node, &topics.wrist_of(&c.name), &sensor))
            .collect::<Result<Vec<_>>>()?;
        Ok(Endpoints {
            joint_states: subscribe(node, &topics.joint_states, &sensor)?,
            wrench: subscribe(node, &topics.wrench, &sensor)?,
            speed_scaling: subscribe(node, &topics.speed_scaling, &sensor)?,
            program_running: subscribe(node, &topics.robot_program_running, &latched)?,
            robot_mode: subscribe(node, &topics.robot_mode, &latched)?,
            safety_mode: subscribe(node, &topics.safety_mode, &latched)?,
            wrists,
            commands: match control {
                Some(_) => Some(advertise(node, &config.command_topic(), &output)?),
                None => None,
            },
            list_controllers,
            switch_controller,
            command_order: command_order(&config.command_joints)?,
            intentions: advertise(node, &topics.intentions, &output)?,
            markers: advertise(node, &topics.markers, &output)?,
        })
    }
}

fn topic<T: RosType>(node: &mut Node, name: &str, qos: &QosProfile) -> Result<Topic> {
    let parsed = Name::parse(name).map_err(|e| anyhow!("topic {name:?} is not a valid ROS 2 name: {e:?}"))?;
    node.create_topic(&parsed, MessageTypeName::new(T::PACKAGE, T::NAME), qos)
        .map_err(|e| anyhow!("topic {name}: {e:?}"))
}

fn subscribe<T: RosType + DeserializeOwned + 'static>(
    node: &mut Node,
    name: &str,
    qos: &QosProfile,
) -> Result<Subscription<T>> {
    let topic = topic::<T>(node, name, qos)?;
    node.create_subscription(&topic, Some(qos.clone())).map_err(|e| anyhow!("subscribing to {name}: {e:?}"))
}

fn client<Req, Resp>(
    node: &mut Node,
    config: &RosConfig,
    service: &str,
    kind: &str,
    qos: &QosProfile,
    rmw: super::Rmw,
) -> Result<Client<Req, Resp>>
where
    Req: ros2_client::Message + Clone + 'static,
    Resp: ros2_client::Message + 'static,
{
    let name = config.controller_manager_service(service);
    let parsed = Name::parse(&name).map_err(|e| anyhow!("service {name:?} is not a valid ROS 2 name: {e:?}"))?;
    let kind = ServiceTypeName::new("controller_manager_msgs", kind);
    node.create_client(rmw.service_mapping(), &parsed, &kind, qos.clone(), qos.clone())
        .map_err(|e| anyhow!("a client of {name}: {e:?}"))
}

fn advertise<T: RosType + serde::Serialize>(node: &mut Node, name: &str, qos: &QosProfile) -> Result<Publisher<T>> {
    let topic = topic::<T>(node, name, qos)?;
    node.create_publisher(&topic, Some(qos.clone())).map_err(|e| anyhow!("publishing on {name}: {e:?}"))
}

/// The node's thread.
struct NodeThread {
    /// Dropped first: the endpoints leave before their node and participant
    /// (fields drop in this order).
    endpoints: Endpoints,
    /// Kept for the node's lifetime (dropping it leaves the graph).
    _node: Node,
    _context: Context,
    poll: Poll,
    start: Instant,
    inputs: Arc<ArrayQueue<Received>>,
    outbox: Arc<ArrayQueue<Outgoing>>,
    shared: Arc<Shared>,
    stats: Arc<BridgeStats>,
    cameras: Vec<CameraConfig>,
    regions: Vec<tandem_shared::Region>,
    interface: CommandInterface,
    /// The newest measured joint positions (Tandem's order).
    last_q: Option<Joints>,
    /// Where the node's current hold holds the arm (position interface).
    hold_anchor: Option<Joints>,
    /// When the control thread's last command was published.
    last_command_at: Instant,
    last_hold_at: Instant,
    /// The command controller, and its topic.
    controller: String,
    command_topic: String,
    /// `--switch-controller`, until the one switch has been asked for.
    switch: bool,
    next_check_at: Instant,
    pending_list: Option<(RmwRequestId, Instant)>,
    pending_switch: Option<(RmwRequestId, Instant)>,
}

/// Camera points older than this (by their stamps) are taken as stamped
/// now: a clock that far off is not a delay (s).
const MAX_POINT_AGE_S: f64 = 1.0;

/// The poll tokens of the subscriptions and clients.
const JOINTS: Token = Token(1);
const WRENCH: Token = Token(2);
const SPEED_SCALING: Token = Token(3);
const DRIVER_STATE: [Token; 3] = [Token(4), Token(5), Token(6)];
const SERVICES: [Token; 2] = [Token(7), Token(8)];
const FIRST_WRIST: usize = 10;

impl NodeThread {
    /// The node's life: it serves until told to stop or until it fails,
    /// then holds the arm however it ended, and reports a failure.
    fn run(&mut self) {
        let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| self.serve()));
        let failure = match outcome {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(format!("the ROS 2 node failed: {e:#}")),
            Err(panic) => Some(format!("the ROS 2 node panicked: {}", crate::rtlog::panic_message(&panic))),
        };
        self.publish_hold();
        if let Some(reason) = failure {
            tracing::error!("{reason}; the arm was told to hold");
            self.stats.failure.store(Some(Arc::new(reason)));
        }
    }

    fn serve(&mut self) -> Result<()> {
        self.register().map_err(|e| anyhow!("cannot wait on its subscriptions: {e}"))?;
        let mut events = Events::with_capacity(64);
        loop {
            // Every subscription and the waker wake the poll; the timeout is
            // the watchdog's next deadline (or a safety net).
            let timeout = self.next_deadline().saturating_duration_since(Instant::now());
            if let Err(e) = self.poll.poll(&mut events, Some(timeout.max(Duration::from_micros(200))))
                && e.kind() != std::io::ErrorKind::Interrupted
            {
                return Err(anyhow!("its poll failed: {e}"));
            }
            #[cfg(feature = "fault-injection")]
            if self.shared.fail.load(Ordering::SeqCst) {
                return Err(anyhow!("an injected failure (test build)"));
            }
            self.take_inputs();
            self.publish_outbox();
            self.watchdog();
            self.check_controllers();
            if self.shared.stop.load(Ordering::SeqCst) {
                self.publish_outbox();
                return Ok(());
            }
        }
    }

    /// When the poll must return at the latest.
    fn next_deadline(&self) -> Instant {
        let safety_net = Instant::now() + Duration::from_millis(50);
        if self.endpoints.commands.is_none() {
            return safety_net;
        }
        let silence_ends = self.last_command_at.max(self.last_hold_at) + COMMAND_WATCHDOG;
        safety_net.min(silence_ends).min(self.next_check_at)
    }

    fn register(&mut self) -> Result<()> {
        let registry = self.poll.registry();
        let e = &mut self.endpoints;
        registry.register(&mut e.joint_states, JOINTS, Interest::READABLE)?;
        registry.register(&mut e.wrench, WRENCH, Interest::READABLE)?;
        registry.register(&mut e.speed_scaling, SPEED_SCALING, Interest::READABLE)?;
        registry.register(&mut e.program_running, DRIVER_STATE[0], Interest::READABLE)?;
        registry.register(&mut e.robot_mode, DRIVER_STATE[1], Interest::READABLE)?;
        registry.register(&mut e.safety_mode, DRIVER_STATE[2], Interest::READABLE)?;
        if let Some(list) = &mut e.list_controllers {
            registry.register(list, SERVICES[0], Interest::READABLE)?;
        }
        if let Some(switch) = &mut e.switch_controller {
            registry.register(switch, SERVICES[1], Interest::READABLE)?;
        }
        for (i, wrist) in e.wrists.iter_mut().enumerate() {
            registry.register(wrist, Token(FIRST_WRIST + i), Interest::READABLE)?;
        }
        Ok(())
    }

    fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Checks an input and hands it to the control thread.
    fn deliver(&self, input: Input, wrench_stamp_ns: Option<i64>) {
        if let Err(e) = input.check() {
            self.reject(input.stream(), e);
            return;
        }
        if self.inputs.force_push(Received { input, wrench_stamp_ns }).is_some() {
            self.stats.inputs_lost.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn reject(&self, stream: Stream, error: impl std::fmt::Display) {
        // One in a thousand is logged: a misconfigured peer at 500 Hz must
        // not flood the log.
        if self.stats.reject(stream).is_multiple_of(1000) {
            tracing::warn!("ignored a {} message: {error}", stream.as_str());
        }
    }

    /// Everything that arrived, decoded, onto the inputs queue.
    fn take_inputs(&mut self) {
        while let Some(m) = take(&self.endpoints.joint_states, self, Stream::JointStates) {
            self.stats.joint_states.fetch_add(1, Ordering::Relaxed);
            match ur_order(&m) {
                Ok((q, qd)) => {
                    let input = Input::Joints { arrival: self.now(), q, qd: qd.unwrap_or_default() };
                    if input.check().is_ok() {
                        self.last_q = Some(q);
                    }
                    self.deliver(input, None)
                }
                Err(e) => self.reject(Stream::JointStates, e),
            }
        }
        while let Some(m) = take(&self.endpoints.wrench, self, Stream::Wrench) {
            self.stats.wrenches.fetch_add(1, Ordering::Relaxed);
            let f = m.wrench.force;
            let force = Vector3::new(f.x, f.y, f.z);
            let (force, in_base_frame) = match in_base_frame(&m.header.frame_id, force) {
                Some(in_base) => (in_base, true),
                None => (force, false),
            };
            let input = Input::Wrench { arrival: self.now(), force, in_base_frame };
            self.deliver(input, Some(stamp_ns(&m.header.stamp)));
        }
        while let Some(m) = take(&self.endpoints.speed_scaling, self, Stream::SpeedScaling) {
            self.stats.speed_scalings.fetch_add(1, Ordering::Relaxed);
            // The UR driver publishes percent.
            self.deliver(Input::SpeedScaling { arrival: self.now(), fraction: m.data / 100.0 }, None);
        }
        while let Some(m) = take(&self.endpoints.program_running, self, Stream::RobotProgram) {
            self.stats.driver_states.fetch_add(1, Ordering::Relaxed);
            self.deliver(Input::ProgramRunning { arrival: self.now(), running: m.data }, None);
        }
        while let Some(m) = take(&self.endpoints.robot_mode, self, Stream::RobotMode) {
            self.stats.driver_states.fetch_add(1, Ordering::Relaxed);
            self.deliver(Input::RobotMode { arrival: self.now(), mode: m.mode }, None);
        }
        while let Some(m) = take(&self.endpoints.safety_mode, self, Stream::SafetyMode) {
            self.stats.driver_states.fetch_add(1, Ordering::Relaxed);
            self.deliver(Input::SafetyMode { arrival: self.now(), mode: m.mode }, None);
        }
        for camera in 0..self.endpoints.wrists.len() {
            while let Some(m) = take(&self.endpoints.wrists[camera], self, Stream::Wrist) {
                self.stats.wrist_points.fetch_add(1, Ordering::Relaxed);
                match self.detection(camera, &m) {
                    Ok(input) => self.deliver(input, None),
                    Err(e) => self.reject(Stream::Wrist, e),
                }
            }
        }
    }

    /// A camera's wrist point in the base frame, stamped in session time.
    fn detection(&self, camera: usize, m: &PointStamped) -> Result<Input> {
        if ![m.point.x, m.point.y, m.point.z].iter().all(|c| c.is_finite()) {
            return Err(anyhow!("{:?} is not a point", m.point));
        }
        let arrival = self.now();
        let age_s = (now_ns() - stamp_ns(&m.header.stamp)) as f64 * 1e-9;
        let stamp = if (0.0..=MAX_POINT_AGE_S).contains(&age_s) { arrival - age_s } else { arrival };
        let detection = wrist_detection(camera, &self.cameras[camera], m, stamp, arrival);
        Ok(Input::Wrist { arrival, detection })
    }

    fn publish_outbox(&mut self) {
        while let Some(message) = self.outbox.pop() {
            match message {
                Outgoing::Command { command, wrench_stamp_ns } => {
                    self.publish_command(&command, wrench_stamp_ns);
                    self.last_command_at = Instant::now();
                    self.hold_anchor = None;
                }
                Outgoing::Hold => drop(self.publish_hold()),
                Outgoing::Frame(frame) => self.publish_frame(&frame),
            }
        }
    }

    /// A hold when the control thread has been silent for the watchdog's
    /// period, and again each period while it stays silent.
    fn watchdog(&mut self) {
        if self.endpoints.commands.is_none() {
            return;
        }
        let now = Instant::now();
        if now.duration_since(self.last_command_at) >= COMMAND_WATCHDOG
            && now.duration_since(self.last_hold_at) >= COMMAND_WATCHDOG
            && self.publish_hold()
        {
            self.stats.watchdog_holds.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// The arm stays where it is: the newest measured position, or zero
    /// velocities. Nothing before the first joint state (position): there
    /// is no position to hold to, and the controller keeps its own.
    /// The position is the hold's anchor: the measurement when the hold
    /// began, repeated while it lasts (a new measurement each time would
    /// chase the arm's own delayed position), renewed only when the arm is
    /// further than `HOLD_REANCHOR_RAD` from it. Returns whether it
    /// published one.
    fn publish_hold(&mut self) -> bool {
        self.last_hold_at = Instant::now();
        let hold = match (self.interface, self.last_q) {
            (CommandInterface::Position, Some(q)) => {
                let anchor = match self.hold_anchor {
                    Some(anchor) if (q - anchor).amax() <= HOLD_REANCHOR_RAD => anchor,
                    _ => q,
                };
                self.hold_anchor = Some(anchor);
                JointCommand::Position(anchor)
            }
            (CommandInterface::Position, None) => return false,
            (CommandInterface::Velocity, _) => JointCommand::Velocity(Joints::zeros()),
        };
        self.publish_command(&hold, None);
        true
    }

    fn publish_command(&self, command: &JointCommand, wrench_stamp_ns: Option<i64>) {
        let Some(publisher) = &self.endpoints.commands else { return };
        let values = match command {
            JointCommand::Position(q) => q,
            JointCommand::Velocity(qd) => qd,
        };
        let data = self.endpoints.command_order.iter().map(|&joint| values[joint]).collect();
        let message = Float64MultiArray { data, ..Default::default() };
        match publisher.publish(message) {
            Ok(()) => {
                self.stats.commands.fetch_add(1, Ordering::Relaxed);
                if let Some(stamp) = wrench_stamp_ns {
                    let latency_ns = (now_ns() - stamp).max(0) as u64;
                    self.stats.wrench_to_command.record(Duration::from_nanos(latency_ns));
                }
            }
            Err(e) => self.failed("a command", e),
        }
    }

    /// Asks the controller manager, four times a second, which controllers
    /// run; takes its answers; with `--switch-controller`, switches once.
    fn check_controllers(&mut self) {
        if self.endpoints.list_controllers.is_none() {
            return;
        }
        loop {
            let list = self.endpoints.list_controllers.as_ref().expect("checked above");
            match list.receive_response() {
                Ok(Some((id, response))) => {
                    if self.pending_list.is_some_and(|(pending, _)| pending == id) {
                        self.pending_list = None;
                        self.stats.controller_checks.fetch_add(1, Ordering::Relaxed);
                        self.on_controllers(&response);
                    }
                }
                Ok(None) => break,
                Err(e) => {
                    self.reject(Stream::Controller, format!("{e:?}"));
                    break;
                }
            }
        }
        self.take_switch_answer();
        let now = Instant::now();
        if let Some((_, sent)) = self.pending_list
            && now.duration_since(sent) > SERVICE_TIMEOUT
        {
            self.stats.service_timeouts.fetch_add(1, Ordering::Relaxed);
            self.pending_list = None;
        }
        if now >= self.next_check_at && self.pending_list.is_none() {
            self.next_check_at = now + CONTROLLER_CHECK_PERIOD;
            let list = self.endpoints.list_controllers.as_ref().expect("checked above");
            match list.send_request(ListControllersRequest::default()) {
                Ok(id) => self.pending_list = Some((id, now)),
                Err(e) => self.failed("a list_controllers request", e),
            }
        }
    }

    /// What the controller list says: the command controller must be
    /// active and hear the command topic.
    fn on_controllers(&mut self, response: &ListControllersResponse) {
        let arrival = self.now();
        let ours = response.controller.iter().find(|c| c.name == self.controller);
        let subscribers = match &self.endpoints.commands {
            Some(publisher) => publisher.get_subscription_count(&self._node),
            None => 0,
        };
        let active: Vec<&str> =
            response.controller.iter().filter(|c| c.state == "active").map(|c| c.name.as_str()).collect();
        let problem = match ours {
            None => Some(format!(
                "the command controller {} is not loaded (loaded: {})",
                self.controller,
                response.controller.iter().map(|c| c.name.as_str()).collect::<Vec<_>>().join(", ")
            )),
            Some(c) if c.state != "active" => Some(format!(
                "the command controller {} is {}, not active (active: {}); activate it, or start tandem with \
                 --switch-controller",
                self.controller,
                c.state,
                active.join(", ")
            )),
            Some(_) if subscribers == 0 => {
                Some(format!("{} is active, but nothing subscribes to {}", self.controller, self.command_topic))
            }
            Some(_) => None,
        };
        if self.switch
            && ours.is_some_and(|c| c.state == "inactive")
            && let Some(switch) = &self.endpoints.switch_controller
        {
            let deactivate = claiming_the_arm(&response.controller, &self.controller);
            tracing::info!("activating {} (deactivating {deactivate:?}): --switch-controller", self.controller);
            let request = SwitchControllerRequest::strict(
                vec![self.controller.clone()],
                deactivate,
                RosDuration { sec: 2, nanosec: 0 },
            );
            match switch.send_request(request) {
                Ok(id) => self.pending_switch = Some((id, Instant::now())),
                Err(e) => self.failed("a switch_controller request", e),
            }
            self.switch = false;
        }
        self.deliver(Input::Controller { arrival, problem }, None);
    }

    fn take_switch_answer(&mut self) {
        let Some(switch) = &self.endpoints.switch_controller else { return };
        while let Ok(Some((id, response))) = switch.receive_response() {
            if self.pending_switch.is_some_and(|(pending, _)| pending == id) {
                self.pending_switch = None;
                if response.ok {
                    tracing::info!("switch_controller: {} is active", self.controller);
                } else {
                    #[cfg(feature = "ros-jazzy")]
                    let message = response.message;
                    #[cfg(not(feature = "ros-jazzy"))]
                    let message = String::new();
                    tracing::error!("switch_controller refused to activate {}: {message}", self.controller);
                }
            }
        }
    }

    fn failed(&self, what: &str, error: impl std::fmt::Debug) {
        if self.stats.publish_failures.fetch_add(1, Ordering::Relaxed).is_multiple_of(1000) {
            tracing::warn!("could not publish {what}: {error:?}");
        }
    }

    fn publish_frame(&self, frame: &Arc<StateFrame>) {
        let json = serde_json::to_string(&ServerMessage::State(Box::new((**frame).clone())));
        match json.map(|data| self.endpoints.intentions.publish(StringMessage { data })) {
            Ok(Ok(())) => drop(self.stats.intentions.fetch_add(1, Ordering::Relaxed)),
            Ok(Err(e)) => self.failed("the intentions", e),
            Err(e) => self.failed("the intentions", e),
        }
        match self.endpoints.markers.publish(markers(frame, &self.regions)) {
            Ok(()) => drop(self.stats.markers.fetch_add(1, Ordering::Relaxed)),
            Err(e) => self.failed("the markers", e),
        }
    }
}

/// The next message of a subscription, if any; read errors are counted.
fn take<T: DeserializeOwned + 'static>(subscription: &Subscription<T>, node: &NodeThread, stream: Stream) -> Option<T> {
    loop {
        match subscription.take() {
            Ok(Some((message, _info))) => return Some(message),
            Ok(None) => return None,
            Err(e) => node.reject(stream, format!("a malformed message: {e:?}")),
        }
    }
}

/// The active controllers, other than `ours`, that claim an interface of
/// the arm's joints (a trajectory controller, the other forward one): a
/// STRICT switch must deactivate them. The io-and-status controller and
/// the broadcasters claim no joint, so they keep running.
fn claiming_the_arm(controllers: &[ControllerState], ours: &str) -> Vec<String> {
    controllers
        .iter()
        .filter(|c| c.state == "active" && c.name != ours)
        .filter(|c| c.claimed_interfaces.iter().any(|i| UR_JOINTS.iter().any(|j| i.contains(j))))
        .map(|c| c.name.clone())
        .collect()
}

fn now_ns() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64)
}

fn stamp_ns(stamp: &Time) -> i64 {
    stamp.sec as i64 * 1_000_000_000 + stamp.nanosec as i64
}

fn ros_now() -> Time {
    let ns = now_ns();
    Time { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 }
}

/// RViz's view of a frame: each region shaded by its posterior (grey at 0,
/// green at 1), and the fused wrist as a red sphere (deleted while there is
/// none), in the base frame.
pub fn markers(frame: &StateFrame, regions: &[tandem_shared::Region]) -> MarkerArray {
    let header = Header { stamp: ros_now(), frame_id: BASE_FRAME.into() };
    let posterior = |name: &str| frame.posteriors.iter().find(|(n, _)| n == name).map_or(0.0, |(_, p)| *p);
    let mut markers: Vec<Marker> = regions
        .iter()
        .enumerate()
        .map(|(i, region)| {
            let p = posterior(&region.name).clamp(0.0, 1.0) as f32;
            let size = region.half_size.map_or(Vector3::repeat(0.05), |h| h * 2.0);
            Marker {
                header: header.clone(),
                ns: "tandem/regions".into(),
                id: i as i32,
                kind: Marker::CUBE,
                action: Marker::ADD,
                pose: Pose { position: xyz(&region.center.coords), ..Default::default() },
                scale: Xyz { x: size.x, y: size.y, z: size.z.max(0.005) },
                color: ColorRgba { r: 0.5 * (1.0 - p), g: 0.5 + 0.5 * p, b: 0.5 * (1.0 - p), a: 0.3 + 0.6 * p },
                text: region.name.clone(),
                ..Default::default()
            }
        })
        .collect();
    let wrist = Marker {
        header,
        ns: "tandem/wrist".into(),
        id: 0,
        kind: Marker::SPHERE,
        scale: Xyz { x: 0.06, y: 0.06, z: 0.06 },
        color: ColorRgba { r: 0.9, g: 0.2, b: 0.1, a: 0.9 },
        ..Default::default()
    };
    markers.push(match frame.wrist {
        Some(w) => Marker {
            action: Marker::ADD,
            pose: Pose { position: Xyz { x: w[0], y: w[1], z: w[2] }, ..Default::default() },
            ..wrist
        },
        None => Marker { action: Marker::DELETE, ..wrist },
    });
    MarkerArray { markers }
}

fn xyz(v: &Vector3<f64>) -> Xyz {
    Xyz { x: v.x, y: v.y, z: v.z }
}
