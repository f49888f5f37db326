"""What the station estimates for one frame (:class:`HandEstimate`), whichever tracker made it,
and its wire message (:func:`to_message`); :func:`check_frame` says why a frame cannot be used."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np

from operator_station.cameras.base import Frame
from operator_station.tracker import RotatedRect
from shared import messages

#: the rows of every markers array (``HandEstimate.markers_m``, the filters', the detector's)
PALM, THUMB, INDEX = 0, 1, 2


@dataclass
class HandEstimate:
    """The station's estimate for one frame (console frame, metres).

    ``markers_m`` rows palm, thumb, index; ``position_m`` the palm (hand origin); ``R``
    hand → console rotation, ``orientation_wxyz`` the same as a quaternion; ``detected``
    which markers were found in this frame. Diagnostics for an operator view:
    ``camshift_box`` (the glove's rotated rectangle, pixels), ``marker_pixels`` (3×2, NaN where
    not detected), ``landmarks_px`` (the bare hand's 21 MediaPipe landmarks, pixels, 21×2),
    ``timings_s`` per stage and ``total``, ``error`` for an unusable frame.
    """

    frame: int
    t_capture_s: float
    tracking: bool
    markers_m: np.ndarray
    position_m: np.ndarray
    R: np.ndarray
    orientation_wxyz: np.ndarray
    grip_closed: bool
    aperture_m: float
    detected: np.ndarray = field(default_factory=lambda: np.zeros(3, bool))
    camshift_box: RotatedRect | None = None
    marker_pixels: np.ndarray = field(default_factory=lambda: np.full((3, 2), np.nan))
    landmarks_px: np.ndarray | None = None
    timings_s: dict[str, float] = field(default_factory=dict)
    error: str | None = None


def check_frame(frame: Frame, width: int, height: int) -> str | None:
    """Why ``frame`` cannot be processed, or None if it can."""
    color, depth = frame.color_bgr, frame.depth_m
    if not isinstance(color, np.ndarray) or color.shape != (height, width, 3) or color.dtype != np.uint8:
        got = f"{getattr(color, 'shape', None)} {getattr(color, 'dtype', type(color).__name__)}"
        return f"frame {frame.index}: colour image is {got}, expected ({height}, {width}, 3) uint8"
    if (not isinstance(depth, np.ndarray) or depth.shape != (height, width)
            or depth.dtype not in (np.float32, np.float64)):
        got = f"{getattr(depth, 'shape', None)} {getattr(depth, 'dtype', type(depth).__name__)}"
        return f"frame {frame.index}: depth image is {got}, expected ({height}, {width}) float32 metres"
    if not valid_time(frame.t_capture_s):
        return f"frame {frame.index}: capture time {frame.t_capture_s!r} is not a finite time ≥ 0"
    return None


def valid_time(t) -> bool:
    return isinstance(t, numbers.Real) and math.isfinite(t) and t >= 0


def to_message(estimate: HandEstimate, seq: int = 0, t: float = 0.0) -> messages.HandSample:
    """The wire ``HandSample`` of an estimate; ``seq`` and the stamp time ``t`` are the publisher's
    (:meth:`operator_station.publisher.HandPublisher.publish` sets them)."""
    return messages.HandSample(
        seq=seq, t=t, t_capture=estimate.t_capture_s, frame=estimate.frame, tracking=estimate.tracking,
        position_m=tuple(estimate.position_m), orientation_wxyz=tuple(estimate.orientation_wxyz),
        grip_closed=estimate.grip_closed, aperture_m=min(max(estimate.aperture_m, 0.0), 1.0),
        markers_m=tuple(tuple(p) for p in estimate.markers_m))
