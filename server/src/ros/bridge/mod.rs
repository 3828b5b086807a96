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
//!
//! | module | what it is |
//! |---|---|
//! | this one | [`Bridge`], the control thread's side: inputs, outbox, stats |
//! | `node` | the node's thread: decode, publish, watchdog, controller checks |
//! | `endpoints` | the subscriptions, publishers and service clients, with their QoS |
//! | `markers` | RViz's view of a frame |

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{Result, anyhow};
use arc_swap::ArcSwapOption;
use crossbeam_queue::ArrayQueue;
use ros2_client::dds::rustdds::DomainParticipantBuilder;
use ros2_client::dds::rustdds::mio1::{Poll, Token, Waker};
use ros2_client::{Context, NodeName, NodeOptions};
use tandem_shared::protocol::StateFrame;
use tandem_shared::robot::hold::Rest;
use tandem_shared::robot::real_cell::{CommandInterface, JointCommand};
use tandem_shared::robot::streams::{HoldCause, Input};
use tandem_shared::robot::workcell::Workcell;

use crate::live::{Failure, LoopTiming};

mod endpoints;
mod markers;
mod node;

use endpoints::Endpoints;
pub use markers::markers;
use node::NodeThread;

use super::RosConfig;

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
    pub failure: ArcSwapOption<Failure>,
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
    fn reject(&self, stream: HoldCause) -> u64 {
        let i = match stream {
            HoldCause::JointStates => 0,
            HoldCause::Wrench => 1,
            HoldCause::SpeedScaling => 2,
            HoldCause::Wrist => 3,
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
            "failure": self.failure.load_full().map(|f| f.reason.clone()),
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
            last_target: None,
            rest: Rest::default(),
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
    pub fn failure(&self) -> Option<Arc<Failure>> {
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
