"""One cycle of the running site: :meth:`SiteCycle.step`, what ``hmi-site``'s fixed-rate loop
(:class:`~robot_site.control.runtime.FixedRateLoop`) calls once per control period.

A cycle reads the controller's clock, takes what the link admitted since the last cycle (its
``intake()``: the newest hand sample, the station's liveliness, the oldest pending e-stop and
recovery request) and runs
:meth:`SiteController.step <robot_site.control.controller.SiteController.step>` on it. A step that raises
(a bug, a driver's I/O error) latches FAULT: no further command, the reason in the telemetry and
the log; the site keeps running and reporting. The site never dies of its own reporting: a
telemetry put, a scene snapshot or a ``--jsonl`` write that raises is logged (the first three,
then every hundredth) and counted in ``report_errors`` (in the counters and the final log line),
and the loop goes on; a ``--jsonl`` file that fails to write is given up.

Telemetry goes out every ``rate_hz / telemetry_rate_hz`` cycles and at once on every mode change
(an e-stop shows in the telemetry within one control period): ``RobotState`` and, with a
simulated world, ``SceneState`` on their publishers, a snapshot to the simulated camera's stream,
and one line to the ``--jsonl`` file (``{"state": {...}, "scene": {...}, "counters": {...}}``,
:meth:`SiteCycle.counters`).
"""

from __future__ import annotations

import json
import logging
from typing import Callable, TextIO

from robot_site.camera.stream import SimulatedFrames
from robot_site.control.controller import SiteController
from robot_site.control.runtime import FixedRateLoop
from robot_site.intake.link import HandLink
from robot_site.site import Site
from shared.messages import Mode, RobotState, SceneState, to_dict

log = logging.getLogger("hmi.site")


def telemetry_line(state: RobotState, scene: SceneState | None, counters: dict) -> str:
    """One ``--jsonl`` line (without the newline)."""
    doc = {"state": to_dict(state)}
    if scene is not None:
        doc["scene"] = to_dict(scene)
    doc["counters"] = counters
    return json.dumps(doc)


class SiteCycle:
    """``step()`` once per control period (module docstring).

    ``clock()`` is the controller's time (UNIX s, :class:`~robot_site.control.runtime.SlewedClock`);
    ``site`` what the controller steps (its driver's counters and its simulated world's scene are
    reported; no world: no scene); ``loop`` the loop that runs the cycle (its counters are reported); ``state_out`` / ``scene_out`` publishers (``put(bytes)``);
    ``sim_frames`` the simulated camera's stream (None: none); ``jsonl`` the telemetry log.
    """

    def __init__(self, controller: SiteController, site: Site, link: HandLink, loop: FixedRateLoop,
                 clock: Callable[[], float], state_out, scene_out,
                 telemetry_every: int, sim_frames: SimulatedFrames | None = None, jsonl: TextIO | None = None):
        self.controller, self.link, self.loop, self.world = controller, link, loop, site.world
        self._driver = site.driver
        self._clock = clock
        self._state_out, self._scene_out, self._sim_frames = state_out, scene_out, sim_frames
        self._telemetry_every = telemetry_every
        self._jsonl = jsonl
        self._reported_mode: Mode | None = None
        #: telemetry reports that raised (module docstring)
        self.report_errors = 0
        #: sequence number of the next telemetry message
        self.seq = 0

    def step(self) -> None:
        now = self._clock()
        controller, link = self.controller, self.link
        try:
            mode = controller.step(now, *link.intake()).mode
        except Exception as exc:  # the arm stops (FAULT), the site stays up and says why
            if controller.mode != Mode.FAULT:
                log.exception("control cycle failed")
            controller.fault(f"control cycle failed: {type(exc).__name__}: {exc}")
            mode = Mode.FAULT
        if self.loop.cycles % self._telemetry_every == 0 or mode != self._reported_mode:
            self._reported_mode = mode  # a mode change is reported at once
            try:
                self._report(now)
            except Exception as exc:  # a publisher, the world's snapshot, the camera's frames
                self._report_failed(exc)

    def _report_failed(self, exc: Exception) -> None:
        self.report_errors += 1
        if self.report_errors <= 3 or self.report_errors % 100 == 0:
            log.error("telemetry report #%d failed: %s: %s; the loop goes on", self.report_errors,
                      type(exc).__name__, exc)

    def _report(self, now: float) -> None:
        """Send one report to every sink; a sink that raises is counted and the others still get it."""
        state = self.controller.state_message(self.seq, now, self.loop.overruns, self.link.rejected)
        scene = self.world.scene(self.seq, now) if self.world is not None else None
        self.seq += 1
        sinks = [(self._state_out.put, state.encode())]
        if scene is not None:
            sinks.append((self._scene_out.put, scene.encode()))
        if self._sim_frames is not None:
            sinks.append((lambda args: self._sim_frames.offer(*args), (now, self.world)))
        if self._jsonl is not None:
            sinks.append((self._write_jsonl, telemetry_line(state, scene, self.counters()) + "\n"))
        for send, payload in sinks:
            try:
                send(payload)
            except Exception as exc:  # a publisher, the camera's frames, the --jsonl file
                self._report_failed(exc)

    def _write_jsonl(self, line: str) -> None:
        try:
            self._jsonl.write(line)
        except (OSError, ValueError):  # ValueError: the file was closed under it
            log.error("telemetry log %s: no longer written", getattr(self._jsonl, "name", "--jsonl"))
            self._jsonl = None
            raise

    def counters(self) -> dict:
        """The site's own counters: loop cycles, overruns and skipped cycles, the link's
        (:meth:`HandLink.counters`), driver commands and limit violations."""
        loop, driver = self.loop, self._driver
        return {"cycles": loop.cycles, "overruns": loop.overruns, "skipped": loop.skipped, **self.link.counters(),
                "commands": driver.commands, "violations": driver.violations, "report_errors": self.report_errors,
                "recoveries": self.controller.recoveries, "refused_recoveries": self.controller.refused_recoveries}

    def close(self) -> None:
        """Close the telemetry log (unless writing it failed: it was given up then)."""
        if self._jsonl is not None:
            self._jsonl.close()
            self._jsonl = None
