"""From a wrist pixel to a 3D point: the depth under it and the camera's
intrinsics.

Pixel coordinates follow librealsense: the centre of pixel (i, j) is at
(i, j), so a MediaPipe landmark at normalised x is at `x * width - 0.5`.
"""

from __future__ import annotations

import numpy as np
import pyrealsense2 as rs

#: Half-width of the square patch whose median depth is the wrist's (px):
#: 7 x 7 pixels, about 2 cm at 1.5 m with a 640 x 480 colour stream.
PATCH_RADIUS_PX = 3

#: The share of the patch that must hold a depth reading (0 is "no data" in
#: RealSense depth); fewer, and the wrist is taken as unseen.
MIN_VALID_FRACTION = 0.3


def to_pixel(x_normalised: float, y_normalised: float, width: int, height: int) -> tuple[float, float]:
    """A MediaPipe landmark's normalised image position as a librealsense pixel."""
    return x_normalised * width - 0.5, y_normalised * height - 0.5


def median_depth(depth: np.ndarray, u: float, v: float, depth_scale: float, radius: int = PATCH_RADIUS_PX):
    """The median of the valid depths (m) in the patch around (u, v), or
    None if the pixel is outside the image or too few readings are valid."""
    height, width = depth.shape
    i, j = int(round(u)), int(round(v))
    if not (0 <= i < width and 0 <= j < height):
        return None
    patch = depth[max(j - radius, 0) : j + radius + 1, max(i - radius, 0) : i + radius + 1]
    valid = patch[patch > 0]
    if valid.size < MIN_VALID_FRACTION * (2 * radius + 1) ** 2:
        return None
    return float(np.median(valid)) * depth_scale


def deproject(intrinsics: rs.intrinsics, u: float, v: float, depth_m: float) -> np.ndarray:
    """The point (m, camera optical frame) seen at pixel (u, v) at `depth_m`
    along the optical axis: librealsense's own deprojection, with the
    stream's distortion model."""
    return np.array(rs.rs2_deproject_pixel_to_point(intrinsics, [float(u), float(v)], float(depth_m)), dtype=float)
