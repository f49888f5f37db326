"""The station's frame loop: frames from a source → the pipeline → every consumer.

:class:`StationRunner` is a context manager holding what the station opened and the loop:
:meth:`~StationRunner.own` each resource as it is opened (source, recorder, JSONL writer, Zenoh
session, publisher, view: closed in the reverse order, through a :class:`contextlib.ExitStack`,
when the ``with`` block ends), :meth:`~StationRunner.add` each consumer (anything that wants each
(frame, estimate)), then :meth:`~StationRunner.run`. The loop itself logs tracking changes, bad
frames and a status line every few seconds (:class:`StatusLog`), and, with the glove tracker, says
when the glove's colour is hardly ever seen (:class:`GloveColourWatch`).
"""

from __future__ import annotations

import contextlib
import logging
import signal
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Protocol, TypeVar

import numpy as np

from operator_station.cameras.base import EndOfStream, Frame, FrameSource
from operator_station.config import TrackerKind
from operator_station.pipeline import HandEstimate, StationPipeline

log = logging.getLogger("hmi.station")

STATUS_EVERY_S = 5.0
WINDOW_FRAMES = 90
SEEN_BELOW = 0.1

Consumer = Callable[[Frame, HandEstimate], None]


class Closable(Protocol):
    def close(self) -> None: ...


ClosableT = TypeVar("ClosableT", bound=Closable)


@dataclass
class RunStats:
    """What a run did: frames processed, tracked and bad, why it ended, pipeline times (s)."""

    frames: int = 0
    tracked: int = 0
    errors: int = 0
    ended: str = ""
    pipeline_s: list[float] = field(default_factory=list)


class StatusLog:
    """Consumer that logs tracking changes, bad frames and a status line every few seconds."""

    def __init__(self, stats: RunStats) -> None:
        self.stats = stats
        self.tracking = None
        self.last_status = time.monotonic()
        self.frames_then = 0

    def __call__(self, frame: Frame, estimate: HandEstimate) -> None:
        if estimate.error is not None and (self.stats.errors <= 3 or self.stats.errors % 100 == 0):
            log.warning("bad frame (%d so far): %s", self.stats.errors, estimate.error)
        if estimate.tracking != self.tracking:
            log.info("frame %d: tracking %s", estimate.frame, "on" if estimate.tracking else "lost")
            self.tracking = estimate.tracking
        now = time.monotonic()
        if now - self.last_status >= STATUS_EVERY_S:
            recent = self.stats.pipeline_s[-300:]
            log.info("%d frames (%.1f fps), tracking %.0f %%, pipeline median %.2f ms", self.stats.frames,
                     (self.stats.frames - self.frames_then) / (now - self.last_status),
                     100.0 * self.stats.tracked / max(self.stats.frames, 1),
                     1e3 * float(np.median(recent)) if recent else float("nan"))
            self.last_status, self.frames_then = now, self.stats.frames


class GloveColourWatch:
    """Consumer that logs, once, when the tracker found no glove colour (``estimate.camshift_box is
    None``) in all but ``SEEN_BELOW`` of the last ``WINDOW_FRAMES`` frames (3 s at 30 Hz), and again
    only after the glove was seen in most of a window since: a stream whose colours are not what the
    thresholds expect (red and blue swapped by a wrong colour format, a dim or coloured light, a glove
    of other colours) would otherwise say nothing but "tracking 0 %"."""

    def __init__(self, window_frames: int = WINDOW_FRAMES) -> None:
        self.seen: deque[bool] = deque(maxlen=window_frames)
        self.warned = False

    def __call__(self, frame: Frame, estimate: HandEstimate) -> None:
        self.seen.append(estimate.camshift_box is not None)
        if len(self.seen) < self.seen.maxlen:
            return
        seen = sum(self.seen)
        if not self.warned and seen < SEEN_BELOW * len(self.seen):
            what = "no glove colour seen" if seen == 0 else f"glove colour seen in only {seen} of the last"
            log.warning("%s in %d frames: check the colour format and lighting, or calibrate the colours "
                        "(hmi-station --calibrate)", what, len(self.seen))
            self.warned = True
        elif self.warned and seen > len(self.seen) / 2:
            self.warned = False


class StationRunner:
    """The station's resources, consumers and frame loop (module docstring).

    :attr:`stop` ends the loop when set (SIGINT and SIGTERM set it during :meth:`run`); a live
    source retried with back-off waits on it too.
    """

    def __init__(self) -> None:
        self.consumers: list[Consumer] = []
        self.stop = threading.Event()
        self._resources = contextlib.ExitStack()
        self._signals = contextlib.ExitStack()

    def __enter__(self) -> StationRunner:
        return self

    def __exit__(self, *exc_info) -> bool:
        with self._signals:  # the handlers stay until everything is closed: a signal meanwhile only sets stop
            return self._resources.__exit__(*exc_info)

    def own(self, resource: ClosableT) -> ClosableT:
        """Close ``resource`` when the runner closes (before whatever was owned earlier); returns it."""
        self._resources.callback(resource.close)
        return resource

    def add(self, consumer: Consumer) -> None:
        """Give ``consumer`` every (frame, estimate) of the run, in the order consumers were added."""
        self.consumers.append(consumer)

    def run(self, source: FrameSource, pipeline: StationPipeline, max_frames: int | None = None,
            duration_s: float | None = None) -> RunStats:
        """Process frames until the source ends, ``max_frames`` are done, a frame comes ``duration_s``
        or more after the first (capture time), or :attr:`stop` is set.

        Source errors propagate (``SourceError``); each (frame, estimate) goes to every consumer.
        In the main thread, SIGINT and SIGTERM set :attr:`stop` until the runner closes.
        """
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                previous = signal.signal(sig, lambda signum, frame: self.stop.set())
                self._signals.callback(signal.signal, sig, previous)
        stats = RunStats()
        status = StatusLog(stats)
        watches = (status, GloveColourWatch()) if pipeline.config.tracker.kind == TrackerKind.GLOVE else (status,)
        t_first = None
        while not self.stop.is_set():
            if max_frames is not None and stats.frames >= max_frames:
                stats.ended = f"{max_frames} frames done"
                break
            try:
                frame = source.read()
            except EndOfStream as end:
                stats.ended = str(end)
                break
            if t_first is None:
                t_first = frame.t_capture_s
            elif duration_s is not None and frame.t_capture_s - t_first >= duration_s - 1e-6:
                stats.ended = f"{duration_s:g} s done"
                break
            estimate = pipeline.process(frame)
            stats.frames += 1
            stats.tracked += estimate.tracking
            stats.errors += estimate.error is not None
            if "total" in estimate.timings_s:
                stats.pipeline_s.append(estimate.timings_s["total"])
            for consume in (*self.consumers, *watches):
                consume(frame, estimate)
        else:
            stats.ended = "stopped"
        return stats
