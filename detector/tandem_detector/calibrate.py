"""A camera's pose from a ChArUco board at a known pose in the robot's base
frame: the board's pose in the camera (OpenCV's ChArUco detector and
`solvePnP`, over several frames), composed with the board's in the base.

The board's frame is OpenCV's: its origin at the outer corner of the first
square, x along the first row, y along the first column, z = x cross y
(into the printed face). A board lying face up on the table with its first
row along the robot's x has `--board-rpy-deg 180,0,0`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from . import DetectorError
from .frames import Intrinsics
from .workcell import Pose, rotation_to_quaternion, quaternion_to_rotation

log = logging.getLogger("tandem_detector")

#: Fewer ChArUco corners than this in a frame and its pose is not used.
MIN_CORNERS = 6
#: A mean reprojection error above this (px) means a bad board or bad intrinsics.
MAX_REPROJECTION_PX = 2.0


@dataclass
class Board:
    squares_x: int
    squares_y: int
    square_m: float
    marker_m: float
    dictionary: str

    def opencv(self) -> cv2.aruco.CharucoBoard:
        try:
            dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        except AttributeError:
            raise DetectorError(f"unknown ArUco dictionary {self.dictionary!r} (e.g. DICT_5X5_100)") from None
        if not (0 < self.marker_m < self.square_m):
            raise DetectorError(f"the marker side ({self.marker_m} m) must be less than the square's ({self.square_m} m)")
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, dictionary)


def rpy_rotation(roll_deg: float, pitch_deg: float, yaw_deg: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), the ROS (REP 103) convention."""
    r, p, y = np.radians([roll_deg, pitch_deg, yaw_deg])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def camera_matrix(intrinsics: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    k = np.array([[intrinsics.fx, 0, intrinsics.ppx], [0, intrinsics.fy, intrinsics.ppy], [0, 0, 1]], dtype=float)
    if intrinsics.model == "none":
        return k, np.zeros(5)
    if intrinsics.model in ("brown_conrady", "modified_brown_conrady"):
        return k, np.array(intrinsics.coeffs, dtype=float)  # k1 k2 p1 p2 k3, OpenCV's order
    raise DetectorError(f"calibration does not handle the {intrinsics.model} distortion model")


def board_in_camera(gray: np.ndarray, board: cv2.aruco.CharucoBoard, k: np.ndarray, dist: np.ndarray):
    """The board's pose in the camera's optical frame and the RMS
    reprojection error (px), or None when too few corners are seen."""
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(gray)
    if ids is None or len(ids) < MIN_CORNERS:
        return None
    object_points, image_points = board.matchImagePoints(corners, ids)
    ok, rvec, tvec = cv2.solvePnP(object_points, image_points, k, dist, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    projected, _ = cv2.projectPoints(object_points, rvec, tvec, k, dist)
    rms = float(np.sqrt(np.mean(np.sum((projected - image_points) ** 2, axis=-1))))
    return Pose(cv2.Rodrigues(rvec)[0], tvec.reshape(3)), rms


def mean_pose(poses: list[Pose]) -> Pose:
    """The mean of close poses: the mean position, and the mean quaternion
    (signs aligned) normalised."""
    quaternions = np.array([rotation_to_quaternion(p.rotation) for p in poses])
    quaternions[quaternions @ quaternions[0] < 0] *= -1
    q = quaternions.mean(axis=0)
    return Pose(quaternion_to_rotation(q / np.linalg.norm(q)), np.mean([p.translation for p in poses], axis=0))


def calibrate(frames, intrinsics: Intrinsics, board: Board, board_in_base: Pose, frames_wanted: int) -> tuple[Pose, float, int]:
    """The camera's pose in the base frame from up to `frames_wanted`
    frames that show the board; with the mean reprojection error and the
    number of frames used."""
    charuco = board.opencv()
    k, dist = camera_matrix(intrinsics)
    poses, errors, seen = [], [], 0
    for frame in frames:
        seen += 1
        found = board_in_camera(cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY), charuco, k, dist)
        if found is not None:
            poses.append(found[0])
            errors.append(found[1])
        if len(poses) >= frames_wanted:
            break
    if not poses:
        raise DetectorError(f"the ChArUco board was not found in any of {seen} frames (at least {MIN_CORNERS} corners)")
    error = float(np.mean(errors))
    if error > MAX_REPROJECTION_PX:
        raise DetectorError(
            f"reprojection error {error:.2f} px (at most {MAX_REPROJECTION_PX}): check the board's size, "
            f"dictionary and the camera's intrinsics"
        )
    camera_in_board = mean_pose(poses).inverse()
    return board_in_base.compose(camera_in_board), error, len(poses)


def render_board(board: Board, board_in_camera_pose: Pose, intrinsics: Intrinsics, px_per_m: float = 4000.0,
                 supersample: int = 4) -> np.ndarray:
    """An RGB image of the board as the camera sees it at that pose
    (pinhole, no distortion), drawn `supersample` times larger and averaged
    down, as a lens and a sensor would: for tests and for checking a setup
    by eye."""
    charuco = board.opencv()
    width_m, height_m = board.squares_x * board.square_m, board.squares_y * board.square_m
    size = (int(round(width_m * px_per_m)), int(round(height_m * px_per_m)))
    flat = charuco.generateImage(size, marginSize=0, borderBits=1)
    # Board image pixel (i, j), its centre at ((i + 0.5) / s, (j + 0.5) / s, 0)
    # on the board, then into the camera.
    scale = np.array([[1 / px_per_m, 0, 0.5 / px_per_m], [0, 1 / px_per_m, 0.5 / px_per_m], [0, 0, 1.0]])
    r, t = board_in_camera_pose.rotation, board_in_camera_pose.translation
    k, _ = camera_matrix(intrinsics)
    # The large image's pixel n * i + (n - 1) / 2 is the small one's pixel i
    # (INTER_AREA averages n x n blocks).
    n = supersample
    enlarge = np.array([[n, 0, (n - 1) / 2], [0, n, (n - 1) / 2], [0, 0, 1.0]])
    homography = enlarge @ k @ np.column_stack([r[:, 0], r[:, 1], t]) @ scale
    large = cv2.warpPerspective(
        flat, homography, (intrinsics.width * n, intrinsics.height * n), flags=cv2.INTER_LINEAR, borderValue=160
    )
    image = cv2.resize(large, (intrinsics.width, intrinsics.height), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
