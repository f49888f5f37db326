"""The camera factory: a source spec (``operator_station.cameras.base``) → an open source.

Each implementation is imported only when its spec is opened, so that a station with a Kinect
never loads librealsense and the other way round. ``synthetic:operator`` (the simulated operator
of :mod:`operator_station.sim`) watches the remote scene: it is the one source that needs a Zenoh
session (:func:`needs_session`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from operator_station.cameras.base import FrameSource, SourceError

if TYPE_CHECKING:
    from operator_station.config import StationConfig

SPEC_FORMS = ("synthetic:<scenario>", "replay:<dir>", "kinect", "realsense[:SERIAL]", "realsense-file:<file.db3>",
              "webcam:<N or /dev/videoN>", "video:<file>")
#: sources without depth: only the hands tracker can use them
COLOUR_ONLY = ("webcam", "video")
OPERATOR_SPEC = "synthetic:operator"


def needs_session(spec: str) -> bool:
    """Whether the source ``spec`` needs a Zenoh session (the simulated operator watches the scene)."""
    return spec == OPERATOR_SPEC


def open_source(spec: str, config: StationConfig, seed: int = 0, realtime: bool = True,
                record_to: str | None = None, duration_s: float | None = None, session=None,
                operator_log: str | None = None) -> FrameSource:
    """Open the source named by ``spec`` (see module docstring); ``realtime=False`` delivers
    synthetic and replayed frames as fast as they are read; ``record_to`` makes a live RealSense
    record its streams in the SDK's format; ``duration_s`` makes a synthetic scenario last that
    long (default its own 30 s). ``synthetic:operator`` runs in real time until the simulated
    operator is done, watching ``hmi/<config.robot>/scene`` on ``session`` and writing its log to
    ``operator_log`` (JSON) if given. Raises SourceError."""
    kind, _, arg = spec.partition(":")
    if spec == OPERATOR_SPEC:
        if session is None:
            raise SourceError(f"source {spec!r} watches the remote scene over Zenoh: it needs a session")
        from operator_station.sim.operator_source import OperatorDrivenSource

        return OperatorDrivenSource(session, config.robot, config, seed, operator_log)
    if kind == "synthetic":
        from operator_station.sim.scenarios import SCENARIOS, Scenario
        from operator_station.sim.source import SyntheticSource

        if arg not in SCENARIOS:
            raise SourceError(f"source {spec!r}: unknown scenario {arg!r}; scenarios: {', '.join(SCENARIOS)}")
        if duration_s is not None and not 0 < duration_s <= Scenario.horizon_s:
            raise SourceError(f"source {spec!r}: a synthetic scenario lasts at most {Scenario.horizon_s:.0f} s")
        return SyntheticSource(arg, seed=seed, intrinsics=config.camera.color, realtime=realtime,
                               duration_s=duration_s)
    if kind == "replay" and arg:
        from operator_station.cameras.replay import ReplaySource

        return ReplaySource(arg, config.camera, realtime=realtime)
    if kind == "kinect" and not arg:
        from operator_station.cameras.kinect import KinectSource

        return KinectSource(config.camera)
    if kind == "realsense":
        from operator_station.cameras.realsense import RealSenseSource

        return RealSenseSource(serial=arg or None, record_to=record_to)
    if kind == "realsense-file" and arg:
        from operator_station.cameras.realsense import RealSenseSource

        return RealSenseSource(path=arg, realtime=realtime)
    if kind == "webcam" and arg:
        from operator_station.cameras.capture import open_webcam

        return open_webcam(arg)
    if kind == "video" and arg:
        from operator_station.cameras.capture import open_video

        return open_video(arg, realtime=realtime)
    raise SourceError(f"bad source {spec!r}; expected one of: {', '.join(SPEC_FORMS)}")
