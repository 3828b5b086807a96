"""Writes a rosbag2 MCAP file the way `ros2 bag record` does (CDR messages
with their ROS 2 message definitions), with `mcap-ros2-support`, so that
`tandem sessions import` is tested against an independent writer.

The scene: a UR5e holding still, a force sensor reading about 1 N, and two
cameras seeing a right wrist that leaves its rest, dwells over the task
region at TARGET (base frame) and goes back.

With `--bad-stamps`, three wrench messages carry stamps a real bag can
hold and Tandem must not believe: 0 (what `ros2 topic pub` sends by
default), the year 2033, and one five seconds behind its neighbours.

Usage: write_rosbag.py OUT.mcap TARGET_X TARGET_Y TARGET_Z [--bad-stamps]
"""

import math
import sys

from mcap_ros2.writer import Writer

TIME = "int32 sec\nuint32 nanosec\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
SEP = "=" * 80 + "\n"

JOINT_STATE = (
    "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
    + SEP + "MSG: std_msgs/Header\n" + HEADER
    + SEP + "MSG: builtin_interfaces/Time\n" + TIME
)
WRENCH_STAMPED = (
    "std_msgs/Header header\ngeometry_msgs/Wrench wrench\n"
    + SEP + "MSG: std_msgs/Header\n" + HEADER
    + SEP + "MSG: builtin_interfaces/Time\n" + TIME
    + SEP + "MSG: geometry_msgs/Wrench\ngeometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n"
    + SEP + "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n"
)
POINT_STAMPED = (
    "std_msgs/Header header\ngeometry_msgs/Point point\n"
    + SEP + "MSG: std_msgs/Header\n" + HEADER
    + SEP + "MSG: builtin_interfaces/Time\n" + TIME
    + SEP + "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n"
)

JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
HOME = [math.pi, -1.4, 1.6, -1.77, -1.57, 0.0]
START_S = 1_700_000_000  # a real bag's stamps are wall-clock times
SECONDS = 14.0


def stamp(t):
    whole = math.floor(t)
    return {"sec": START_S + int(whole), "nanosec": int(round((t - whole) * 1e9)) % 1_000_000_000}


def wrist(t, target):
    rest = (0.95, 0.0, 0.25)
    # Out (2 s), dwell (8 s), back (2 s), then rest.
    if t < 1.0:
        a = 0.0
    elif t < 3.0:
        a = (t - 1.0) / 2.0
    elif t < 11.0:
        a = 1.0
    elif t < 13.0:
        a = 1.0 - (t - 11.0) / 2.0
    else:
        a = 0.0
    above = (target[0], target[1], target[2] + 0.05)
    return tuple(r + a * (g - r) for r, g in zip(rest, above))


BAD_STAMPS = {  # at sample k, a wrench stamped this instead
    1000: {"sec": 0, "nanosec": 0},
    2000: {"sec": 2_000_000_000, "nanosec": 0},
    4000: stamp(4000 / 500.0 - 5.0),
}


def main():
    out, target = sys.argv[1], tuple(float(v) for v in sys.argv[2:5])
    bad_stamps = "--bad-stamps" in sys.argv[5:]
    with open(out, "wb") as f:
        writer = Writer(f)
        joint_state = writer.register_msgdef("sensor_msgs/msg/JointState", JOINT_STATE)
        wrench = writer.register_msgdef("geometry_msgs/msg/WrenchStamped", WRENCH_STAMPED)
        point = writer.register_msgdef("geometry_msgs/msg/PointStamped", POINT_STAMPED)
        for k in range(int(SECONDS * 500)):
            t = k / 500.0
            ns = int((START_S + t) * 1e9)
            header = {"stamp": stamp(t), "frame_id": "base_link"}
            if k % 5 == 0:  # joint states at 100 Hz
                message = {"header": header, "name": JOINTS, "position": HOME, "velocity": [0.0] * 6, "effort": []}
                writer.write_message("/joint_states", joint_state, message, ns, ns)
            force = {"x": 0.2, "y": -0.1, "z": 1.0 + 0.05 * math.sin(7 * t)}
            torque = {"x": 0.0, "y": 0.0, "z": 0.0}
            message = {"header": {"stamp": stamp(t), "frame_id": "tool0"}, "wrench": {"force": force, "torque": torque}}
            writer.write_message("/force_torque_sensor_broadcaster/wrench", wrench, message, ns, ns)
            if bad_stamps and k in BAD_STAMPS:
                message = {"header": {"stamp": BAD_STAMPS[k], "frame_id": "tool0"}, "wrench": {"force": force, "torque": torque}}
                writer.write_message("/force_torque_sensor_broadcaster/wrench", wrench, message, ns, ns)
            if k % 17 == 0:  # each camera at about 30 Hz, in the two base frames
                x, y, z = wrist(t, target)
                # base_link is the controller's base turned half a turn about z (REP 103).
                for camera, frame, sign in (("top", "base_link", -1.0), ("side", "base", 1.0)):
                    position = {"x": sign * x, "y": sign * y, "z": z}
                    message = {"header": {"stamp": stamp(t), "frame_id": frame}, "point": position}
                    writer.write_message(f"/camera_{camera}/wrist", point, message, ns, ns)
        writer.finish()


if __name__ == "__main__":
    main()
