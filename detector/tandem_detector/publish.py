"""The ROS 2 side: a node per camera publishing `geometry_msgs/PointStamped`
on `/camera_{name}/wrist` in frame `base` (the UR controller's base frame,
which `tandem serve --ros` takes as it is), stamped with the capture time."""

from __future__ import annotations

import math

#: The frame the points are in: Tandem's (and the UR controller's) `base`.
BASE_FRAME = "base"


def topic(camera: str) -> str:
    return f"/camera_{camera}/wrist"


class WristPublisher:
    def __init__(self, camera: str):
        import rclpy
        from geometry_msgs.msg import PointStamped

        self._rclpy = rclpy
        self._message = PointStamped
        rclpy.init()
        self.node = rclpy.create_node(f"tandem_detector_{camera}")
        # Reliable, depth 10: it matches a reliable or a best-effort
        # subscriber, and Tandem takes each point once.
        self.publisher = self.node.create_publisher(PointStamped, topic(camera), 10)

    def __call__(self, detection):
        msg = self._message()
        seconds = math.floor(detection.stamp_s)
        msg.header.stamp.sec = int(seconds)
        msg.header.stamp.nanosec = min(int(round((detection.stamp_s - seconds) * 1e9)), 999_999_999)
        msg.header.frame_id = BASE_FRAME
        msg.point.x, msg.point.y, msg.point.z = (float(v) for v in detection.in_base)
        self.publisher.publish(msg)

    def close(self):
        self.node.destroy_node()
        self._rclpy.try_shutdown()
