"""An independent reader of a rosbag2 bag (the `rosbags` package from PyPI,
which reads `metadata.yaml` and the MCAP storage as rosbag2 does): prints,
as JSON, per topic its ROS type, message count, the first and last header
stamps (ns) and whether every header stamp equals the message's log time;
whether the message definition stored in the bag parses and declares the
same fields as Jazzy's own definition of that type; and the number of
messages decoded against Jazzy's type store, with the first failure.

It also prints a few values decoded: the first joint state's names and
positions, the largest force magnitude, and each wrist topic's frame ids.

Usage: read_rosbag.py BAG_FOLDER
"""
import json
import math
import sys
from pathlib import Path

from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


def fields(typestore_types, name):
    """A type's field names and their types, as the type store keeps them."""
    return [[field[0], repr(field[1])] for field in typestore_types[name][1]]


def main(path):
    store = get_typestore(Stores.ROS2_JAZZY)
    topics, decoded, failures = {}, 0, {}
    definitions = {}
    first_joints, max_force, frames = None, 0.0, {}
    with Reader(Path(path)) as reader:
        info = {
            "message_count": reader.message_count,
            "start_time": reader.start_time,
            "ros_distro": reader.ros_distro,
        }
        for connection in reader.connections:
            parsed = get_types_from_msg(connection.msgdef.data, connection.msgtype)
            ours = {name: [[f[0], repr(f[1])] for f in fields_] for name, (_, fields_) in parsed.items()}
            theirs = {name: fields(store.fielddefs, name) for name in ours if name in store.fielddefs}
            definitions[connection.msgtype] = ours == theirs and connection.msgtype in ours
        for connection, log_time, raw in reader.messages():
            topic = topics.setdefault(connection.topic, {
                "type": connection.msgtype, "count": 0, "first_stamp": None, "last_stamp": None,
                "stamps_are_log_times": True,
            })
            topic["count"] += 1
            try:
                message = store.deserialize_cdr(raw, connection.msgtype)
            except Exception as error:  # noqa: BLE001 - reported, not raised
                failures.setdefault(connection.topic, str(error))
                continue
            decoded += 1
            stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
            topic["first_stamp"] = stamp if topic["first_stamp"] is None else min(topic["first_stamp"], stamp)
            topic["last_stamp"] = stamp if topic["last_stamp"] is None else max(topic["last_stamp"], stamp)
            topic["stamps_are_log_times"] &= stamp == log_time
            if connection.msgtype == "sensor_msgs/msg/JointState" and first_joints is None:
                first_joints = {"name": list(message.name), "position": [float(v) for v in message.position]}
            elif connection.msgtype == "geometry_msgs/msg/WrenchStamped":
                f = message.wrench.force
                max_force = max(max_force, math.sqrt(f.x * f.x + f.y * f.y + f.z * f.z))
            elif connection.msgtype == "geometry_msgs/msg/PointStamped":
                frames.setdefault(connection.topic, set()).add(message.header.frame_id)
    print(json.dumps({
        "info": info,
        "topics": topics,
        "definitions_match_jazzy": definitions,
        "decoded": decoded,
        "failures": failures,
        "first_joints": first_joints,
        "max_force_n": max_force,
        "wrist_frames": {topic: sorted(ids) for topic, ids in frames.items()},
    }))


if __name__ == "__main__":
    main(sys.argv[1])
