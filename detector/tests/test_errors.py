"""Bad input: each a one-line error naming the fix, exit status 2, never a
traceback."""

from __future__ import annotations

import json

import sequences
from conftest import detector


def one_line(result) -> str:
    assert result.returncode == 2, (result.returncode, result.stderr)
    assert "Traceback" not in result.stderr, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("tandem-detector: error: "), lines[0]
    return lines[0]


def test_a_missing_camera(cell):
    line = one_line(detector("--camera", "top", "--config", cell, "--serial", "123456789012"))
    assert "no RealSense camera with serial 123456789012 is connected (connected: none)" in line


def test_a_camera_the_workcell_does_not_have(cell, tmp_path):
    replay = sequences.write(tmp_path / "r", [sequences.shifted(sequences.photograph("camera"), 0)])
    line = one_line(detector("--camera", "front", "--config", cell, "--replay", replay))
    assert "has no camera named 'front' (it has: top, side)" in line


def test_a_malformed_workcell(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[[camera]]\nname = \"top\"\nposition = [0.5, 0.0\n")
    line = one_line(detector("--camera", "top", "--config", bad, "--serial", "1"))
    assert "is not valid TOML" in line
    bad.write_text("[[camera]]\nname = \"top\"\nposition = [0.5, 0.0]\nlook_at = [0, 0, 0]\n")
    assert "position = [0.5, 0.0] is not a list of 3 numbers" in one_line(
        detector("--camera", "top", "--config", bad, "--serial", "1")
    )
    assert "cannot read the workcell file" in one_line(
        detector("--camera", "top", "--config", tmp_path / "none.toml", "--serial", "1")
    )


def test_intrinsics_that_do_not_match_the_frames(cell, tmp_path):
    wrong = dict(sequences.INTRINSICS, width=1280, height=720)
    replay = sequences.write(tmp_path / "r", [sequences.shifted(sequences.photograph("camera"), 0)], intrinsics=wrong)
    line = one_line(detector("--camera", "top", "--config", cell, "--replay", replay))
    assert "000000.png is 512x512 but intrinsics.json says 1280x720" in line
    (replay / "intrinsics.json").write_text(json.dumps({"width": 640}))
    assert "not a camera's intrinsics" in one_line(detector("--camera", "top", "--config", cell, "--replay", replay))
