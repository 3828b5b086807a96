"""A fake UR5e driver and two fake cameras on rclpy (a real ROS 2 Jazzy peer,
Fast DDS inside the wheels), for the tests of `tandem serve --ros`.

It plays the Universal Robots driver as its docs and code describe it
(`usage/controllers.rst`, `ur_controllers/src/gpio_controller.cpp`,
ros2_controllers' ForwardCommandController):

- joint states (the joints in alphabetical order, as the joint state
  broadcaster lists them) and the wrench (in `tool0`) at 500 Hz, speed
  scaling in percent at 10 Hz;
- a controller manager (`ros_driver.py`) whose `list_controllers` and
  `switch_controller` answer as ros2_control's do, with
  `scaled_joint_trajectory_controller` active after a default launch. PyPI
  has no `controller_manager_msgs`, so with `--services cyclone` (the
  default) Python Cyclone DDS serves them under rmw_cyclonedds_cpp's
  mapping, and with `--services fastdds` this node serves them from rclpy
  on Fast DDS (the "enhanced" mapping), with the types scripts/ros-types.sh
  builds from tests/peers/ros_types (on PYTHONPATH and LD_LIBRARY_PATH);
- only the active controller moves the arm. `forward_velocity_controller`
  applies its last velocity until another arrives, forever;
  `forward_position_controller` servos to its last target (at most the
  UR5e's 180 deg/s) and holds it. Activating one drops the command it heard
  while inactive, as ForwardCommandController's `on_activate` does;
- `robot_program_running` (std_msgs/Bool, reliable, transient-local, on
  change), robot mode and safety mode (ur_dashboard_msgs, likewise): the arm
  moves only while the program runs, the robot mode is RUNNING and the
  safety mode NORMAL or REDUCED; when that clears, the active controller's
  last command applies again at once (driver issue #1084).

Two cameras publish the right wrist at 30 Hz, one in `base_link` (REP 103:
`base` turned half a turn about z) and one in `base`. The wrist follows a
script:

  0 .. 3 s       at the first task region
  3 s ..         reaches for the tool (the end-effector Tandem reports on
                 /tandem/intentions), and stays a hand's width from it
  once Tandem is in approach: a 30 N push for 0.3 s (contact), then 8 N
                 (guidance moves the robot), then the joint states stop

With `--cameras detector` the peer publishes no wrist: the detector
(`tandem-detector`, detector/) does, in `base`, and the peer takes the last
point it published as the wrist that Tandem's fused one is compared with.

With `--script steady` the wrist stays at the first task and the test
drives the faults through stdin, one word a line, applied at the next
500 Hz tick and logged with their time: `kick` (the arm is pushed half a
radian about its base, as a person would, one way then the other, so that
Tandem moves it back),
`protective_stop`, `clear_protective_stop`, `program_stop`,
`program_start`, `stop_joints`, `start_joints`, `nan_joints`,
`stop_wrench`, `start_wrench`, `quit`.

It prints one JSON report on stdout: what it saw of the graph, the commands
(count, rate), the arm's largest joint speed, the modes Tandem reported,
when the arm held after the joint states stopped, the stdin events, and two
timelines for the tests' latencies: when the arm started and stopped moving,
and when the commands it heard started and stopped being holds (a target at
the arm's position, or zero velocities). Times are wall-clock seconds.
"""

import argparse
import json
import math
import os
import sys
import threading
import time

import rclpy
from geometry_msgs.msg import PointStamped, WrenchStamped
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String
from visualization_msgs.msg import Marker, MarkerArray
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Bool

import ros_driver

UR_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
START_Q = [math.pi, -1.4, 1.6, -1.77, -1.57, 0.0]
MAX_JOINT_SPEED = math.pi  # the UR5e's 180 deg/s
ROBOT_MODE_RUNNING = 7
SAFETY_NORMAL, SAFETY_PROTECTIVE_STOP = 1, 3
HOLD_TOLERANCE_RAD = 1e-4
SPEED_WINDOW_S = 0.05
TASK_REGION = (0.45, -0.10, 0.09)  # the default cell's first part, base frame


class FakeUr(Node):
    def __init__(self, args):
        super().__init__("fake_ur")
        self.args = args
        self.q = list(START_Q)
        self.qd = [0.0] * 6
        self.lock = threading.Lock()
        self.joint_pub = self.create_publisher(JointState, "/joint_states", 10)
        self.wrench_pub = self.create_publisher(WrenchStamped, "/force_torque_sensor_broadcaster/wrench", 10)
        self.scaling_pub = self.create_publisher(Float64, "/speed_scaling_state_broadcaster/speed_scaling", 10)
        latched = QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
        )
        self.program_pub = self.create_publisher(Bool, "/io_and_status_controller/robot_program_running", latched)
        # With --cameras detector: [wall time, point] as the detector's
        # points and Tandem's fused wrist arrive.
        self.detector_points = []
        self.fused_track = []
        if args.cameras == "peer":
            self.camera_pubs = [
                (self.create_publisher(PointStamped, "/camera_top/wrist", 10), "base_link", -1.0),
                (self.create_publisher(PointStamped, "/camera_side/wrist", 10), "base", 1.0),
            ]
        else:
            self.camera_pubs = []
            for camera in ("top", "side"):
                self.create_subscription(PointStamped, f"/camera_{camera}/wrist", self.on_detector_point, 10)
        # Both forward controllers are configured, so both subscribe; only
        # the active one acts on what it hears.
        for name in ("forward_velocity_controller", "forward_position_controller"):
            self.create_subscription(
                Float64MultiArray, f"/{name}/commands", lambda msg, name=name: self.on_command(name, msg), 10
            )
        self.create_subscription(String, "/tandem/intentions", self.on_intentions, 10)
        # Decoding them checks Tandem's Marker layout against Jazzy's own.
        self.create_subscription(MarkerArray, "/tandem/markers", self.on_markers, 10)
        self.driver = ros_driver.ControllerManager(
            active=args.controller, on_switch=self.on_switch, serve_services=args.services == "cyclone"
        )
        if args.services == "fastdds":
            self.serve_controller_manager()
        self.driver.publish_modes(ROBOT_MODE_RUNNING, SAFETY_NORMAL)
        self.program_running = True
        self.publish_program()
        self.safety_mode = SAFETY_NORMAL
        self.marker_arrays = 0
        self.last_markers = []
        self.commands = 0
        self.max_speed = 0.0
        # The last command each forward controller heard (None: nothing yet).
        self.heard = {"forward_velocity_controller": None, "forward_position_controller": None}
        self.command_times = []
        self.intentions = 0
        self.modes = []
        self.end_effector = None
        self.wrist_error = []
        self.joint_states_sent = 0
        self.joints_stopped_at = None
        self.hold_after_stop_at = None
        self.wrist = list(TASK_REGION)
        self.window = []
        self.kick_sign = 1.0
        # Timelines: [wall time, state] at each change.
        self.motion = []
        self.holds = []
        self.events = []

    def serve_controller_manager(self):
        """`/controller_manager`'s services on this rclpy node (Fast DDS)."""
        try:
            from controller_manager_msgs.msg import ControllerState
            from controller_manager_msgs.srv import ListControllers, SwitchController
        except ImportError as e:
            sys.exit(f"--services fastdds needs the types scripts/ros-types.sh builds (run scripts/setup.sh): {e}")

        def list_controllers(_request, response):
            response.controller = [
                ControllerState(**{k: v for k, v in vars_of(state).items() if k != "chain_connections"})
                for state in self.driver.list_controllers()
            ]
            return response

        def switch_controller(request, response):
            response.ok, response.message = self.driver.switch_controller(request)
            return response

        self.create_service(ListControllers, "/controller_manager/list_controllers", list_controllers)
        self.create_service(SwitchController, "/controller_manager/switch_controller", switch_controller)

    def publish_program(self):
        msg = Bool()
        msg.data = self.program_running
        self.program_pub.publish(msg)

    def on_switch(self, activated):
        """ForwardCommandController.on_activate drops what it heard before."""
        with self.lock:
            for name in activated:
                if name in self.heard:
                    self.heard[name] = None

    def moves(self):
        return self.program_running and self.safety_mode in (1, 2) and self.driver.robot_mode == ROBOT_MODE_RUNNING

    def is_hold(self, name, data):
        if name == "forward_velocity_controller":
            return all(v == 0.0 for v in data)
        return max(abs(a - b) for a, b in zip(self.ur_order(data), self.q)) < HOLD_TOLERANCE_RAD

    @staticmethod
    def ur_order(data):
        return list(data)  # Tandem's command joints are the UR order by default

    def on_command(self, name, msg):
        now = time.time()
        data = list(msg.data)
        with self.lock:
            if self.driver.active_motion_controller() != name:
                return
            self.commands += 1
            self.heard[name] = data
            self.command_times.append(now)
            hold = self.is_hold(name, data)
            if not self.holds or self.holds[-1][1] != hold:
                self.holds.append([now, hold])
            if self.joints_stopped_at is not None and self.hold_after_stop_at is None and hold:
                self.hold_after_stop_at = now

    def on_intentions(self, msg):
        frame = json.loads(msg.data)
        with self.lock:
            self.intentions += 1
            if frame.get("type") == "state":
                if not self.modes or self.modes[-1] != frame["mode"]:
                    self.modes.append(frame["mode"])
                self.end_effector = frame["end_effector"]
                if frame.get("wrist") is not None and (self.camera_pubs or self.detector_points):
                    w = frame["wrist"]
                    self.wrist_error.append(math.dist(w, self.wrist))
                    if not self.camera_pubs:
                        self.fused_track.append([time.time(), w])

    def on_detector_point(self, msg):
        """A point the detector published: the wrist, in `base`."""
        with self.lock:
            if msg.header.frame_id == "base":
                self.wrist = [msg.point.x, msg.point.y, msg.point.z]
                self.detector_points.append([time.time(), self.wrist])

    def on_markers(self, msg):
        with self.lock:
            self.marker_arrays += 1
            self.last_markers = [(m.ns, m.type, m.action, m.header.frame_id) for m in msg.markers]

    def stamp(self, msg):
        now = time.time_ns()
        msg.header.stamp.sec = now // 1_000_000_000
        msg.header.stamp.nanosec = now % 1_000_000_000

    def publish_robot(self, force, send_joints, send_wrench=True, nan_joints=False):
        if send_joints:
            msg = JointState()
            self.stamp(msg)
            order = sorted(range(6), key=lambda i: UR_JOINTS[i])
            msg.name = [UR_JOINTS[i] for i in order]
            with self.lock:
                msg.position = [self.q[i] for i in order]
                msg.velocity = [float("nan") if nan_joints else float(self.qd[i]) for i in order]
            self.joint_pub.publish(msg)
            self.joint_states_sent += 1
        if send_wrench:
            wrench = WrenchStamped()
            self.stamp(wrench)
            wrench.header.frame_id = "tool0"
            wrench.wrench.force.x, wrench.wrench.force.y, wrench.wrench.force.z = force
            self.wrench_pub.publish(wrench)

    def publish_cameras(self):
        for pub, frame, sign in self.camera_pubs:
            msg = PointStamped()
            self.stamp(msg)
            msg.header.frame_id = frame
            msg.point.x, msg.point.y, msg.point.z = sign * self.wrist[0], sign * self.wrist[1], self.wrist[2]
            pub.publish(msg)

    def integrate(self, dt):
        """One tick of the arm: only the active controller moves it."""
        now = time.time()
        with self.lock:
            before = list(self.q)
            active = self.driver.active_motion_controller()
            heard = self.heard.get(active)
            if self.moves() and heard is not None:
                if active == "forward_velocity_controller":
                    self.q = [q + v * dt for q, v in zip(self.q, heard)]
                else:
                    step = MAX_JOINT_SPEED * dt
                    target = self.ur_order(heard)
                    self.q = [q + max(-step, min(step, t - q)) for q, t in zip(self.q, target)]
            self.qd = [(a - b) / dt for a, b in zip(self.q, before)]
            speed = max(abs(v) for v in self.qd)
            # The arm's speed over the last 50 ms: a servo that catches up
            # on a late target moves faster for one tick, not on average.
            self.window.append((now, list(self.q)))
            while now - self.window[0][0] > SPEED_WINDOW_S:
                self.window.pop(0)
            (t0, q0), (t1, q1) = self.window[0], self.window[-1]
            if t1 - t0 >= 0.8 * SPEED_WINDOW_S:
                windowed = max(abs(a - b) for a, b in zip(q1, q0)) / (t1 - t0)
                self.max_speed = max(self.max_speed, windowed)
            moving = speed > 1e-4
            if not self.motion or self.motion[-1][1] != moving:
                self.motion.append([now, moving])

    def apply(self, word):
        """A fault or a clearing from the test, at this tick."""
        now = time.time()
        self.events.append([now, word])
        if word == "kick":
            # Alternately one way and the other: Tandem brings the tool
            # back, not necessarily the joint, and kicks one way only would
            # walk the base joint out of its ±360° range.
            # The arm is elsewhere, its position controller's target with
            # it (pushed against its servo, it would only spring back).
            with self.lock:
                kick = 0.5 * self.kick_sign
                self.q[0] += kick
                target = self.heard.get("forward_position_controller")
                if target is not None:
                    target[0] += kick
                self.kick_sign = -self.kick_sign
                self.window.clear()
        elif word == "protective_stop":
            self.safety_mode = SAFETY_PROTECTIVE_STOP
            self.driver.publish_modes(ROBOT_MODE_RUNNING, self.safety_mode)
        elif word == "clear_protective_stop":
            self.safety_mode = SAFETY_NORMAL
            self.driver.publish_modes(ROBOT_MODE_RUNNING, self.safety_mode)
        elif word in ("program_stop", "program_start"):
            self.program_running = word == "program_start"
            self.publish_program()

    def move_wrist(self, t):
        if t < 3.0 or self.end_effector is None:
            target = TASK_REGION
        else:
            ee = self.end_effector
            target = (ee[0] + 0.10, ee[1], ee[2] + 0.02)
        step = 0.35 / 30.0  # at most 0.35 m/s
        d = [a - b for a, b in zip(target, self.wrist)]
        n = math.sqrt(sum(x * x for x in d))
        k = 1.0 if n <= step else step / n
        self.wrist = [w + k * x for w, x in zip(self.wrist, d)]


def vars_of(state):
    """The fields of one of ros_driver's IDL structs, by name."""
    return {name: getattr(state, name) for name in state.__dataclass_fields__}


def read_words(words):
    """The test's words on stdin, one a line, onto a list the loop drains."""
    for line in sys.stdin:
        word = line.strip()
        if word:
            words.append(word)


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--script", choices=["full", "quiet", "steady"], default="full")
    parser.add_argument("--wait-for-tandem", type=float, default=20.0)
    parser.add_argument(
        "--controller",
        default="forward_position_controller",
        help="the motion controller active at start; scaled_joint_trajectory_controller is a default driver launch",
    )
    parser.add_argument("--no-speed-scaling", action="store_true", help="never publish speed scaling")
    parser.add_argument(
        "--cameras",
        choices=["peer", "detector"],
        default="peer",
        help="who publishes the wrist: the peer's two fake cameras, or tandem-detector",
    )
    parser.add_argument(
        "--services",
        choices=["cyclone", "fastdds"],
        default="cyclone",
        help="which DDS service mapping the controller manager answers under",
    )
    args = parser.parse_args()

    rclpy.init()
    node = FakeUr(args)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    words = []
    if args.script == "steady":
        threading.Thread(target=read_words, args=(words,), daemon=True).start()

    # The graph: wait for node tandem and its endpoints.
    graph = {}
    deadline = time.time() + args.wait_for_tandem
    while time.time() < deadline:
        names = node.get_node_names_and_namespaces()
        if ("tandem", "/") in names:
            time.sleep(0.5)  # its endpoints follow its announcement
            graph["nodes"] = sorted(n for n, _ in names)
            graph["publishers"] = dict(node.get_publisher_names_and_types_by_node("tandem", "/"))
            graph["subscriptions"] = dict(node.get_subscriber_names_and_types_by_node("tandem", "/"))
            break
        time.sleep(0.1)
    print(json.dumps({"ready": True}))
    sys.stdout.flush()

    period = 0.002
    start = time.time()
    with node.lock:
        commands_before = node.commands
    next_tick = start
    tick = 0
    phase = "reach"
    phase_at = start
    send_joints, send_wrench, nan_joints = True, True, False
    report = {"graph": graph}
    while time.time() - start < args.seconds:
        now = time.time()
        t = now - start
        mode = node.modes[-1] if node.modes else None
        force = (0.0, 0.0, 0.0)
        if args.script == "full":
            if phase == "reach" and mode == "approach":
                phase, phase_at = "push", now
            if phase == "push":
                force = (0.0, 0.0, 30.0)
                if now - phase_at > 0.3:
                    phase, phase_at = "guide", now
            if phase == "guide":
                force = (0.0, 0.0, 8.0)
                if now - phase_at > 1.0 and node.max_speed > 1e-3:
                    phase, phase_at = "stop_joints", now
                    node.joints_stopped_at = now
            if phase == "stop_joints":
                force = (0.0, 0.0, 8.0)
                send_joints = False
                if now - phase_at > 1.0:
                    break
        while words:
            word = words.pop(0)
            if word == "quit":
                args.seconds = 0.0
            elif word in ("stop_joints", "start_joints"):
                send_joints = word == "start_joints"
            elif word in ("stop_wrench", "start_wrench"):
                send_wrench = word == "start_wrench"
            elif word == "nan_joints":
                nan_joints = True
            node.apply(word)
        node.driver.serve()
        node.integrate(period)
        node.publish_robot(force, send_joints, send_wrench, nan_joints)
        if tick % 50 == 0 and not args.no_speed_scaling:
            msg = Float64()
            msg.data = 100.0
            node.scaling_pub.publish(msg)
        if tick % 17 == 0 and args.cameras == "peer":
            node.move_wrist(t if args.script == "full" else 0.0)
            node.publish_cameras()
        tick += 1
        next_tick += period
        delay = next_tick - time.time()
        if delay > 0:
            time.sleep(delay)
        elif delay < -0.1:
            next_tick = time.time()  # fell far behind: do not burst
    elapsed = time.time() - start

    with node.lock:
        times = [t for t in node.command_times if t >= start]
        gaps = [b - a for a, b in zip(times, times[1:])]
        report.update(
            {
                "seconds": elapsed,
                "phase": phase,
                "joint_states_sent": node.joint_states_sent,
                "joint_state_hz": node.joint_states_sent / elapsed,
                "commands": node.commands,
                "command_hz": (node.commands - commands_before) / elapsed,
                "largest_command_gap_s": max(gaps) if gaps else None,
                "last_command_at": times[-1] if times else None,
                "max_speed": node.max_speed,
                "intentions": node.intentions,
                "marker_arrays": node.marker_arrays,
                "last_markers": node.last_markers,
                "modes": node.modes,
                "wrist_error_m": sorted(node.wrist_error)[len(node.wrist_error) // 2] if node.wrist_error else None,
                "wrist_errors": len(node.wrist_error),
                "detector_points": node.detector_points,
                "fused_track": node.fused_track,
                "hold_after_stop_s": (
                    node.hold_after_stop_at - node.joints_stopped_at
                    if node.hold_after_stop_at and node.joints_stopped_at
                    else None
                ),
                "command_publishers": {
                    name: node.count_publishers(f"/{name}/commands")
                    for name in ("forward_velocity_controller", "forward_position_controller")
                },
                "controllers": node.driver.states(),
                "switches": node.driver.switches,
                "list_requests": node.driver.list_requests,
                "motion": node.motion,
                "holds": node.holds,
                "events": node.events,
            }
        )
    print(json.dumps(report))
    sys.stdout.flush()
    executor.shutdown()
    spinner.join(timeout=2.0)
    node.destroy_node()
    rclpy.try_shutdown()
    # The report is out. Leave without the interpreter's teardown: Fast DDS's
    # C++ threads can abort the process while Python unloads its modules
    # ("terminate called without an active exception"), which says nothing
    # about the run.
    os._exit(0)


if __name__ == "__main__":
    main()
