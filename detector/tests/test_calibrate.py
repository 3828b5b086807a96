"""Calibration on a rendered ChArUco board at a known pose recovers the
camera's pose, and writes it into the workcell file."""

from __future__ import annotations

import math
import tomllib

import numpy as np

import sequences
from conftest import detector
from tandem_detector.calibrate import Board, render_board, rpy_rotation
from tandem_detector.frames import Intrinsics
from tandem_detector.workcell import Pose, load_camera


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = (np.trace(a.T @ b) - 1) / 2
    return math.degrees(math.acos(float(np.clip(c, -1, 1))))


def test_a_rendered_board_at_a_known_pose_gives_back_the_camera_pose(tmp_path, cell):
    board = Board(7, 5, 0.06, 0.045, "DICT_5X5_100")
    intrinsics = Intrinsics.from_json(sequences.INTRINSICS, "test")
    # The board face up on the table, its first row along the robot's x.
    board_in_base = Pose(rpy_rotation(180, 0, 0), np.array([0.35, -0.25, 0.0]))
    # The true camera: 0.9 m up, looking down at the board and a little
    # sideways, with a roll that look_at alone could not say.
    centre = board_in_base.apply([0.21, 0.15, 0.0])
    forward = np.array([0.15, -0.1, -1.0])
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.3, 1.0, 0.0])
    right /= np.linalg.norm(right)
    truth = Pose(np.column_stack([right, np.cross(forward, right), forward]), centre - 0.9 * forward)
    board_in_camera = truth.inverse().compose(board_in_base)
    image = render_board(board, board_in_camera, intrinsics)
    replay = sequences.write(tmp_path / "board", [image] * 5)

    result = detector(
        "calibrate", "--camera", "side", "--config", cell, "--replay", replay, "--every-frame",
        "--board", "7x5", "--square-m", "0.06", "--marker-m", "0.045", "--dictionary", "DICT_5X5_100",
        "--board-position", "0.35,-0.25,0.0", "--board-rpy-deg", "180,0,0", "--frames", "5",
    )
    assert result.returncode == 0, result.stderr
    assert "written to" in result.stdout, result.stdout

    found = load_camera(cell, "side").in_base
    error_m = np.linalg.norm(found.translation - truth.translation)
    error_deg = angle_deg(found.rotation, truth.rotation)
    print(f"calibration error: {error_m * 1e3:.2f} mm, {error_deg:.3f} deg")
    assert error_m < 0.005, f"position off by {error_m * 1e3:.1f} mm"
    assert error_deg < 1.0, f"orientation off by {error_deg:.2f} deg"
    # The file keeps its comments and its other cameras, and look_at lies on
    # the new axis, so readers of look_at alone see the same view.
    text = cell.read_text()
    assert "# chance a frame has no detection" in text
    side = next(c for c in tomllib.loads(text)["camera"] if c["name"] == "side")
    axis = np.array(side["look_at"]) - np.array(side["position"])
    assert math.degrees(math.acos(axis @ truth.rotation[:, 2] / np.linalg.norm(axis))) < 1.0
    assert load_camera(cell, "top").in_base.translation.tolist() == [0.55, 0.0, 1.6]


def test_a_frame_without_the_board_is_a_one_line_error(tmp_path, cell):
    replay = sequences.write(tmp_path / "nothing", [sequences.shifted(sequences.photograph("coffee"), 0)] * 3)
    result = detector("calibrate", "--camera", "top", "--config", cell, "--replay", replay, "--every-frame",
                      "--board-position", "0,0,0")
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "tandem-detector: error: the ChArUco board was not found in any of 3 frames (at least 6 corners)"
    ]
