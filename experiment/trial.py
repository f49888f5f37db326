"""One pick-and-place trial (paper §6.1) and what it measures, shared by both runners.

A trial is the paper's task: the simulated operator approaches the block, closes the glove to
grasp it, carries it to the outlined target, lowers it, opens the glove and retreats. Block and
target are placed from the trial's seed (``robot_site.worlds.base.place_block_and_target``).

Metrics per trial: the final 2D translation error along the target's two edges (mm) and the
angle between block and target edges (deg) (paper Fig. 5), completion time (s), EE path
length (m), number of corrections and clutches, the time spent in each phase, the fraction of the
trial's time with the AMT scale K below 0.8, between 0.8 and 1.5 and above 1.5 (1 throughout for
the baselines), and a time series for the plots.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from operator_station.sim.operator import OperatorLog
from robot_site.worlds.base import placement_error
from shared.geometry import matrix_from_quat
from shared.messages import RobotState, SceneState

MAPPINGS = ("amt", "direct", "position")
#: K bands of ``scale_fraction``: slower than the hand, about 1:1, faster
SCALE_BANDS = (("below_0.8", 0.0, 0.8), ("0.8_to_1.5", 0.8, 1.5), ("above_1.5", 1.5, math.inf))

def site_settings(mapping: str, seed: int, world: str = "kinematic") -> dict:
    """Site settings of a trial (dotted keys of ``deploy/site.toml``): the table-top task keeps
    the tool vertical, so only the hand's yaw is followed; ``world`` is the simulated world's kind."""
    return {"amt.mapping": mapping, "amt.rotation_axes": "vertical", "driver.world.seed": seed, "driver.world.kind": world}


#: A trial that has not finished after this long (s) is stopped and reported as such.
MAX_TRIAL_S = 240.0


@dataclass
class Trace:
    """Time series of a trial, sampled at the scene rate (for the paper's Fig. 7 plots)."""

    t_s: list[float] = field(default_factory=list)
    ee_m: list[list[float]] = field(default_factory=list)
    ee_yaw_deg: list[float] = field(default_factory=list)
    block_m: list[list[float]] = field(default_factory=list)
    block_yaw_deg: list[float] = field(default_factory=list)
    amt_scale: list[float] = field(default_factory=list)
    distance_m: list[float | None] = field(default_factory=list)
    mode: list[str] = field(default_factory=list)

    def add(self, t_s: float, scene: SceneState, state: RobotState | None) -> None:
        R = matrix_from_quat(scene.ee_orientation_wxyz)
        self.t_s.append(round(t_s, 4))
        self.ee_m.append([round(c, 6) for c in scene.ee_position_m])
        self.ee_yaw_deg.append(round(math.degrees(math.atan2(R[1, 0], R[0, 0])), 4))
        self.block_m.append([round(c, 6) for c in scene.block_position_m])
        self.block_yaw_deg.append(round(math.degrees(scene.block_yaw_rad), 4))
        self.amt_scale.append(None if state is None else round(state.amt_scale, 4))
        self.distance_m.append(None if state is None or state.distance_m is None else round(state.distance_m, 5))
        self.mode.append("?" if state is None else state.mode)

    def scale_fraction(self) -> dict[str, float]:
        """Fraction of the trial's telemetry samples (equally spaced in time) in each K band."""
        ks = [k for k in self.amt_scale if k is not None]
        return {name: round(sum(lo <= k < hi for k in ks) / len(ks), 4) if ks else 0.0
                for name, lo, hi in SCALE_BANDS}

    def path_length_m(self) -> float:
        p = np.asarray(self.ee_m)
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0


@dataclass
class TrialResult:
    mapping: str
    seed: int
    runner: str
    completed: bool
    time_s: float
    error_x_mm: float
    error_y_mm: float
    error_rotation_deg: float
    path_length_m: float
    corrections: int
    corrections_per_phase: dict[str, int]
    clutches: int
    gave_up: list[str]
    phase_start_s: dict[str, float]
    phase_time_s: dict[str, float]
    scale_fraction: dict[str, float]
    trace: Trace
    #: how loaded the machine was in a real-time trial: ``site_overruns`` (control cycles that
    #: missed their deadline), ``site_deadline_miss_pct`` (of the cycles due in the trial's time),
    #: ``station_fps`` (hand samples, one per camera frame, a second); None in lock-step
    load: dict[str, float] | None = None

    def summary(self) -> dict:
        d = asdict(self)
        d.pop("trace")
        return d


def phase_times(phase_start_s: dict[str, float], end_s: float) -> dict[str, float]:
    """Time (s) spent in each phase that began: until the next phase began, or ``end_s``."""
    starts = sorted(phase_start_s.items(), key=lambda kv: kv[1])
    ends = [t for _, t in starts[1:]] + [end_s]
    return {name: round(max(0.0, end - t), 3) for (name, t), end in zip(starts, ends) if name != "done"}


def result(mapping: str, seed: int, runner: str, completed: bool, time_s: float, final_scene: SceneState,
           log: OperatorLog, trace: Trace, load: dict[str, float] | None = None) -> TrialResult:
    err = placement_error(final_scene)
    if not final_scene.grasped and log.phase_start_s.get("release") is None:
        completed = False  # the block was never placed
    return TrialResult(
        mapping=mapping, seed=seed, runner=runner, completed=completed, time_s=round(time_s, 3),
        error_x_mm=round(err.x_mm, 4), error_y_mm=round(err.y_mm, 4),
        error_rotation_deg=round(err.rotation_deg, 4), path_length_m=round(trace.path_length_m(), 4),
        corrections=log.total_corrections, corrections_per_phase=dict(log.corrections),
        clutches=sum(log.clutches.values()), gave_up=list(log.gave_up),
        phase_start_s={k: round(v, 3) for k, v in log.phase_start_s.items()},
        phase_time_s=phase_times(log.phase_start_s, time_s), scale_fraction=trace.scale_fraction(),
        trace=trace, load=load,
    )
