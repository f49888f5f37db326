"""A live camera that may go away mid-stream: report it, say "no hand", retry.

:class:`RetryingSource` wraps a source factory. Opening it the first time may fail as before (no
Kinect plugged in: ``SourceError``, the station exits 2). Once it streams, a ``SourceError`` from
``read`` (unplugged, no frames for the driver's timeout) does not end the station:

1. it is logged as an error (what the camera said), the source is closed, and every
   ``on_outage`` listener is called with the reason -- the station's :class:`NotTrackingReporter`
   publishes a ``tracking = false`` sample, so the site holds at once instead of waiting for
   its sample timeout;
2. the factory is retried with exponential back-off (``initial_s`` = 0.1 s, doubling, at most
   ``max_s`` = 2 s); each failed attempt is logged and reported to the listeners again;
3. when the camera is back, frames continue: their ``index`` keeps counting across the outage
   and the pipeline re-detects the glove (the site resumes after its fresh samples, re-referenced).

``stop`` (the station's SIGINT/SIGTERM event) ends a wait: ``read`` then raises ``EndOfStream``.
Only live cameras (``LIVE_SOURCES``) are wrapped: a recording that breaks mid-way is bad input
and still ends the station with a message naming the file.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from typing import Callable

import numpy as np

from operator_station.pipeline import HandEstimate
from operator_station.cameras.base import EndOfStream, Frame, FrameSource, SourceError

log = logging.getLogger("hmi.station.source")

LIVE_SOURCES = ("kinect", "realsense", "webcam")


class RetryingSource:
    """``read() -> Frame`` through outages of the source ``open_source()`` makes (module docstring)."""

    def __init__(self, open_source: Callable[[], FrameSource], stop: threading.Event | None = None,
                 initial_s: float = 0.1, max_s: float = 2.0) -> None:
        self._open = open_source
        self.stop = stop or threading.Event()
        self.initial_s, self.max_s = initial_s, max_s
        self.on_outage: list[Callable[[str], None]] = []
        self.outages = 0
        self._index = 0
        self.source: FrameSource | None = open_source()

    def read(self) -> Frame:
        while True:
            if self.source is None:
                self._reopen()
            try:
                frame = self.source.read()
            except SourceError as exc:
                self.outages += 1
                log.error("camera lost (outage %d): %s; publishing tracking = false and retrying", self.outages, exc)
                self._close_source()
                self._report(str(exc))
                continue
            frame.index, self._index = self._index, self._index + 1
            return frame

    def _reopen(self) -> None:
        """Open the source again, waiting with back-off between attempts; EndOfStream on ``stop``."""
        t0, delay, attempt = time.monotonic(), self.initial_s, 0
        while True:
            if self.stop.wait(delay):
                raise EndOfStream("stopped while the camera was away")
            attempt += 1
            try:
                self.source = self._open()
            except SourceError as exc:
                delay = min(2.0 * delay, self.max_s)
                log.warning("camera still away (attempt %d): %s; next attempt in %.1f s", attempt, exc, delay)
                self._report(str(exc))
                continue
            log.info("camera back after %.1f s (%d attempts)", time.monotonic() - t0, attempt)
            return

    def _report(self, reason: str) -> None:
        for listener in self.on_outage:
            listener(reason)

    def _close_source(self) -> None:
        source, self.source = self.source, None
        try:
            source.close()
        except Exception:  # a vanished device may fail to close; it is gone either way
            log.exception("closing the lost camera failed")

    def close(self) -> None:
        if self.source is not None:
            self._close_source()


#: what the station says before it has seen a hand: not tracking, at the console origin
NO_HAND = HandEstimate(frame=0, t_capture_s=0.0, tracking=False, markers_m=np.zeros((3, 3)), position_m=np.zeros(3),
                       R=np.eye(3), orientation_wxyz=np.array([1.0, 0.0, 0.0, 0.0]), grip_closed=False, aperture_m=0.0)


class NotTrackingReporter:
    """A station consumer (it remembers the last estimate) and an outage listener: ``report``
    publishes that estimate with ``tracking = false``, captured now."""

    def __init__(self, publish: Callable[[HandEstimate], object]) -> None:
        self.publish = publish
        self.last = NO_HAND
        self.reported = 0

    def __call__(self, frame: Frame, estimate: HandEstimate) -> None:
        self.last = estimate

    def report(self, reason: str) -> None:
        self.publish(dataclasses.replace(self.last, tracking=False, t_capture_s=time.time(), error=reason))
        self.reported += 1
