"""Configuration of the markerless hand tracker (``[tracker.hands]`` in ``deploy/station.toml``).

Units in the names (``_m``, ``_px``); the pinch thresholds are ratios of the thumb-tip to
index-tip distance over the palm's size (wrist to middle-finger knuckle), so that they hold for
any hand; the MediaPipe confidences are its own 0–1 scores.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from shared.config import require_choice, require_positive


class Handedness(StrEnum):
    """Which of the operator's hands to follow (the person's own left or right)."""

    ANY = "any"
    LEFT = "left"
    RIGHT = "right"


@dataclass
class HandsConfig:
    """MediaPipe's ``HandLandmarker`` and the palm pose made from its landmarks (``trackers.hands``).

    ``model``: a ``.task`` bundle; empty = the one ``make install`` built
    (``trackers.hands.model.MODEL_PATH``). ``hand``: ``any``, ``left`` or ``right``.
    ``min_detection``, ``min_presence``, ``min_tracking``: MediaPipe's palm-detection,
    hand-presence and landmark-tracking confidences (below them a hand is not reported:
    ``tracking = false``). ``hand_scale``: the operator's hand size over MediaPipe's average hand
    (the PnP path's metric scale: a hand 10 % larger than average seen with 1.0 is placed 10 %
    too near). ``depth_window_px``: side of the window whose median valid depth a palm landmark
    takes; ``max_depth_gap_m``: a landmark whose depth is this far from the palm's median is an
    edge or a hole (the background seen past the hand) and is left out; ``min_depth_points``
    of the five palm landmarks are needed for the depth fit, else the PnP is used. The gripper
    closes below ``pinch_close_below`` and opens above ``pinch_open_above``: the glove's
    40 and 55 mm (``[gripper]``) over a palm of 0.095 m, about the median wrist-to-middle-knuckle
    length of MediaPipe's world landmarks on the real photographs (0.062–0.105 m). ``sigma_lateral_m``, ``sigma_axial_m``: the palm's
    measurement noise the marker filter assumes (estimates of MediaPipe's landmark jitter at
    arm's length: a few pixels; in depth, the PnP's size-based range).
    """

    model: str = ""
    hand: str = Handedness.ANY
    min_detection: float = 0.5
    min_presence: float = 0.5
    min_tracking: float = 0.5
    hand_scale: float = 1.0
    depth_window_px: int = 5
    max_depth_gap_m: float = 0.05
    min_depth_points: int = 3
    pinch_close_below: float = 0.42
    pinch_open_above: float = 0.58
    sigma_lateral_m: float = 0.003
    sigma_axial_m: float = 0.01

    def validate(self) -> None:
        require_choice("hand", self.hand, Handedness)
        for name in ("min_detection", "min_presence", "min_tracking"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name}: expected a score in [0, 1], got {getattr(self, name)}")
        if not 0.5 <= self.hand_scale <= 2.0:
            raise ValueError(f"hand_scale: expected 0.5..2 (your hand over MediaPipe's average), got {self.hand_scale}")
        if not (1 <= self.depth_window_px <= 31 and 3 <= self.min_depth_points <= 5):
            raise ValueError("depth_window_px: expected 1..31; min_depth_points: expected 3..5")
        if not 0.0 < self.pinch_close_below < self.pinch_open_above < 3.0:
            raise ValueError(f"expected 0 < pinch_close_below < pinch_open_above < 3, got "
                             f"{self.pinch_close_below}, {self.pinch_open_above}")
        require_positive(self, "max_depth_gap_m", "sigma_lateral_m", "sigma_axial_m")
