"""A fake UR5e driver and two fake cameras on rclpy (a real ROS 2 Jazzy peer,
Fast DDS inside the wheels), for the tests of `tandem serve --ros`.

It plays the Universal Robots driver: joint states (the joints in
alphabetical order, as the joint state broadcaster lists them) and the wrench
(in `tool0`) at 500 Hz, speed scaling in percent at 10 Hz; it integrates the
velocity commands it receives. Two cameras publish the right wrist at 30 Hz,
one in `base_link` (REP 103: `base` turned half a turn about z) and one in
`base`. The wrist follows a script:

  0 .. 3 s       at the first task region
  3 s ..         reaches for the tool (the end-effector Tandem reports on
                 /tandem/intentions), and stays a hand's width from it
  once Tandem is in approach: a 30 N push for 0.3 s (contact), then 8 N
                 (guidance moves the robot), then the joint states stop

It prints one JSON report on stdout: what it saw of the graph, the commands
(count, largest speed), the modes Tandem reported, and when the commands
went to zero after the joint states stopped. Times are wall-clock seconds.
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

UR_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
START_Q = [math.pi, -1.4, 1.6, -1.77, -1.57, 0.0]
TASK_REGION = (0.45, -0.10, 0.09)  # the default cell's first part, base frame


class FakeUr(Node):
    def __init__(self, args):
        super().__init__("fake_ur")
        self.args = args
        self.q = list(START_Q)
        self.lock = threading.Lock()
        self.joint_pub = self.create_publisher(JointState, "/joint_states", 10)
        self.wrench_pub = self.create_publisher(WrenchStamped, "/force_torque_sensor_broadcaster/wrench", 10)
        self.scaling_pub = self.create_publisher(Float64, "/speed_scaling_state_broadcaster/speed_scaling", 10)
        self.camera_pubs = [
            (self.create_publisher(PointStamped, "/camera_top/wrist", 10), "base_link", -1.0),
            (self.create_publisher(PointStamped, "/camera_side/wrist", 10), "base", 1.0),
        ]
        self.create_subscription(Float64MultiArray, "/forward_velocity_controller/commands", self.on_command, 10)
        self.create_subscription(String, "/tandem/intentions", self.on_intentions, 10)
        # Decoding them checks Tandem's Marker layout against Jazzy's own.
        self.create_subscription(MarkerArray, "/tandem/markers", self.on_markers, 10)
        self.marker_arrays = 0
        self.last_markers = []
        self.commands = 0
        self.max_speed = 0.0
        self.last_command = None
        self.command_times = []
        self.intentions = 0
        self.modes = []
        self.end_effector = None
        self.wrist_error = []
        self.joint_states_sent = 0
        self.joints_stopped_at = None
        self.zero_after_stop_at = None
        self.wrist = list(TASK_REGION)

    def on_command(self, msg):
        now = time.time()
        data = list(msg.data)
        with self.lock:
            self.commands += 1
            self.last_command = data
            self.max_speed = max([self.max_speed] + [abs(v) for v in data])
            self.command_times.append(now)
            if (
                self.joints_stopped_at is not None
                and self.zero_after_stop_at is None
                and all(v == 0.0 for v in data)
            ):
                self.zero_after_stop_at = now

    def on_intentions(self, msg):
        frame = json.loads(msg.data)
        with self.lock:
            self.intentions += 1
            if frame.get("type") == "state":
                if not self.modes or self.modes[-1] != frame["mode"]:
                    self.modes.append(frame["mode"])
                self.end_effector = frame["end_effector"]
                if frame.get("wrist") is not None:
                    w = frame["wrist"]
                    self.wrist_error.append(math.dist(w, self.wrist))

    def on_markers(self, msg):
        with self.lock:
            self.marker_arrays += 1
            self.last_markers = [(m.ns, m.type, m.action, m.header.frame_id) for m in msg.markers]

    def stamp(self, msg):
        now = time.time_ns()
        msg.header.stamp.sec = now // 1_000_000_000
        msg.header.stamp.nanosec = now % 1_000_000_000

    def publish_robot(self, force, send_joints):
        if send_joints:
            msg = JointState()
            self.stamp(msg)
            order = sorted(range(6), key=lambda i: UR_JOINTS[i])
            msg.name = [UR_JOINTS[i] for i in order]
            with self.lock:
                msg.position = [self.q[i] for i in order]
                velocity = self.last_command or [0.0] * 6
                msg.velocity = [float(velocity[i]) for i in order]
            self.joint_pub.publish(msg)
            self.joint_states_sent += 1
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
        with self.lock:
            if self.last_command is not None:
                self.q = [q + v * dt for q, v in zip(self.q, self.last_command)]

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


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--script", choices=["full", "quiet"], default="full")
    parser.add_argument("--wait-for-tandem", type=float, default=20.0)
    args = parser.parse_args()

    rclpy.init()
    node = FakeUr(args)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()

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

    period = 0.002
    start = time.time()
    with node.lock:
        commands_before = node.commands
    next_tick = start
    tick = 0
    phase = "reach"
    phase_at = start
    report = {"graph": graph}
    while time.time() - start < args.seconds:
        now = time.time()
        t = now - start
        mode = node.modes[-1] if node.modes else None
        force = (0.0, 0.0, 0.0)
        send_joints = True
        if args.script == "full":
            if phase == "reach" and mode == "approach":
                phase, phase_at = "push", now
            if phase == "push":
                force = (0.0, 0.0, 30.0)
                if now - phase_at > 0.3:
                    phase, phase_at = "guide", now
            if phase == "guide":
                force = (0.0, 0.0, 8.0)
                if now - phase_at > 1.0 and node.last_command and max(abs(v) for v in node.last_command) > 1e-4:
                    phase, phase_at = "stop_joints", now
                    node.joints_stopped_at = now
            if phase == "stop_joints":
                force = (0.0, 0.0, 8.0)
                send_joints = False
                if now - phase_at > 1.0:
                    break
        node.integrate(period)
        node.publish_robot(force, send_joints)
        if tick % 50 == 0:
            msg = Float64()
            msg.data = 100.0
            node.scaling_pub.publish(msg)
        if tick % 17 == 0:
            node.move_wrist(t)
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
                "max_speed": node.max_speed,
                "intentions": node.intentions,
                "marker_arrays": node.marker_arrays,
                "last_markers": node.last_markers,
                "modes": node.modes,
                "wrist_error_m": sorted(node.wrist_error)[len(node.wrist_error) // 2] if node.wrist_error else None,
                "zero_after_stop_s": (
                    node.zero_after_stop_at - node.joints_stopped_at
                    if node.zero_after_stop_at and node.joints_stopped_at
                    else None
                ),
                "command_publishers": node.count_publishers("/forward_velocity_controller/commands"),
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
