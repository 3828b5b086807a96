"""Colour and depth frames, aligned: from a RealSense camera, or from a
directory of frames (`--replay`) in the layout that `--record` writes.

The directory layout:

    DIR/intrinsics.json   {"width", "height", "fx", "fy", "ppx", "ppy",
                           "model": "none" | "brown_conrady" | ...,
                           "coeffs": [5 numbers], "depth_scale": m per unit}
                          the colour stream's intrinsics (depth is aligned
                          to colour, so they hold for both)
    DIR/frames.csv        "index,stamp_s": each frame's capture time
                          (Unix s); replay keeps the gaps between them
    DIR/color/NNNNNN.png  8-bit RGB
    DIR/depth/NNNNNN.png  16-bit depth in units of depth_scale, 0 = none

A replayed frame is stamped when it is read, as a camera's would be when
captured, so that Tandem's staleness checks see a live stream.
"""

from __future__ import annotations

import csv
import json
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyrealsense2 as rs

from . import DetectorError

DISTORTION = {
    "none": rs.distortion.none,
    "brown_conrady": rs.distortion.brown_conrady,
    "inverse_brown_conrady": rs.distortion.inverse_brown_conrady,
    "modified_brown_conrady": rs.distortion.modified_brown_conrady,
    "kannala_brandt4": rs.distortion.kannala_brandt4,
    "ftheta": rs.distortion.ftheta,
}


@dataclass
class Frame:
    index: int
    #: Capture time (Unix s).
    stamp_s: float
    #: H x W x 3 uint8, RGB.
    color: np.ndarray
    #: H x W uint16, aligned to colour; metres = value * depth_scale.
    depth: np.ndarray


@dataclass
class Intrinsics:
    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    model: str
    coeffs: list[float]
    depth_scale: float

    def to_rs(self) -> rs.intrinsics:
        i = rs.intrinsics()
        i.width, i.height = self.width, self.height
        i.fx, i.fy, i.ppx, i.ppy = self.fx, self.fy, self.ppx, self.ppy
        i.model = DISTORTION[self.model]
        i.coeffs = list(self.coeffs)
        return i

    def to_json(self) -> dict:
        return dict(self.__dict__)

    @staticmethod
    def from_json(data: dict, where: str) -> "Intrinsics":
        try:
            intrinsics = Intrinsics(
                width=int(data["width"]),
                height=int(data["height"]),
                fx=float(data["fx"]),
                fy=float(data["fy"]),
                ppx=float(data["ppx"]),
                ppy=float(data["ppy"]),
                model=str(data.get("model", "none")),
                coeffs=[float(c) for c in data.get("coeffs", [0.0] * 5)],
                depth_scale=float(data.get("depth_scale", 0.001)),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise DetectorError(f"{where}: not a camera's intrinsics ({type(e).__name__}: {e})") from None
        if intrinsics.model not in DISTORTION:
            raise DetectorError(f"{where}: unknown distortion model {intrinsics.model!r} (one of {', '.join(DISTORTION)})")
        if len(intrinsics.coeffs) != 5:
            raise DetectorError(f"{where}: coeffs must be 5 numbers, not {len(intrinsics.coeffs)}")
        if not (intrinsics.width > 0 and intrinsics.height > 0 and intrinsics.fx > 0 and intrinsics.fy > 0):
            raise DetectorError(f"{where}: width, height, fx and fy must be positive")
        if not intrinsics.depth_scale > 0:
            raise DetectorError(f"{where}: depth_scale must be positive")
        return intrinsics

    @staticmethod
    def from_rs(i: rs.intrinsics, depth_scale: float) -> "Intrinsics":
        model = next(name for name, m in DISTORTION.items() if m == i.model)
        return Intrinsics(i.width, i.height, i.fx, i.fy, i.ppx, i.ppy, model, list(i.coeffs), depth_scale)


class ReplaySource:
    """Frames from a directory, at the pace they were recorded. Like a
    camera, it serves the frame of the moment: a reader slower than the
    recording skips frames (unless `every_frame`)."""

    def __init__(self, directory: Path, loop: bool = False, every_frame: bool = False):
        self.directory = Path(directory)
        if not self.directory.is_dir():
            raise DetectorError(f"--replay {directory}: no such directory")
        path = self.directory / "intrinsics.json"
        try:
            self.intrinsics = Intrinsics.from_json(json.loads(path.read_text()), str(path))
        except OSError as e:
            raise DetectorError(f"cannot read {path}: {e.strerror}") from None
        except json.JSONDecodeError as e:
            raise DetectorError(f"{path} is not JSON: {e}") from None
        index = self.directory / "frames.csv"
        try:
            with index.open() as f:
                rows = list(csv.DictReader(f))
            self.frames = [(int(r["index"]), float(r["stamp_s"])) for r in rows]
        except OSError as e:
            raise DetectorError(f"cannot read {index}: {e.strerror}") from None
        except (KeyError, TypeError, ValueError) as e:
            raise DetectorError(f"{index}: expected the columns index,stamp_s ({e})") from None
        if not self.frames:
            raise DetectorError(f"{index} lists no frames")
        self.loop = loop
        self.every_frame = every_frame
        self._read(*self.frames[0])  # a layout or intrinsics that do not fit fail here, at once

    def _read(self, index: int, stamp_s: float) -> Frame:
        name = f"{index:06d}.png"
        color_path, depth_path = self.directory / "color" / name, self.directory / "depth" / name
        bgr = cv2.imread(str(color_path), cv2.IMREAD_COLOR)
        depth = cv2.imread(str(depth_path), cv2.IMREAD_UNCHANGED)
        for path, image in ((color_path, bgr), (depth_path, depth)):
            if image is None:
                raise DetectorError(f"cannot read {path} as an image")
        if depth.dtype != np.uint16 or depth.ndim != 2:
            raise DetectorError(f"{depth_path}: depth must be a 16-bit single-channel PNG, not {depth.dtype} x {depth.ndim}")
        expected = (self.intrinsics.height, self.intrinsics.width)
        for path, image in ((color_path, bgr), (depth_path, depth)):
            if image.shape[:2] != expected:
                raise DetectorError(
                    f"{path} is {image.shape[1]}x{image.shape[0]} but intrinsics.json says "
                    f"{self.intrinsics.width}x{self.intrinsics.height}: the intrinsics are not these frames'"
                )
        return Frame(index, stamp_s, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth)

    def __iter__(self):
        first = self.frames[0][1]
        span = self.frames[-1][1] - first
        period = span / (len(self.frames) - 1) if len(self.frames) > 1 else 1 / 30
        start = time.time()
        lap, k = 0, 0
        while True:
            if k >= len(self.frames):
                if not self.loop:
                    return
                lap, k = lap + 1, 0
            offset = lap * (span + period) + self.frames[k][1] - first
            delay = start + offset - time.time()
            if delay > 0:
                time.sleep(delay)
            elif not self.every_frame and k + 1 < len(self.frames):
                # Behind: a camera would have overwritten this frame.
                next_offset = lap * (span + period) + self.frames[k + 1][1] - first
                if start + next_offset <= time.time():
                    k += 1
                    continue
            index, _ = self.frames[k]
            yield self._read(index, time.time())
            k += 1

    def close(self):
        pass


class RealSenseSource:
    """A RealSense camera by serial number: colour (RGB8) and depth (Z16) at
    `width` x `height` and `fps`, depth aligned to colour (`rs.align`)."""

    def __init__(self, serial: str, width: int = 640, height: int = 480, fps: int = 30):
        context = rs.context()
        connected = [d.get_info(rs.camera_info.serial_number) for d in context.query_devices()]
        if serial not in connected:
            raise DetectorError(
                f"no RealSense camera with serial {serial} is connected "
                f"(connected: {', '.join(connected) if connected else 'none'})"
            )
        self.pipeline = rs.pipeline(context)
        config = rs.config()
        config.enable_device(serial)
        config.enable_stream(rs.stream.color, width, height, rs.format.rgb8, fps)
        config.enable_stream(rs.stream.depth, width, height, rs.format.z16, fps)
        try:
            profile = self.pipeline.start(config)
        except RuntimeError as e:
            raise DetectorError(f"camera {serial} cannot stream {width}x{height} at {fps} Hz: {e}") from None
        device = profile.get_device()
        for sensor in device.query_sensors():
            # Frame times on the host's clock, so stamps compare with Tandem's.
            if sensor.supports(rs.option.global_time_enabled):
                sensor.set_option(rs.option.global_time_enabled, 1)
        depth_scale = device.first_depth_sensor().get_depth_scale()
        color = profile.get_stream(rs.stream.color).as_video_stream_profile()
        self.intrinsics = Intrinsics.from_rs(color.get_intrinsics(), depth_scale)
        self.align = rs.align(rs.stream.color)

    def __iter__(self):
        index = 0
        while True:
            try:
                frames = self.pipeline.wait_for_frames(2000)
            except RuntimeError as e:
                raise DetectorError(f"the camera stopped sending frames: {e}") from None
            arrived = time.time()
            aligned = self.align.process(frames)
            color, depth = aligned.get_color_frame(), aligned.get_depth_frame()
            if not color or not depth:
                continue
            domain = color.get_frame_timestamp_domain()
            on_host_clock = domain in (rs.timestamp_domain.global_time, rs.timestamp_domain.system_time)
            stamp = color.get_timestamp() / 1000.0 if on_host_clock else arrived
            yield Frame(index, stamp, np.asanyarray(color.get_data()).copy(), np.asanyarray(depth.get_data()).copy())
            index += 1

    def close(self):
        self.pipeline.stop()


class Recorder:
    """Writes frames into a directory in the layout [`ReplaySource`] reads."""

    def __init__(self, directory: Path, intrinsics: Intrinsics):
        self.directory = Path(directory)
        (self.directory / "color").mkdir(parents=True, exist_ok=True)
        (self.directory / "depth").mkdir(parents=True, exist_ok=True)
        (self.directory / "intrinsics.json").write_text(json.dumps(intrinsics.to_json(), indent=2) + "\n")
        self.index_file = (self.directory / "frames.csv").open("w", newline="")
        self.index = csv.writer(self.index_file)
        self.index.writerow(["index", "stamp_s"])
        self.count = 0

    def write(self, frame: Frame):
        name = f"{self.count:06d}.png"
        cv2.imwrite(str(self.directory / "color" / name), cv2.cvtColor(frame.color, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(self.directory / "depth" / name), frame.depth)
        self.index.writerow([self.count, f"{frame.stamp_s:.6f}"])
        self.count += 1

    def close(self):
        self.index_file.close()
