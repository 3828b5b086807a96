"""The detector end to end on real photographs: MediaPipe finds the wrist,
the depth under it and the camera's intrinsics and extrinsics place it, and
a real rclpy subscriber receives it in the base frame."""

from __future__ import annotations

import json
import math
import threading
import time

import numpy as np
import pytest

import sequences
from conftest import REPO, detector, spawn

TOPIC = "/camera_top/wrist"


def quaternion_rotation(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def top_camera_pose():
    """The example cell's top camera, as Tandem places it (the fixture the
    Rust tests pin `CameraConfig::pose` to); the base is the workcell."""
    poses = json.loads((REPO / "tests" / "fixtures" / "camera_poses.json").read_text())
    top = poses["top"]
    return quaternion_rotation(top["orientation"]), np.array(top["position"])


class Listener:
    """A real rclpy subscriber on the detector's topic, spinning in a thread."""

    def __init__(self):
        import rclpy
        from geometry_msgs.msg import PointStamped

        self.rclpy = rclpy
        rclpy.init()
        self.node = rclpy.create_node("detector_test_listener")
        self.messages = []
        self.saw_publisher = False
        self.node.create_subscription(PointStamped, TOPIC, lambda m: self.messages.append((time.time(), m)), 10)
        self.executor = rclpy.executors.SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self.spin, daemon=True)
        self.running = True
        self.thread.start()

    def spin(self):
        while self.running:
            self.executor.spin_once(timeout_sec=0.05)
            if self.node.count_publishers(TOPIC) > 0:
                self.saw_publisher = True

    def close(self):
        self.running = False
        self.thread.join()
        self.node.destroy_node()
        self.rclpy.try_shutdown()


@pytest.fixture
def listener(ros_domain):
    listener = Listener()
    yield listener
    listener.close()


def test_the_published_point_is_the_deprojected_wrist_in_the_base_frame(tmp_path, cell, listener):
    frame = sequences.shifted(sequences.photograph("camera"), 10)
    replay = sequences.write(tmp_path / "replay", [frame] * 30)
    trace = tmp_path / "trace.jsonl"
    process = spawn("--camera", "top", "--config", cell, "--replay", replay, "--loop", "--trace", trace)
    deadline = time.time() + 60
    while len(listener.messages) < 20 and time.time() < deadline and process.poll() is None:
        time.sleep(0.1)
    process.terminate()
    _, log = process.communicate(timeout=20)
    assert len(listener.messages) >= 20, f"{len(listener.messages)} points received; the detector said:\n{log}"
    assert "Traceback" not in log, log

    traced = [json.loads(line) for line in trace.read_text().splitlines()]
    # The wrist MediaPipe finds in the photograph on its own, and how long
    # the forearm is there: the streamed wrist must be nearer than half that.
    import mediapipe as mp

    with mp.solutions.pose.Pose(static_image_mode=True, model_complexity=1) as pose:
        landmarks = pose.process(frame).pose_landmarks.landmark
    wrist, elbow = landmarks[16], landmarks[14]
    assert wrist.visibility > 0.9
    u0, v0 = wrist.x * sequences.WIDTH - 0.5, wrist.y * sequences.HEIGHT - 0.5
    forearm_px = math.dist((u0, v0), (elbow.x * sequences.WIDTH - 0.5, elbow.y * sequences.HEIGHT - 0.5))
    rotation, position = top_camera_pose()
    k = sequences.INTRINSICS
    by_stamp = {round(t["stamp_s"], 6): t for t in traced}
    checked = 0
    for received_at, message in listener.messages:
        assert message.header.frame_id == "base"
        stamp = message.header.stamp.sec + message.header.stamp.nanosec * 1e-9
        assert 0.0 <= received_at - stamp < 1.0, "the stamp is the capture time, just before"
        t = by_stamp.get(round(stamp, 6))
        if t is None:
            continue  # published just before the trace was cut
        u, v = t["pixel"]
        assert math.dist((u, v), (u0, v0)) < forearm_px / 2, f"the wrist at {u, v}; on its own at {u0, v0}, the forearm {forearm_px} px"
        # The expected point, by hand: the synthetic depth under the pixel,
        # the pinhole model, the camera's pose.
        z = round(float(sequences.depth_m(round(u), round(v))) / k["depth_scale"]) * k["depth_scale"]
        in_camera = np.array([(u - k["ppx"]) / k["fx"] * z, (v - k["ppy"]) / k["fy"] * z, z])
        expected = rotation @ in_camera + position
        got = np.array([message.point.x, message.point.y, message.point.z])
        assert np.linalg.norm(got - expected) < 1e-3, f"published {got}, expected {expected}"
        checked += 1
    assert checked >= 15, f"only {checked} of {len(listener.messages)} points matched the trace"


def test_a_photograph_without_a_person_publishes_nothing(tmp_path, cell, listener):
    # 4 s at the recorded pace: long enough for the listener to discover
    # the detector's publisher, so that silence means something.
    replay = sequences.write(tmp_path / "replay", [sequences.shifted(sequences.photograph("coffee"), 20)] * 120)
    result = detector("--camera", "top", "--config", cell, "--replay", replay)
    assert result.returncode == 0, result.stderr
    time.sleep(0.5)
    assert listener.saw_publisher, "the detector's publisher was never seen, so silence proves nothing"
    assert listener.messages == []
    assert "done, 0 points from" in result.stderr, result.stderr


def test_no_depth_under_the_wrist_publishes_nothing(tmp_path, cell, listener):
    frame = sequences.shifted(sequences.photograph("camera"), 10)
    replay = sequences.write(tmp_path / "replay", [frame] * 20, depth=np.zeros((sequences.HEIGHT, sequences.WIDTH), np.uint16))
    result = detector("--camera", "top", "--config", cell, "--replay", replay, "--every-frame")
    assert result.returncode == 0, result.stderr
    assert listener.messages == []
    assert "0 points from 20 frames" in result.stderr, result.stderr


def test_recorded_frames_replay_as_they_were(tmp_path, cell, ros_domain):
    """`--record DIR` writes what `--replay DIR` reads: the same pixels,
    depths and intrinsics, stamped when they were captured (here: read)."""
    import cv2

    frames = [sequences.shifted(sequences.photograph("camera"), dx) for dx in (0, 5, 10)]
    source = sequences.write(tmp_path / "source", frames)
    copy = tmp_path / "copy"
    started = time.time()
    result = detector("--camera", "top", "--config", cell, "--replay", source, "--every-frame", "--record", copy)
    assert result.returncode == 0, result.stderr
    assert json.loads((copy / "intrinsics.json").read_text()) == sequences.INTRINSICS
    stamps = [float(line.split(",")[1]) for line in (copy / "frames.csv").read_text().splitlines()[1:]]
    assert len(stamps) == 3 and started < stamps[0] < stamps[1] < stamps[2] < time.time(), stamps
    for k, rgb in enumerate(frames):
        color = cv2.cvtColor(cv2.imread(str(copy / "color" / f"{k:06d}.png")), cv2.COLOR_BGR2RGB)
        depth = cv2.imread(str(copy / "depth" / f"{k:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(color, rgb)
        assert np.array_equal(depth, sequences.depth_image())
