"""RGB-D frame sources, the interface every camera implements.

A :class:`Frame` has a capture time, a 480×640×3 BGR colour image and a 480×640 depth
image in metres registered to the colour image (NaN = no reading). Every source has
``read() -> Frame`` (raises :class:`SourceError` with a clear message on failure and
:class:`EndOfStream` at the end) and ``close()``.

Source specs for :func:`operator_station.cameras.factory.open_source`:

``synthetic:<scenario>``  rendered glove with ground truth (``operator_station.sim.source``)
``synthetic:operator``    the simulated operator's glove; needs a Zenoh session (``operator_station.sim.operator_source``)
``replay:<dir>``          a fakenect-format recording directory (``operator_station.cameras.replay``)
``kinect``                Kinect v1 through libfreenect (``operator_station.cameras.kinect``)
``realsense[:SERIAL]``    Intel RealSense D4xx through librealsense (``operator_station.cameras.realsense``)
``realsense-file:PATH``   a RealSense SDK recording (``.db3``) played back by librealsense
``webcam:N``              a webcam (or ``webcam:/dev/videoN``) through OpenCV, colour only (``operator_station.cameras.capture``)
``video:PATH``            a video file through OpenCV, colour only, on the file's time line (same module)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from operator_station.cameras.truth import GloveTruth


class SourceError(RuntimeError):
    """A source that cannot deliver frames; the message says which and why."""


class EndOfStream(Exception):
    """The source has no more frames (end of a recording or scenario)."""


@dataclass
class Frame:
    """One RGB-D frame: ``t_capture_s`` is UNIX time (s) of the capture."""

    index: int
    t_capture_s: float
    color_bgr: np.ndarray
    depth_m: np.ndarray
    truth: GloveTruth | None = None


class FrameSource(Protocol):
    def read(self) -> Frame: ...

    def close(self) -> None: ...


class FramePairer:
    """Pairs a camera's asynchronous colour and depth images into frames.

    A frame is complete when a colour image and a depth image have both arrived since the
    last frame; the newest of each is used (the Kinect streams both at 30 Hz).
    """

    def __init__(self) -> None:
        self.color = None
        self.depth = None

    def push(self, kind: str, image) -> tuple | None:
        """Add a ``"color"`` or ``"depth"`` image; return (color, depth) when a frame is complete."""
        if kind == "color":
            self.color = image
        elif kind == "depth":
            self.depth = image
        else:
            raise ValueError(f"kind: expected 'color' or 'depth', got {kind!r}")
        if self.color is None or self.depth is None:
            return None
        pair, self.color, self.depth = (self.color, self.depth), None, None
        return pair
