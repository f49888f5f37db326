"""The site's real-time runtime: :class:`FixedRateLoop` (``run(body, stop, duration_s)`` calls
``body()`` once per control period) and :class:`SlewedClock`, the controller's clock.

Scheduling: cycle k is released at ``t0 + k·T`` on ``time.perf_counter`` (sleep until the
release). A cycle that ends after the next release is an *overrun* (a deadline miss); when the
loop falls a whole period behind it skips the lost releases instead of bursting commands. The
controller's clock (:class:`SlewedClock`) is UNIX time that never jumps: monotonic, slewed toward
the system clock by at most 1 %.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from typing import Callable

log = logging.getLogger("hmi.site")


class SlewedClock:
    """The controller's clock: UNIX time (comparable with the station's capture stamps) that
    never jumps, so that a step of the system clock never hides a dropout nor fakes one.

    ``clock()`` advances with the monotonic clock and is slewed toward ``wall()`` by at most
    ``max_slew`` (1 %) of the time elapsed, as chrony slews a clock instead of stepping it: it
    follows a wall clock that the system steadily corrects (seen here: ``time.time()`` gaining
    5 ms/s on ``CLOCK_MONOTONIC``), and absorbs a step of the wall clock over 100× its size,
    during which the watchdog's intervals are off by at most 1 %.
    """

    MAX_SLEW = 0.01

    def __init__(self, wall: Callable[[], float] = time.time, monotonic: Callable[[], float] = time.perf_counter,
                 max_slew: float = MAX_SLEW):
        self._wall, self._monotonic, self.max_slew = wall, monotonic, max_slew
        self._last_mono = monotonic()
        self._now = wall()

    def __call__(self) -> float:
        mono = self._monotonic()
        elapsed = max(0.0, mono - self._last_mono)
        self._last_mono = mono
        limit = self.max_slew * elapsed
        self._now += elapsed + min(limit, max(-limit, self._wall() - (self._now + elapsed)))
        return self._now


class FixedRateLoop:
    """Deadline scheduling on ``perf_counter``: ``run(body)`` calls ``body()`` once per period.

    ``rt_priority`` > 0 runs the loop's thread under ``SCHED_FIFO`` at that priority (the real-time
    scheduling of ros2_control's controller manager): the loop then preempts ordinary work on the
    host the moment its period starts, instead of waiting for its share of a busy CPU. Threads
    started before :meth:`run` (Zenoh's, the camera stream's) keep the normal scheduler. It needs
    root, ``CAP_SYS_NICE`` or an ``RLIMIT_RTPRIO`` of at least the priority (systemd:
    ``LimitRTPRIO=``); without it the loop says so and runs under the normal scheduler. The kernel
    keeps 5 % of each second for other tasks (``kernel.sched_rt_runtime_us``).
    """

    def __init__(self, rate_hz: float, rt_priority: int = 0):
        self.period_s = 1.0 / rate_hz
        self.rt_priority = rt_priority
        self.cycles = 0
        self.overruns = 0
        self.skipped = 0

    def _enter_real_time(self) -> None:
        if self.rt_priority <= 0:
            return
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.rt_priority))
            log.info("control loop under SCHED_FIFO, priority %d", self.rt_priority)
        except OSError as exc:  # PermissionError without the privilege
            log.warning("control loop: SCHED_FIFO priority %d refused (%s): needs root, CAP_SYS_NICE or "
                        "RLIMIT_RTPRIO >= %d; running under the normal scheduler",
                        self.rt_priority, exc.strerror or exc, self.rt_priority)
            self.rt_priority = 0

    def run(self, body: Callable[[], None], stop: threading.Event, duration_s: float | None = None) -> None:
        self._enter_real_time()
        period = self.period_s
        start = release = time.perf_counter()
        end_at = None if duration_s is None else start + duration_s
        while not stop.is_set():
            now = time.perf_counter()
            if end_at is not None and now >= end_at:
                break
            if now < release:
                time.sleep(release - now)
            body()
            self.cycles += 1
            release += period
            done = time.perf_counter()
            if done > release:
                self.overruns += 1
                behind = int((done - release) / period)
                if behind:
                    self.skipped += behind
                    release += behind * period
