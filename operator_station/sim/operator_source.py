"""``synthetic:operator``: the glove as the simulated operator moves it.

Frames come from the synthetic renderer (:class:`~operator_station.sim.source.SyntheticSource`,
real time, 30 fps), but the hand pose is the
:class:`~operator_station.sim.operator.SimulatedOperator`'s, who
watches the remote scene on ``hmi/<robot>/scene`` (what the operator's video would show). The
stream ends when the operator is done with the task; the operator's log (corrections, phases,
time) is written as JSON if a path is given.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from dataclasses import asdict
from pathlib import Path

from operator_station.cameras.base import EndOfStream, Frame
from operator_station.cameras.truth import GloveState
from operator_station.config import StationConfig
from operator_station.sim.operator import SimulatedOperator
from operator_station.sim.source import SyntheticSource
from shared import keys
from shared.messages import ProtocolError, SceneState, decode

log = logging.getLogger("hmi.station.operator")


class OperatorDrivenSource:
    """A frame source whose glove pose is the simulated operator's (module docstring)."""

    def __init__(self, session, robot: str, config: StationConfig, seed: int, log_path: str | None = None):
        self.operator = SimulatedOperator(seed=seed)
        self.log_path = Path(log_path) if log_path else None
        self.rejected = 0
        self._lock = threading.Lock()
        self._source = SyntheticSource("wave", seed=seed, intrinsics=config.camera.color, realtime=True,
                                       pose_input=self._pose)
        self._t0 = time.monotonic()
        self._t_s = 0.0
        self._sub = session.declare_subscriber(keys.scene(robot), self._on_scene)

    def _on_scene(self, sample) -> None:
        try:
            scene = decode(sample.payload.to_bytes(), SceneState)
        except ProtocolError as exc:
            self.rejected += 1
            log.warning("bad scene message dropped (%d so far): %s", self.rejected, exc)
            return
        with self._lock:
            self.operator.observe(time.monotonic() - self._t0, scene)

    def _pose(self, t_s: float) -> GloveState:
        with self._lock:
            self._t_s = t_s
            return self.operator.step(t_s)

    def read(self) -> Frame:
        if self.operator.done:
            self._write_log()
            raise EndOfStream(f"the simulated operator is done after {self._t_s:.1f} s")
        return self._source.read()

    def _write_log(self) -> None:
        if self.log_path is None:
            return
        record = {"done": self.operator.done, "time_s": round(self._t_s, 3), "phase": self.operator.phase,
                  **asdict(self.operator.log)}
        self.log_path.write_text(json.dumps(record, indent=1))

    def close(self) -> None:
        self._sub.undeclare()
        self._source.close()
        if not self.operator.done:
            self._write_log()
