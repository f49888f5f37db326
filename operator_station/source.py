"""RGB-D frame sources, one interface (DESIGN §3).

A :class:`Frame` has a capture time, a 480×640×3 BGR colour image and a 480×640 depth
image in metres registered to the colour image (NaN = no reading). Every source has
``read() -> Frame`` (raises :class:`SourceError` with a clear message on failure and
:class:`EndOfStream` at the end) and ``close()``.

Source specs for :func:`open_source`:

``synthetic:<scenario>``  rendered glove with ground truth (``operator_station.synthetic``)
``replay:<dir>``          a fakenect-format recording directory (``operator_station.replay``)
``kinect``                Kinect v1 through libfreenect (``operator_station.kinect``)
``realsense[:SERIAL]``    Intel RealSense D4xx through librealsense (``operator_station.realsense``)
``realsense-file:PATH``   a RealSense SDK recording (``.db3``) played back by librealsense
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from operator_station.config import StationConfig
    from operator_station.synthetic import GloveTruth

SPEC_FORMS = ("synthetic:<scenario>", "replay:<dir>", "kinect", "realsense[:SERIAL]", "realsense-file:<file.db3>")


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


def open_source(spec: str, config: StationConfig, seed: int = 0, realtime: bool = True,
                record_to: str | None = None, duration_s: float | None = None) -> FrameSource:
    """Open the source named by ``spec`` (see module docstring); ``realtime=False`` delivers
    synthetic and replayed frames as fast as they are read; ``record_to`` makes a live RealSense
    record its streams in the SDK's format; ``duration_s`` makes a synthetic scenario last that
    long (default its own 30 s). Raises SourceError."""
    kind, _, arg = spec.partition(":")
    if kind == "synthetic":
        from operator_station import synthetic

        if arg not in synthetic.SCENARIOS:
            raise SourceError(f"source {spec!r}: unknown scenario {arg!r}; "
                              f"scenarios: {', '.join(synthetic.SCENARIOS)}")
        if duration_s is not None and not 0 < duration_s <= synthetic.Scenario.horizon_s:
            raise SourceError(f"source {spec!r}: a synthetic scenario lasts at most {synthetic.Scenario.horizon_s:.0f} s")
        return synthetic.SyntheticSource(arg, seed=seed, intrinsics=config.camera.color, realtime=realtime,
                                         duration_s=duration_s)
    if kind == "replay" and arg:
        from operator_station.replay import ReplaySource

        return ReplaySource(arg, config.camera, realtime=realtime)
    if kind == "kinect" and not arg:
        from operator_station.kinect import KinectSource

        return KinectSource(config.camera)
    if kind == "realsense":
        from operator_station.realsense import RealSenseSource

        return RealSenseSource(serial=arg or None, record_to=record_to)
    if kind == "realsense-file" and arg:
        from operator_station.realsense import RealSenseSource

        return RealSenseSource(path=arg, realtime=realtime)
    raise SourceError(f"bad source {spec!r}; expected one of: {', '.join(SPEC_FORMS)}")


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
