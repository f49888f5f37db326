"""The site's mode machine: :class:`ModeMachine`, the only writer of the mode
(:class:`shared.messages.Mode`: ``TRACK``, ``HOLD``, ``ESTOP``, ``FAULT``). ``update`` runs once per
cycle with what :class:`robot_site.intake.link.HandLink` admitted and the driver's fault;
``fault`` is the event of a later stage of the cycle failing (the limit guard, Ruckig) or of the
cycle itself raising. Its transitions (``docs/design.md`` §3):

* ``TRACK → HOLD`` when no fresh sample came for ``timeout_s`` (default 0.150 s, about 4 frames
  at 30 Hz), a sample says ``tracking = false``, or the station's liveliness token is gone (a
  station must declare ``hmi/<robot>/alive/station``: without it the site never tracks).
  In HOLD the controller freezes the desired pose at the last commanded pose and brings the arm
  to a jerk-limited stop.
* ``HOLD → TRACK`` after ``resume_samples`` consecutive fresh samples (default 3) with the station
  alive; the controller re-references the hand (the first sample after a gap gives a zero
  twist), so the arm never jumps toward where the hand went meanwhile.
* ``EStop(engage=True)`` → ``ESTOP``, latched until an ``EStop(engage=False)``, then ``HOLD``.
* ``FAULT`` (driver fault, a command that failed its limit check) latches until an authorised
  recovery request succeeds (:meth:`ModeMachine.recovered`: to ``HOLD``, or to ``ESTOP`` if an
  e-stop was engaged meanwhile and not released; ``TRACK`` again after fresh samples), or the site
  restarts. A refused request leaves FAULT, its reason added (:meth:`ModeMachine.recovery_refused`).

It is a dropout watchdog: the timeout, ``tracking = false`` and the lost liveliness all hold.
"""

from __future__ import annotations

import logging

from robot_site.config import LinkConfig
from shared.messages import EStop, HandSample, Mode

log = logging.getLogger(__name__)


class ModeMachine:
    """``update(now_s, sample, station_alive, estop, driver_fault) -> mode`` once per control
    cycle, ``fault(reason)`` on a failure, ``recovered`` / ``recovery_under_way`` /
    ``recovery_refused`` for a recovery request; nothing else assigns ``mode`` and ``reason``."""

    def __init__(self, config: LinkConfig | None = None):
        self.config = config or LinkConfig()
        self.mode = Mode.HOLD
        self.reason = "waiting for hand samples"
        self._last_fresh_s: float | None = None
        self._fresh = 0
        #: why the site faulted (kept while a refused recovery adds its reason)
        self._fault_reason = ""
        #: the reason of an e-stop engaged and not released, whatever the mode (None: none)
        self._estopped: str | None = None

    def _stop(self, mode: Mode, reason: str) -> None:
        self._fresh = 0
        if self.mode != mode:
            log.warning("%s -> %s: %s", self.mode, mode, reason)
        self.mode, self.reason = mode, reason

    def fault(self, reason: str) -> None:
        """Latch FAULT (until a recovery or a restart)."""
        if self.mode != Mode.FAULT:  # the first reason is kept
            log.error("%s -> FAULT: %s", self.mode, reason)
            self.mode, self.reason, self._fault_reason = Mode.FAULT, reason, reason

    def recovered(self, source: str) -> Mode:
        """FAULT cleared by ``source``'s request: HOLD (ESTOP if an e-stop is still engaged)."""
        mode = Mode.ESTOP if self._estopped is not None else Mode.HOLD
        reason = self._estopped if self._estopped is not None else f"recovered from FAULT by {source}"
        log.warning("FAULT -> %s: recovery by %s (the fault was: %s)", mode, source, self._fault_reason)
        self.mode, self.reason, self._fresh, self._last_fresh_s = mode, reason, 0, None
        return mode

    def recovery_under_way(self, source: str) -> None:
        """FAULT stays while the driver clears its fault for ``source``: the reason says so."""
        self.reason = f"{self._fault_reason}; recovery by {source} under way"

    def recovery_refused(self, source: str, why: str) -> None:
        """FAULT stays: the reason says why ``source``'s recovery was refused."""
        log.error("recovery by %s refused: %s (the fault: %s)", source, why, self._fault_reason)
        self.reason = f"{self._fault_reason}; recovery by {source} refused: {why}"

    def update(self, now_s: float, sample: HandSample | None = None, station_alive: bool = True,
               estop: EStop | None = None, driver_fault: str | None = None) -> Mode:
        """The mode of this cycle from its events: a ``driver_fault`` (the driver's reason)
        latches FAULT, then the e-stop, the dropout timeout, the sample and the liveliness."""
        if driver_fault is not None:
            self.fault(f"driver: {driver_fault}")
        if estop is not None:  # kept in FAULT too: a recovery goes to ESTOP while one is engaged
            reason = f"e-stop by {estop.source}" + (f": {estop.reason}" if estop.reason else "")
            self._estopped = reason if estop.engage else None
        if self.mode == Mode.FAULT:
            return Mode.FAULT
        if estop is not None:
            if estop.engage:
                self._stop(Mode.ESTOP, self._estopped)
            elif self.mode == Mode.ESTOP:
                log.warning("ESTOP -> HOLD: released by %s", estop.source)
                self.mode, self.reason, self._fresh = Mode.HOLD, f"e-stop released by {estop.source}", 0
        if self.mode == Mode.ESTOP:
            return Mode.ESTOP
        cfg = self.config
        if self._last_fresh_s is not None and now_s - self._last_fresh_s > cfg.timeout_s:
            self._stop(Mode.HOLD, f"no fresh hand sample for {1e3 * cfg.timeout_s:.0f} ms")
        if sample is not None:
            if sample.tracking:
                self._last_fresh_s = now_s
                self._fresh += 1
            else:
                self._stop(Mode.HOLD, "hand not tracked by the station")
        if not station_alive:
            self._stop(Mode.HOLD, "no station liveliness token")
        if self.mode == Mode.HOLD and self._fresh >= cfg.resume_samples:
            log.info("HOLD -> TRACK after %d fresh samples", self._fresh)
            self.mode, self.reason = Mode.TRACK, "tracking"
        return self.mode
