"""The cameras of Tandem's workcell file (`examples/workcell.toml`): read
their poses, and write a calibrated one back, keeping the file's comments.

Frames, as in `shared/src/robot/workcell.rs`: positions in the file are in
the *workcell* frame (the table); `[robot.base]` places the robot in it
(`position`, `yaw_deg` about z). The detector publishes in the robot's
`base` frame, so every camera pose is taken through the inverse of that.

A camera's orientation (camera optical frame: z along the view, x right, y
down) comes from `orientation = [x, y, z, w]` (a unit quaternion, ROS order)
when the file has it, else from `position` and `look_at` by the convention
of `CameraConfig::pose` in `shared/src/robot/camera.rs`: "up" is the
workcell's z, or its x when the view is within 26 degrees of vertical;
right = forward x up, down = forward x right. `tests/fixtures/camera_poses.json`
pins that convention for both languages.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import tomlkit

from . import DetectorError

#: How far `look_at` may stray from the axis that `orientation` gives (deg);
#: the Rust side checks the same.
LOOK_AT_AGREEMENT_DEG = 1.0


@dataclass
class Pose:
    """A rigid transform: `rotation @ p + translation`."""

    rotation: np.ndarray  # 3x3
    translation: np.ndarray  # 3

    def apply(self, p: np.ndarray) -> np.ndarray:
        return self.rotation @ np.asarray(p, dtype=float) + self.translation

    def inverse(self) -> "Pose":
        r = self.rotation.T
        return Pose(r, -r @ self.translation)

    def compose(self, other: "Pose") -> "Pose":
        """self after other: `self.apply(other.apply(p))`."""
        return Pose(self.rotation @ other.rotation, self.rotation @ other.translation + self.translation)


@dataclass
class Camera:
    name: str
    #: Camera optical frame to workcell frame.
    in_workcell: Pose
    #: Camera optical frame to the robot's base frame (what is published).
    in_base: Pose


def look_at_rotation(position, look_at) -> np.ndarray:
    """`CameraConfig::pose`'s rotation: columns right, down, forward."""
    forward = np.asarray(look_at, float) - np.asarray(position, float)
    norm = np.linalg.norm(forward)
    if norm < 1e-6:
        raise DetectorError("look_at must differ from position (the optical axis has no direction)")
    forward = forward / norm
    up = np.array([1.0, 0.0, 0.0]) if abs(forward[2]) > 0.9 else np.array([0.0, 0.0, 1.0])
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    return np.column_stack([right, down, forward])


def quaternion_to_rotation(q) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if abs(n - 1.0) > 1e-3:
        raise DetectorError(f"orientation {list(q)} is not a unit quaternion [x, y, z, w] (its norm is {n:.4f})")
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotation_to_quaternion(r: np.ndarray) -> list[float]:
    """[x, y, z, w] with w >= 0 (Shepperd's method)."""
    m = np.asarray(r, float)
    t = np.trace(m)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    q = np.array([x, y, z, w])
    q /= np.linalg.norm(q)
    return list(q if q[3] >= 0 else -q)


def rotation_about_z(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _vector(table: dict, key: str, where: str, size: int = 3, default=None) -> np.ndarray:
    value = table.get(key, default)
    if value is None:
        raise DetectorError(f"{where}: {key} is missing")
    if not (isinstance(value, list) and len(value) == size and all(isinstance(v, (int, float)) for v in value)):
        raise DetectorError(f"{where}: {key} = {value!r} is not a list of {size} numbers")
    return np.array(value, dtype=float)


def load_text(path: Path) -> str:
    try:
        return Path(path).read_text()
    except OSError as e:
        raise DetectorError(f"cannot read the workcell file {path}: {e.strerror}") from None


def parse(path: Path) -> dict:
    try:
        return tomllib.loads(load_text(path))
    except tomllib.TOMLDecodeError as e:
        raise DetectorError(f"{path} is not valid TOML: {e}") from None


def base_in_workcell(cell: dict, path: Path) -> Pose:
    """`[robot.base]`: the base frame to the workcell frame."""
    base = cell.get("robot", {}).get("base", {})
    position = _vector(base, "position", f"{path} [robot.base]", default=[0.0, 0.0, 0.0])
    yaw = base.get("yaw_deg", 0.0)
    if not isinstance(yaw, (int, float)):
        raise DetectorError(f"{path} [robot.base]: yaw_deg = {yaw!r} is not a number")
    return Pose(rotation_about_z(yaw), position)


def camera_in_workcell(table: dict, where: str) -> Pose:
    position = _vector(table, "position", where)
    look_at = _vector(table, "look_at", where)
    if "orientation" in table:
        rotation = quaternion_to_rotation(_vector(table, "orientation", where, size=4))
        axis = (look_at - position) / max(np.linalg.norm(look_at - position), 1e-12)
        off = math.degrees(math.acos(float(np.clip(axis @ rotation[:, 2], -1.0, 1.0))))
        if off > LOOK_AT_AGREEMENT_DEG:
            raise DetectorError(
                f"{where}: look_at is {off:.1f} deg off the optical axis of orientation "
                f"(at most {LOOK_AT_AGREEMENT_DEG} deg): fix one, or drop orientation"
            )
    else:
        rotation = look_at_rotation(position, look_at)
    return Pose(rotation, position)


def load_camera(path: Path, name: str) -> Camera:
    """Camera `name` of the workcell file at `path`, or a one-line error."""
    cell = parse(path)
    cameras = cell.get("camera", [])
    if not isinstance(cameras, list):
        raise DetectorError(f"{path}: camera must be an array of tables ([[camera]])")
    names = [c.get("name") for c in cameras if isinstance(c, dict)]
    for table in cameras:
        if isinstance(table, dict) and table.get("name") == name:
            in_workcell = camera_in_workcell(table, f"{path} camera {name!r}")
            in_base = base_in_workcell(cell, path).inverse().compose(in_workcell)
            return Camera(name, in_workcell, in_base)
    raise DetectorError(f"{path} has no camera named {name!r} (it has: {', '.join(map(str, names)) or 'none'})")


def write_camera_pose(path: Path, name: str, in_base: Pose) -> Pose:
    """Writes camera `name`'s calibrated pose (camera to robot base) into the
    workcell file, in the workcell frame: `position`, `orientation`, and a
    `look_at` on the new optical axis at the old look_at's distance, so that
    readers of `look_at` alone see the same axis. Other lines and comments
    stay as they were. Returns the pose in the workcell frame."""
    text = load_text(path)
    cell = parse(path)
    in_workcell = base_in_workcell(cell, path).compose(in_base)
    document = tomlkit.parse(text)
    for table in document.get("camera", []):
        if table.get("name") == name:
            old = camera_in_workcell(dict(table.unwrap()), f"{path} camera {name!r}")
            distance = float(np.linalg.norm(_vector(table.unwrap(), "look_at", name) - old.translation))
            look_at = in_workcell.translation + in_workcell.rotation[:, 2] * max(distance, 0.5)
            table["position"] = [round(float(v), 6) for v in in_workcell.translation]
            table["look_at"] = [round(float(v), 6) for v in look_at]
            table["orientation"] = [round(float(v), 9) for v in rotation_to_quaternion(in_workcell.rotation)]
            Path(path).write_text(tomlkit.dumps(document))
            return in_workcell
    raise DetectorError(f"{path} has no camera named {name!r}")
