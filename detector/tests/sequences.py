"""Synthetic camera input for the tests and the benchmark: real photographs
(scikit-image's, 512 x 512) with a synthetic depth image and known
intrinsics, written in the `--replay` layout (tandem_detector.frames).

MediaPipe's pose detector finds the person of the `camera` photograph as it
is (wrist visibility 0.95), shifted by up to 40 px, or cropped to 480 rows,
but not on a 640 x 480 canvas around it (padded or scaled, it finds no
one): the tests keep the photograph's own size.

Run as a script it writes the moving sequence that the end-to-end test
(tests/ros/) replays: `python sequences.py DIR`.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import skimage.data

WIDTH, HEIGHT = 512, 512
#: The test camera's intrinsics: a 512 x 512 window of a RealSense D435's
#: colour stream, roughly (69 x 42 degrees over 640 x 480 there).
INTRINSICS = {
    "width": WIDTH,
    "height": HEIGHT,
    "fx": 460.0,
    "fy": 460.0,
    "ppx": 254.5,
    "ppy": 257.0,
    "model": "none",
    "coeffs": [0.0, 0.0, 0.0, 0.0, 0.0],
    "depth_scale": 0.001,
}


def photograph(name: str) -> np.ndarray:
    """A scikit-image photograph as 512 x 512 RGB uint8 (`camera` shows a
    person; `coffee` a cup, no one)."""
    image = getattr(skimage.data, name)()
    if image.ndim == 2:
        image = np.stack([image] * 3, axis=-1)
    image = image[..., :3].astype(np.uint8)
    if image.shape[:2] != (HEIGHT, WIDTH):
        image = cv2.resize(image, (WIDTH, HEIGHT), interpolation=cv2.INTER_AREA)
    return image


def shifted(image: np.ndarray, dx: int) -> np.ndarray:
    """The image moved `dx` px to the right, its edge column repeated."""
    move = np.float32([[1, 0, dx], [0, 1, 0]])
    return cv2.warpAffine(image, move, (image.shape[1], image.shape[0]), borderMode=cv2.BORDER_REPLICATE)


def depth_m(u, v):
    """The synthetic scene's depth at pixel (u, v) (m): a plane 1.2 m away,
    tilted so that depth grows by 0.5 mm a pixel to the right."""
    return 1.2 + 0.0005 * np.asarray(u, float) + 0.0 * np.asarray(v, float)


def depth_image() -> np.ndarray:
    u, v = np.meshgrid(np.arange(WIDTH), np.arange(HEIGHT))
    return np.round(depth_m(u, v) / INTRINSICS["depth_scale"]).astype(np.uint16)


def write(directory: Path, frames: list[np.ndarray], rate_hz: float = 30.0, intrinsics: dict | None = None,
          depth: np.ndarray | None = None):
    directory = Path(directory)
    (directory / "color").mkdir(parents=True, exist_ok=True)
    (directory / "depth").mkdir(parents=True, exist_ok=True)
    (directory / "intrinsics.json").write_text(json.dumps(intrinsics or INTRINSICS))
    depth = depth_image() if depth is None else depth
    with (directory / "frames.csv").open("w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["index", "stamp_s"])
        for k, rgb in enumerate(frames):
            name = f"{k:06d}.png"
            cv2.imwrite(str(directory / "color" / name), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(directory / "depth" / name), depth)
            out.writerow([k, f"{1_700_000_000 + k / rate_hz:.6f}"])
    return directory


def moving(directory: Path) -> Path:
    """The photograph of a person sliding a pixel a frame from 25 px left
    to 30 px right and back (3.7 s at 30 Hz): at 1.3 m, about 8 cm/s
    across the view, 15 cm end to end. (MediaPipe's detector finds the
    person from scratch at most of these shifts, its tracker at all.)"""
    there = [shifted(photograph("camera"), dx) for dx in range(-25, 31)]
    return write(directory, there + there[::-1])


if __name__ == "__main__":
    moving(Path(sys.argv[1]))
