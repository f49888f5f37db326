"""MediaPipe's ``HandLandmarker`` (Tasks API, VIDEO mode): one hand's 21 landmarks per frame.

VIDEO mode tracks: the palm detector runs only while no hand is followed, and the landmark
model otherwise runs on the region the last landmarks give. MediaPipe's handedness assumes a
mirrored (selfie) image; the station's cameras are not mirrored, so its "Left" is the person's
right hand, and :class:`Landmarker` reports the person's own hand.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from operator_station.trackers.hands.config import Handedness, HandsConfig

PIP_HINT = "pip install 'mediapipe>=1.2.2,<2' (or: make install)"
#: MediaPipe's label on an unmirrored image → the person's own hand
_PERSON = {"Left": Handedness.RIGHT, "Right": Handedness.LEFT}


def mediapipe_problem() -> str | None:
    """Why MediaPipe's hand landmarker cannot be used here, or None if it can."""
    try:
        from mediapipe.tasks.python import vision  # noqa: F401
    except ImportError as exc:
        return f"the hands tracker needs MediaPipe ({exc}): {PIP_HINT}"
    return None


@dataclass
class Landmarks:
    """One hand: ``image_px`` (21×2 pixels), ``world_m`` (21×3 metres about the hand's centre),
    ``hand`` (the person's left or right) and MediaPipe's handedness ``score`` (0–1)."""

    image_px: np.ndarray
    world_m: np.ndarray
    hand: Handedness
    score: float


class Landmarker:
    """``detect(color_bgr, t_s)`` → the configured hand's :class:`Landmarks`, or None."""

    def __init__(self, config: HandsConfig, model: Path) -> None:
        os.environ.setdefault("GLOG_minloglevel", "2")  # MediaPipe's C++ start-up chatter
        import mediapipe as mp
        from mediapipe.tasks.python import BaseOptions, vision

        self._image = lambda rgb: mp.Image(image_format=mp.ImageFormat.SRGB, data=rgb)
        self.config = config
        options = vision.HandLandmarkerOptions(
            base_options=BaseOptions(model_asset_path=str(model)), running_mode=vision.RunningMode.VIDEO,
            num_hands=1 if config.hand == Handedness.ANY else 2,
            min_hand_detection_confidence=config.min_detection, min_hand_presence_confidence=config.min_presence,
            min_tracking_confidence=config.min_tracking)
        self._landmarker = vision.HandLandmarker.create_from_options(options)
        self._last_ms = -1

    def detect(self, color_bgr: np.ndarray, t_s: float) -> Landmarks | None:
        t_ms = max(int(round(t_s * 1e3)), self._last_ms + 1)  # VIDEO mode wants rising integer milliseconds
        self._last_ms = t_ms
        h, w = color_bgr.shape[:2]
        result = self._landmarker.detect_for_video(self._image(cv2.cvtColor(color_bgr, cv2.COLOR_BGR2RGB)), t_ms)
        for image, world, categories in zip(result.hand_landmarks, result.hand_world_landmarks, result.handedness):
            hand = _PERSON.get(categories[0].category_name, Handedness.ANY)
            if self.config.hand in (Handedness.ANY, hand):
                return Landmarks(np.array([[p.x * w, p.y * h] for p in image]),
                                 np.array([[p.x, p.y, p.z] for p in world]), hand, float(categories[0].score))
        return None

    def close(self) -> None:
        self._landmarker.close()
