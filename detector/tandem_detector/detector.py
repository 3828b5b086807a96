"""One camera's loop: frame -> wrist pixel -> depth -> base-frame point ->
`/camera_{name}/wrist`, with a rate and latency line in the log every few
seconds. A frame without a visible wrist, or without depth under it,
publishes nothing: Tandem's fusion handles gaps (it coasts, then calls the
wrist lost)."""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field

import numpy as np

from . import geometry
from .frames import Frame, Intrinsics
from .pose import WristFinder
from .workcell import Camera

log = logging.getLogger("tandem_detector")

#: Seconds between the rate and latency lines.
REPORT_EVERY_S = 5.0


@dataclass
class Detection:
    frame: int
    stamp_s: float
    #: The wrist pixel (librealsense convention) and its landmark visibility.
    pixel: tuple[float, float]
    visibility: float
    depth_m: float
    in_camera: np.ndarray
    in_base: np.ndarray


def detect(frame: Frame, finder: WristFinder, intrinsics: Intrinsics, camera: Camera) -> Detection | None:
    """The wrist of one frame in the robot's base frame, or None."""
    wrist = finder.find(frame.color)
    if wrist is None:
        return None
    u, v = geometry.to_pixel(wrist.x, wrist.y, intrinsics.width, intrinsics.height)
    depth_m = geometry.median_depth(frame.depth, u, v, intrinsics.depth_scale)
    if depth_m is None:
        return None
    in_camera = geometry.deproject(intrinsics.to_rs(), u, v, depth_m)
    return Detection(frame.index, frame.stamp_s, (u, v), wrist.visibility, depth_m, in_camera, camera.in_base.apply(in_camera))


@dataclass
class Stats:
    """Counts and capture-to-publish latencies since the last report."""

    name: str
    since: float = field(default_factory=time.monotonic)
    frames: int = 0
    published: int = 0
    latencies_s: list = field(default_factory=list)
    total_frames: int = 0
    total_published: int = 0

    def count(self, latency_s: float | None):
        self.frames += 1
        self.total_frames += 1
        if latency_s is not None:
            self.published += 1
            self.total_published += 1
            self.latencies_s.append(latency_s)

    def line(self) -> str:
        span = max(time.monotonic() - self.since, 1e-9)
        text = f"camera {self.name}: {self.frames / span:.1f} frames/s, {self.published / span:.1f} points/s"
        if self.latencies_s:
            p50, p99 = np.percentile(self.latencies_s, [50, 99]) * 1e3
            text += f", capture to publish p50 {p50:.0f} ms p99 {p99:.0f} ms"
        return text

    def maybe_report(self):
        if time.monotonic() - self.since >= REPORT_EVERY_S:
            log.info(self.line())
            self.since, self.frames, self.published, self.latencies_s = time.monotonic(), 0, 0, []


def run(source, finder: WristFinder, camera: Camera, publish, recorder=None) -> Stats:
    """Runs until the source ends; `publish(detection)` sends a point."""
    stats = Stats(camera.name)
    intrinsics = source.intrinsics
    for frame in source:
        if recorder is not None:
            recorder.write(frame)
        found = detect(frame, finder, intrinsics, camera)
        latency = None
        if found is not None:
            publish(found)
            latency = time.time() - frame.stamp_s
        stats.count(latency)
        stats.maybe_report()
    log.info(f"camera {camera.name}: done, {stats.total_published} points from {stats.total_frames} frames")
    return stats


class Trace:
    """`--trace FILE`: each published point as a JSON line, for checking a
    setup (and for the tests): frame, stamp, pixel, visibility, depth, the
    point in the camera and in the base frame."""

    def __init__(self, path):
        self.file = open(path, "w")

    def wrap(self, publish):
        def traced(d: Detection):
            publish(d)
            record = {
                "frame": d.frame,
                "stamp_s": d.stamp_s,
                "pixel": list(d.pixel),
                "visibility": d.visibility,
                "depth_m": d.depth_m,
                "in_camera": [float(v) for v in d.in_camera],
                "in_base": [float(v) for v in d.in_base],
            }
            self.file.write(json.dumps(record) + "\n")
            self.file.flush()

        return traced

    def close(self):
        self.file.close()
