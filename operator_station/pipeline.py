"""The operator station's per-frame pipeline: frame check → the configured tracker.

``StationPipeline(config).process(frame) -> HandEstimate`` is the one entry point. The tracker
is the one ``[tracker] kind`` names (:func:`operator_station.trackers.make_tracker`): ``glove``,
the paper's CamShift → markers → filter → pose (``trackers.glove``), or ``hands``, MediaPipe's
hand landmarks → palm pose → filter (``trackers.hands``). A frame that cannot be used (wrong
size or type, non-finite or non-advancing time) gives an estimate with ``tracking = False``
and ``error`` saying why, the tracker's last pose held. Every numeric field of an estimate is
finite: while not tracking, the last pose is held (identity at the origin before the first one).
``timings_s`` has each of the tracker's ``stages`` and ``total`` (s).
"""

from __future__ import annotations

import time

from operator_station.cameras.base import Frame
from operator_station.config import StationConfig
from operator_station.estimate import HandEstimate, check_frame, to_message, valid_time
from operator_station.trackers.factory import make_tracker

__all__ = ["HandEstimate", "StationPipeline", "check_frame", "to_message"]


class StationPipeline:
    """Checks each frame and hands it to the configured tracker."""

    def __init__(self, config: StationConfig) -> None:
        self.config = config
        self.intr = config.camera.color
        self.tracker = make_tracker(config)
        self.stages: tuple[str, ...] = self.tracker.stages
        self._last_t: float | None = None

    def process(self, frame: Frame) -> HandEstimate:
        t0 = time.perf_counter()
        error = check_frame(frame, self.intr.width, self.intr.height)
        if error is None and self._last_t is not None and frame.t_capture_s <= self._last_t:
            error = f"frame {frame.index}: capture time {frame.t_capture_s} does not advance"
        if error is not None:
            return self._held(frame, error)
        self._last_t = frame.t_capture_s
        estimate = self.tracker.track(frame)
        estimate.timings_s["total"] = time.perf_counter() - t0
        return estimate

    def close(self) -> None:
        self.tracker.close()

    def _held(self, frame: Frame, error: str) -> HandEstimate:
        """Not tracking, the last pose held, for a frame that cannot be used."""
        t = frame.t_capture_s if valid_time(frame.t_capture_s) else (self._last_t or 0.0)
        index = frame.index if isinstance(frame.index, int) and frame.index >= 0 else 0
        estimate = self.tracker.held(index, t)
        estimate.error = error
        return estimate
