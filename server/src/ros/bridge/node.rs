//! The node's thread: it blocks in `mio` on its subscriptions and a
//! waker, decodes and checks what arrives for the control thread, publishes
//! what the control thread leaves, checks the controller four times a
//! second, and holds the arm itself when the control thread is silent for
//! 10 ms or when it exits.

use std::panic::AssertUnwindSafe;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::{Result, anyhow};
use crossbeam_queue::ArrayQueue;
use nalgebra::Vector3;
use ros2_client::dds::rustdds::mio1::{Events, Interest, Poll, Token};
use ros2_client::{Context, Node, RmwRequestId, Subscription};
use serde::de::DeserializeOwned;
use tandem_shared::protocol::{ServerMessage, StateFrame};
use tandem_shared::robot::camera::CameraConfig;
use tandem_shared::robot::hold::{Rest, hold_anchor, hold_target};
use tandem_shared::robot::real_cell::{CommandInterface, JointCommand};
use tandem_shared::robot::streams::{HoldCause, Input};
use tandem_shared::robot::ur5e::Joints;

use super::endpoints::Endpoints;
use super::{
    BridgeStats, COMMAND_WATCHDOG, CONTROLLER_CHECK_PERIOD, Outgoing, Received, SERVICE_TIMEOUT, Shared, markers,
};
use crate::live::Failure;
use crate::ros::msgs::{
    ControllerState, Duration as RosDuration, Float64MultiArray, ListControllersRequest, ListControllersResponse,
    PointStamped, StringMessage, SwitchControllerRequest, Time,
};
use crate::ros::{UR_JOINTS, in_base_frame, ur_order, wrist_detection};

/// The node's thread.
pub(super) struct NodeThread {
    /// Dropped first: the endpoints leave before their node and participant
    /// (fields drop in this order).
    pub(super) endpoints: Endpoints,
    /// Kept for the node's lifetime (dropping it leaves the graph).
    pub(super) _node: Node,
    pub(super) _context: Context,
    pub(super) poll: Poll,
    pub(super) start: Instant,
    pub(super) inputs: Arc<ArrayQueue<Received>>,
    pub(super) outbox: Arc<ArrayQueue<Outgoing>>,
    pub(super) shared: Arc<Shared>,
    pub(super) stats: Arc<BridgeStats>,
    pub(super) cameras: Vec<CameraConfig>,
    pub(super) regions: Vec<tandem_shared::Region>,
    pub(super) interface: CommandInterface,
    /// The newest measured joint positions (Tandem's order).
    pub(super) last_q: Option<Joints>,
    /// Where the node's current hold holds the arm (position interface).
    pub(super) hold_anchor: Option<Joints>,
    /// The last position target the control thread sent.
    pub(super) last_target: Option<Joints>,
    /// Whether the measured arm is at rest (the hold re-anchors only then).
    pub(super) rest: Rest,
    /// When the control thread's last command was published.
    pub(super) last_command_at: Instant,
    pub(super) last_hold_at: Instant,
    /// The command controller, and its topic.
    pub(super) controller: String,
    pub(super) command_topic: String,
    /// `--switch-controller`, until the one switch has been asked for.
    pub(super) switch: bool,
    pub(super) next_check_at: Instant,
    pub(super) pending_list: Option<(RmwRequestId, Instant)>,
    pub(super) pending_switch: Option<(RmwRequestId, Instant)>,
}

/// Camera points older than this (by their stamps) are taken as stamped
/// now: a clock that far off is not a delay (s).
pub(super) const MAX_POINT_AGE_S: f64 = 1.0;

/// The poll tokens of the subscriptions and clients.
pub(super) const JOINTS: Token = Token(1);
pub(super) const WRENCH: Token = Token(2);
pub(super) const SPEED_SCALING: Token = Token(3);
pub(super) const DRIVER_STATE: [Token; 3] = [Token(4), Token(5), Token(6)];
pub(super) const SERVICES: [Token; 2] = [Token(7), Token(8)];
pub(super) const FIRST_WRIST: usize = 10;

impl NodeThread {
    /// The node's life: it serves until told to stop or until it fails,
    /// then holds the arm however it ended, and reports a failure.
    pub(super) fn run(&mut self) {
        let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| self.serve()));
        // Timed before the hold goes out: the failure is when it struck.
        let failure = match outcome {
            Ok(Ok(())) => None,
            Ok(Err(e)) => Some(format!("the ROS 2 node failed: {e:#}")),
            Err(panic) => Some(format!("the ROS 2 node panicked: {}", crate::rtlog::panic_message(&panic))),
        }
        .map(Failure::now);
        self.publish_hold();
        if let Some(failure) = failure {
            tracing::error!("{failure}; the arm was told to hold");
            self.stats.failure.store(Some(Arc::new(failure)));
        }
    }

    pub(super) fn serve(&mut self) -> Result<()> {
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
    pub(super) fn next_deadline(&self) -> Instant {
        let safety_net = Instant::now() + Duration::from_millis(50);
        if self.endpoints.commands.is_none() {
            return safety_net;
        }
        let silence_ends = self.last_command_at.max(self.last_hold_at) + COMMAND_WATCHDOG;
        safety_net.min(silence_ends).min(self.next_check_at)
    }

    pub(super) fn register(&mut self) -> Result<()> {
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

    pub(super) fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Checks an input and hands it to the control thread.
    pub(super) fn deliver(&self, input: Input, wrench_stamp_ns: Option<i64>) {
        if let Err(e) = input.check() {
            self.reject(input.cause(), e);
            return;
        }
        if self.inputs.force_push(Received { input, wrench_stamp_ns }).is_some() {
            self.stats.inputs_lost.fetch_add(1, Ordering::Relaxed);
        }
    }

    pub(super) fn reject(&self, stream: HoldCause, error: impl std::fmt::Display) {
        // One in a thousand is logged: a misconfigured peer at 500 Hz must
        // not flood the log.
        if self.stats.reject(stream).is_multiple_of(1000) {
            tracing::warn!("ignored a {} message: {error}", stream.as_str());
        }
    }

    /// Everything that arrived, decoded, onto the inputs queue.
    pub(super) fn take_inputs(&mut self) {
        while let Some(m) = take(&self.endpoints.joint_states, self, HoldCause::JointStates) {
            self.stats.joint_states.fetch_add(1, Ordering::Relaxed);
            match ur_order(&m) {
                Ok((q, qd)) => {
                    let arrival = self.now();
                    let input = Input::Joints { arrival, q, qd: qd.unwrap_or_default() };
                    if input.check().is_ok() {
                        self.last_q = Some(q);
                        self.rest.measured(arrival, &q);
                    }
                    self.deliver(input, None)
                }
                Err(e) => self.reject(HoldCause::JointStates, e),
            }
        }
        while let Some(m) = take(&self.endpoints.wrench, self, HoldCause::Wrench) {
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
        while let Some(m) = take(&self.endpoints.speed_scaling, self, HoldCause::SpeedScaling) {
            self.stats.speed_scalings.fetch_add(1, Ordering::Relaxed);
            // The UR driver publishes percent.
            self.deliver(Input::SpeedScaling { arrival: self.now(), fraction: m.data / 100.0 }, None);
        }
        while let Some(m) = take(&self.endpoints.program_running, self, HoldCause::RobotProgram) {
            self.stats.driver_states.fetch_add(1, Ordering::Relaxed);
            self.deliver(Input::ProgramRunning { arrival: self.now(), running: m.data }, None);
        }
        while let Some(m) = take(&self.endpoints.robot_mode, self, HoldCause::RobotMode) {
            self.stats.driver_states.fetch_add(1, Ordering::Relaxed);
            self.deliver(Input::RobotMode { arrival: self.now(), mode: m.mode }, None);
        }
        while let Some(m) = take(&self.endpoints.safety_mode, self, HoldCause::SafetyMode) {
            self.stats.driver_states.fetch_add(1, Ordering::Relaxed);
            self.deliver(Input::SafetyMode { arrival: self.now(), mode: m.mode }, None);
        }
        for camera in 0..self.endpoints.wrists.len() {
            while let Some(m) = take(&self.endpoints.wrists[camera], self, HoldCause::Wrist) {
                self.stats.wrist_points.fetch_add(1, Ordering::Relaxed);
                match self.detection(camera, &m) {
                    Ok(input) => self.deliver(input, None),
                    Err(e) => self.reject(HoldCause::Wrist, e),
                }
            }
        }
    }

    /// A camera's wrist point in the base frame, stamped in session time.
    pub(super) fn detection(&self, camera: usize, m: &PointStamped) -> Result<Input> {
        if ![m.point.x, m.point.y, m.point.z].iter().all(|c| c.is_finite()) {
            return Err(anyhow!("{:?} is not a point", m.point));
        }
        let arrival = self.now();
        let age_s = (now_ns() - stamp_ns(&m.header.stamp)) as f64 * 1e-9;
        let stamp = if (0.0..=MAX_POINT_AGE_S).contains(&age_s) { arrival - age_s } else { arrival };
        let detection = wrist_detection(camera, &self.cameras[camera], m, stamp, arrival);
        Ok(Input::Wrist { arrival, detection })
    }

    pub(super) fn publish_outbox(&mut self) {
        while let Some(message) = self.outbox.pop() {
            match message {
                Outgoing::Command { command, wrench_stamp_ns } => {
                    self.publish_command(&command, wrench_stamp_ns);
                    self.last_command_at = Instant::now();
                    self.hold_anchor = None;
                    if let JointCommand::Position(target) = command {
                        self.last_target = Some(target);
                    }
                }
                Outgoing::Hold => drop(self.publish_hold()),
                Outgoing::Frame(frame) => self.publish_frame(&frame),
            }
        }
    }

    /// A hold when the control thread has been silent for the watchdog's
    /// period, and again each period while it stays silent.
    pub(super) fn watchdog(&mut self) {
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

    /// The arm stops, by the cell's rule (`tandem_shared::robot::hold`):
    /// the hold's anchor, repeated while it lasts; or zero velocities.
    /// Nothing before the first joint state (position): there is no
    /// position to hold to, and the controller keeps its own. Returns
    /// whether it published one.
    pub(super) fn publish_hold(&mut self) -> bool {
        self.last_hold_at = Instant::now();
        let hold = match (self.interface, self.last_q) {
            (CommandInterface::Position, Some(q)) => {
                let anchor = match self.hold_anchor {
                    Some(anchor) => hold_target(anchor, &q, &self.rest),
                    None => hold_anchor(self.last_target, &q),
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

    pub(super) fn publish_command(&self, command: &JointCommand, wrench_stamp_ns: Option<i64>) {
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
    pub(super) fn check_controllers(&mut self) {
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
                    self.reject(HoldCause::Controller, format!("{e:?}"));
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
    pub(super) fn on_controllers(&mut self, response: &ListControllersResponse) {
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

    pub(super) fn take_switch_answer(&mut self) {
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

    pub(super) fn failed(&self, what: &str, error: impl std::fmt::Debug) {
        if self.stats.publish_failures.fetch_add(1, Ordering::Relaxed).is_multiple_of(1000) {
            tracing::warn!("could not publish {what}: {error:?}");
        }
    }

    pub(super) fn publish_frame(&self, frame: &Arc<StateFrame>) {
        let json = serde_json::to_string(&ServerMessage::State(Box::new((**frame).clone())));
        match json.map(|data| self.endpoints.intentions.publish(StringMessage { data })) {
            Ok(Ok(())) => drop(self.stats.intentions.fetch_add(1, Ordering::Relaxed)),
            Ok(Err(e)) => self.failed("the intentions", e),
            Err(e) => self.failed("the intentions", e),
        }
        match self.endpoints.markers.publish(markers(frame, &self.regions, ros_now())) {
            Ok(()) => drop(self.stats.markers.fetch_add(1, Ordering::Relaxed)),
            Err(e) => self.failed("the markers", e),
        }
    }
}

/// The next message of a subscription, if any; read errors are counted.
pub(super) fn take<T: DeserializeOwned + 'static>(
    subscription: &Subscription<T>,
    node: &NodeThread,
    stream: HoldCause,
) -> Option<T> {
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
pub(super) fn claiming_the_arm(controllers: &[ControllerState], ours: &str) -> Vec<String> {
    controllers
        .iter()
        .filter(|c| c.state == "active" && c.name != ours)
        .filter(|c| c.claimed_interfaces.iter().any(|i| UR_JOINTS.iter().any(|j| i.contains(j))))
        .map(|c| c.name.clone())
        .collect()
}

pub(super) fn now_ns() -> i64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64)
}

pub(super) fn stamp_ns(stamp: &Time) -> i64 {
    stamp.sec as i64 * 1_000_000_000 + stamp.nanosec as i64
}

pub(super) fn ros_now() -> Time {
    let ns = now_ns();
    Time { sec: (ns / 1_000_000_000) as i32, nanosec: (ns % 1_000_000_000) as u32 }
}
