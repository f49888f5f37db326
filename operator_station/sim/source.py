"""The synthetic RGB-D source: frames of a scenario (or of a simulated operator's hand), rendered
with the Kinect v1 sensor model, at 30 fps, with per-frame ground truth."""

from __future__ import annotations

import math
import time
from typing import Callable

from operator_station.cameras.base import EndOfStream, Frame
from operator_station.cameras.truth import GloveState
from operator_station.config import CameraIntrinsics
from operator_station.sim.renderer import GloveRenderer
from operator_station.sim.scenarios import SCENARIOS

FPS = 30.0


class SyntheticSource:
    """Frames of a scenario at 30 fps with ground truth (``Frame.truth``).

    ``pose_input(t_s) -> GloveState`` (e.g. a simulated operator) replaces the scenario's
    motion; the scenario still decides occlusions. ``t_capture_s`` is the UNIX time at which a
    real-time frame is delivered, else ``t0_s + t_s`` with ``t0_s`` the UNIX time at start unless
    given. ``realtime`` paces frames at 30 fps and, like a camera, drops the frames a slow reader
    missed (``dropped`` counts them; ``Frame.index`` skips them).
    The stream ends after ``duration_s`` (default: the scenario's 30 s, or never with a
    ``pose_input``).
    """

    def __init__(self, scenario: str = "wave", seed: int = 0, intrinsics: CameraIntrinsics | None = None,
                 realtime: bool = False, duration_s: float | None = None,
                 pose_input: Callable[[float], GloveState] | None = None, t0_s: float | None = None) -> None:
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; scenarios: {', '.join(SCENARIOS)}")
        self.name = scenario
        self.scenario = SCENARIOS[scenario](seed)
        self.renderer = GloveRenderer(intrinsics, seed)
        self.pose_input = pose_input
        self.realtime = realtime
        if duration_s is None:
            duration_s = math.inf if pose_input is not None else self.scenario.duration_s
        self.duration_s = duration_s
        self.t0_s = time.time() if t0_s is None else t0_s
        self._wall0 = time.monotonic()
        self.index = 0
        self.dropped = 0

    def read(self) -> Frame:
        if self.realtime:
            # a camera runs at 30 Hz whether or not it is read: a reader that fell behind gets the
            # newest frame, the ones in between are dropped (as libfreenect's newest-frame buffers do)
            due = int((time.monotonic() - self._wall0) * FPS)
            if due > self.index:
                self.dropped += due - self.index
                self.index = due
        t_s = self.index / FPS
        if t_s >= self.duration_s:
            raise EndOfStream(f"synthetic:{self.name}: end of the {self.duration_s:g} s scenario")
        if self.realtime:
            delay = self._wall0 + t_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        state = self.pose_input(t_s) if self.pose_input is not None else self.scenario.state(t_s)
        frame = self.renderer.render(state, t_s, self.index, self.scenario.occluded(t_s))
        # In real time the frame is stamped when it is delivered, as a camera driver stamps it
        # (the rendering stands for the exposure and transfer); otherwise on the scenario clock.
        frame.t_capture_s = time.time() if self.realtime else self.t0_s + t_s
        self.index += 1
        return frame

    def close(self) -> None:
        pass

