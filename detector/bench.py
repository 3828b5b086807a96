"""The detector's speed on this machine: per-frame latency (p50, p99) of the
whole per-frame pipeline (MediaPipe Pose, the depth patch, deprojection,
the base frame) on 640 x 480 frames, and the frame rate one CPU core
sustains (the process pinned to one core). The paper tracks at 30 Hz.

    target/detector-venv/bin/python detector/bench.py [--frames 300]

The frames: scikit-image's `astronaut` (a person MediaPipe finds at 640 x
480, wrist visibility 0.55) cropped to 480 rows and widened to 640 by its
edge columns, moved a pixel a frame, with a flat synthetic depth.
"""

from __future__ import annotations

import argparse
import os
import time

import cv2
import numpy as np
import skimage.data

from tandem_detector.detector import detect
from tandem_detector.frames import Frame, Intrinsics
from tandem_detector.pose import WristFinder
from tandem_detector.workcell import Camera, Pose


def frames(count: int):
    photo = skimage.data.astronaut()[16:496]
    wide = cv2.copyMakeBorder(photo, 0, 0, 64, 64, cv2.BORDER_REPLICATE)
    depth = np.full((480, 640), 1300, np.uint16)
    for k in range(count):
        dx = (k % 40) - 20
        move = np.float32([[1, 0, dx], [0, 1, 0]])
        yield Frame(k, time.time(), cv2.warpAffine(wide, move, (640, 480), borderMode=cv2.BORDER_REPLICATE), depth)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300)
    parser.add_argument("--cores", type=int, default=1, help="CPU cores to pin the process to")
    args = parser.parse_args()
    os.sched_setaffinity(0, set(range(args.cores)))
    intrinsics = Intrinsics(640, 480, 615.0, 615.0, 319.5, 239.5, "none", [0.0] * 5, 0.001)
    camera = Camera("bench", Pose(np.eye(3), np.zeros(3)), Pose(np.eye(3), np.zeros(3)))
    # Any visibility: the figures are of the whole pipeline, landmarks and all.
    finder = WristFinder("right", min_visibility=0.0, stream=True)
    latencies, found = [], 0
    warm = list(frames(10))
    for frame in warm:
        detect(frame, finder, intrinsics, camera)
    all_frames = list(frames(args.frames))
    start = time.perf_counter()
    for frame in all_frames:
        t0 = time.perf_counter()
        found += detect(frame, finder, intrinsics, camera) is not None
        latencies.append(time.perf_counter() - t0)
    elapsed = time.perf_counter() - start
    p50, p99 = np.percentile(latencies, [50, 99]) * 1e3
    print(f"frames: {args.frames} at 640x480 on {args.cores} core(s), a person found in {found}")
    print(f"latency per frame: p50 {p50:.1f} ms, p99 {p99:.1f} ms, max {max(latencies) * 1e3:.1f} ms")
    print(f"sustained: {args.frames / elapsed:.1f} frames/s (the paper tracks at 30 Hz)")


if __name__ == "__main__":
    main()
