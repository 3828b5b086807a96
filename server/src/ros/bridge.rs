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
//! DDS stays on the configured interfaces (loopback by default): the
//! participant is built with `with_only_networks`, and RustDDS also
//! announces itself to the well-known loopback ports, so peers on the same
//! host find it without multicast.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Result, anyhow};
use crossbeam_queue::ArrayQueue;
use nalgebra::Vector3;
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token, Waker};
use ros2_client::dds::rustdds::{DomainParticipantBuilder, Topic};
use ros2_client::qos::{History, QosProfile, WhenFull};
use ros2_client::{Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, Subscription};
use serde::de::DeserializeOwned;
use tandem_shared::protocol::{ServerMessage, StateFrame};
use tandem_shared::real_cell::Input;
use tandem_shared::sim::camera::CameraConfig;
use tandem_shared::sim::ur5e::Joints;
use tandem_shared::sim::workcell::Workcell;

use super::msgs::{
    ColorRgba, Float64, Float64MultiArray, Header, JointState, Marker, MarkerArray, PointStamped, Pose, RosType,
    StringMessage, Time, WrenchStamped, Xyz,
};
use super::{BASE_FRAME, RosConfig, command_order, in_base_frame, ur_order, wrist_detection};
use crate::live::LoopTiming;

/// One decoded message for the control thread.
#[derive(Debug, Clone, Copy)]
pub struct Received {
    pub input: Input,
    /// For a wrench: its header stamp (ns since the Unix epoch), so that the
    /// command that reacts to it can be timed.
    pub wrench_stamp_ns: Option<i64>,
}

/// What the control thread hands the node.
#[derive(Debug, Clone)]
pub enum Outgoing {
    /// Joint velocities in Tandem's order, and the stamp of the newest
    /// wrench they react to (if a new one came since the last command).
    Command {
        qd: Joints,
        wrench_stamp_ns: Option<i64>,
    },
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
    /// Messages that did not make sense (a joint state without the UR
    /// joints, say); each is also logged.
    pub rejected: AtomicU64,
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

impl BridgeStats {
    /// The counters and the latency percentiles, as JSON. Rates are for
    /// the reader: the difference of two snapshots over their interval.
    pub fn to_json(&self) -> serde_json::Value {
        let count = |c: &AtomicU64| c.load(Ordering::Relaxed);
        let latency = self.wrench_to_command.summary();
        serde_json::json!({
            "received": {
                "joint_states": count(&self.joint_states),
                "wrench": count(&self.wrenches),
                "speed_scaling": count(&self.speed_scalings),
                "wrist": count(&self.wrist_points),
            },
            "published": {
                "commands": count(&self.commands),
                "intentions": count(&self.intentions),
                "markers": count(&self.markers),
            },
            "rejected": count(&self.rejected),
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

/// The running node, as the control thread sees it.
pub struct Bridge {
    inputs: Arc<ArrayQueue<Received>>,
    outbox: Arc<ArrayQueue<Outgoing>>,
    waker: Arc<Waker>,
    stop: Arc<AtomicBool>,
    stats: Arc<BridgeStats>,
    thread: Option<JoinHandle<()>>,
}

impl Bridge {
    /// Joins the ROS 2 graph as node `tandem` and starts its thread.
    /// `start` is the session's time zero. With `control` false the node
    /// never creates the command publisher.
    pub fn start(config: &RosConfig, cell: &Workcell, start: Instant, control: bool) -> Result<Bridge> {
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
        let endpoints = Endpoints::new(&mut node, config, cell, control)?;
        let mut bridge = Bridge {
            inputs: Arc::new(ArrayQueue::new(INPUT_CAPACITY)),
            outbox: Arc::new(ArrayQueue::new(OUTBOX_CAPACITY)),
            waker,
            stop: Arc::new(AtomicBool::new(false)),
            stats: Arc::new(BridgeStats::default()),
            thread: None,
        };
        let base = cell.in_base_frame();
        let mut io = NodeThread {
            _node: node,
            _context: context,
            poll,
            endpoints,
            start,
            inputs: bridge.inputs.clone(),
            outbox: bridge.outbox.clone(),
            stop: bridge.stop.clone(),
            stats: bridge.stats.clone(),
            cameras: base.camera,
            regions: base.region,
        };
        bridge.thread = Some(std::thread::Builder::new().name("tandem-ros".into()).spawn(move || io.run())?);
        tracing::info!(domain, interfaces = ?config.interfaces, control, "joined the ROS 2 graph as node tandem");
        Ok(bridge)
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
        self.stop.store(true, Ordering::SeqCst);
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
    /// One per camera, in the cell's camera order.
    wrists: Vec<Subscription<PointStamped>>,
    /// `None` with `--no-control`.
    commands: Option<Publisher<Float64MultiArray>>,
    /// Command slot → Tandem's joint index.
    command_order: [usize; 6],
    intentions: Publisher<StringMessage>,
    markers: Publisher<MarkerArray>,
}

impl Endpoints {
    fn new(node: &mut Node, config: &RosConfig, cell: &Workcell, control: bool) -> Result<Endpoints> {
        let topics = &config.topics;
        // Sensor streams: the newest samples matter, and a late one must
        // never hold up the next. Best effort matches reliable writers too.
        let sensor = QosProfile::subscription_default().history(History::KeepLast { depth: 16 });
        // Outputs: reliable (what ros2_control's and RViz's subscriptions
        // ask for), the newest only, and a full window fails at once.
        let output = QosProfile::publisher_default()
            .reliability_reliable(WhenFull::Fail)
            .history(History::KeepLast { depth: 1 });
        let wrists = cell
            .camera
            .iter()
            .map(|c| subscribe(node, &topics.wrist_of(&c.name), &sensor))
            .collect::<Result<Vec<_>>>()?;
        Ok(Endpoints {
            joint_states: subscribe(node, &topics.joint_states, &sensor)?,
            wrench: subscribe(node, &topics.wrench, &sensor)?,
            speed_scaling: subscribe(node, &topics.speed_scaling, &sensor)?,
            wrists,
            commands: if control { Some(advertise(node, &topics.commands, &output)?) } else { None },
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
    stop: Arc<AtomicBool>,
    stats: Arc<BridgeStats>,
    cameras: Vec<CameraConfig>,
    regions: Vec<tandem_shared::Region>,
}

/// Camera points older than this (by their stamps) are taken as stamped
/// now: a clock that far off is not a delay (s).
const MAX_POINT_AGE_S: f64 = 1.0;

impl NodeThread {
    fn run(&mut self) {
        if let Err(e) = self.register() {
            tracing::error!("the ROS 2 node cannot wait on its subscriptions: {e}");
            return;
        }
        let mut events = Events::with_capacity(64);
        loop {
            // The timeout is only a safety net: every subscription and the
            // waker wake the poll.
            if let Err(e) = self.poll.poll(&mut events, Some(Duration::from_millis(50)))
                && e.kind() != std::io::ErrorKind::Interrupted
            {
                tracing::error!("the ROS 2 node's poll failed: {e}");
                return;
            }
            self.take_inputs();
            self.publish_outbox();
            if self.stop.load(Ordering::SeqCst) {
                self.publish_outbox();
                return;
            }
        }
    }

    fn register(&mut self) -> Result<()> {
        let registry = self.poll.registry();
        let e = &mut self.endpoints;
        registry.register(&mut e.joint_states, Token(1), Interest::READABLE)?;
        registry.register(&mut e.wrench, Token(2), Interest::READABLE)?;
        registry.register(&mut e.speed_scaling, Token(3), Interest::READABLE)?;
        for (i, wrist) in e.wrists.iter_mut().enumerate() {
            registry.register(wrist, Token(10 + i), Interest::READABLE)?;
        }
        Ok(())
    }

    fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    fn deliver(&self, input: Input, wrench_stamp_ns: Option<i64>) {
        if self.inputs.force_push(Received { input, wrench_stamp_ns }).is_some() {
            self.stats.inputs_lost.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn reject(&self, what: &str, error: impl std::fmt::Display) {
        // One in a thousand is logged: a misconfigured peer at 500 Hz must
        // not flood the log.
        if self.stats.rejected.fetch_add(1, Ordering::Relaxed).is_multiple_of(1000) {
            tracing::warn!("ignored a {what} message: {error}");
        }
    }

    /// Everything that arrived, decoded, onto the inputs queue.
    fn take_inputs(&mut self) {
        while let Some(m) = take(&self.endpoints.joint_states, self) {
            self.stats.joint_states.fetch_add(1, Ordering::Relaxed);
            match ur_order(&m) {
                Ok((q, qd)) => self.deliver(Input::Joints { arrival: self.now(), q, qd: qd.unwrap_or_default() }, None),
                Err(e) => self.reject("joint state", e),
            }
        }
        while let Some(m) = take(&self.endpoints.wrench, self) {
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
        while let Some(m) = take(&self.endpoints.speed_scaling, self) {
            self.stats.speed_scalings.fetch_add(1, Ordering::Relaxed);
            // The UR driver publishes percent.
            if m.data.is_finite() {
                self.deliver(Input::SpeedScaling { arrival: self.now(), fraction: m.data / 100.0 }, None);
            } else {
                self.reject("speed scaling", format!("{} is not a number", m.data));
            }
        }
        for camera in 0..self.endpoints.wrists.len() {
            while let Some(m) = take(&self.endpoints.wrists[camera], self) {
                self.stats.wrist_points.fetch_add(1, Ordering::Relaxed);
                match self.detection(camera, &m) {
                    Ok(input) => self.deliver(input, None),
                    Err(e) => self.reject("wrist point", e),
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
                Outgoing::Command { qd, wrench_stamp_ns } => self.publish_command(&qd, wrench_stamp_ns),
                Outgoing::Frame(frame) => self.publish_frame(&frame),
            }
        }
    }

    fn publish_command(&self, qd: &Joints, wrench_stamp_ns: Option<i64>) {
        let Some(publisher) = &self.endpoints.commands else { return };
        let data = self.endpoints.command_order.iter().map(|&joint| qd[joint]).collect();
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
fn take<T: DeserializeOwned + 'static>(subscription: &Subscription<T>, node: &NodeThread) -> Option<T> {
    loop {
        match subscription.take() {
            Ok(Some((message, _info))) => return Some(message),
            Ok(None) => return None,
            Err(e) => node.reject("malformed", format!("{e:?}")),
        }
    }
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
