"""The wrist in a colour image: MediaPipe's legacy Pose solution with the
full landmark model (`model_complexity=1`), the one whose model ships inside
the mediapipe 0.10.18 wheel, so nothing is downloaded at run time."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: MediaPipe Pose's landmark indices (the person's own left and right).
WRIST_LANDMARK = {"left": 15, "right": 16}

#: Below this landmark visibility the wrist is taken as unseen.
DEFAULT_MIN_VISIBILITY = 0.5


@dataclass
class Wrist:
    #: Normalised image position (0..1 across the width and height).
    x: float
    y: float
    visibility: float


class WristFinder:
    """One MediaPipe Pose graph. `stream=True` tracks from frame to frame
    (a camera); `False` detects afresh in every image (photographs)."""

    def __init__(self, hand: str = "right", min_visibility: float = DEFAULT_MIN_VISIBILITY, stream: bool = True):
        import mediapipe as mp  # slow to import: only once a finder is made

        self.landmark = WRIST_LANDMARK[hand]
        self.min_visibility = min_visibility
        self.pose = mp.solutions.pose.Pose(
            static_image_mode=not stream,
            model_complexity=1,
            smooth_landmarks=stream,
            enable_segmentation=False,
            min_detection_confidence=0.5,
            min_tracking_confidence=0.5,
        )

    def find(self, rgb: np.ndarray) -> Wrist | None:
        """The wrist in an RGB image (H x W x 3, uint8), or None when no
        person is found or the wrist's visibility is too low."""
        result = self.pose.process(rgb)
        if result.pose_landmarks is None:
            return None
        lm = result.pose_landmarks.landmark[self.landmark]
        if lm.visibility < self.min_visibility:
            return None
        return Wrist(lm.x, lm.y, lm.visibility)

    def close(self):
        self.pose.close()
