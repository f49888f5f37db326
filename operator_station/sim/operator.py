"""A simulated human operator, standing in for the person at the station (docs/experiment.md).

It watches the remote scene (``SceneState``, as the operator would watch the robot's video),
decides what to do next, and moves the gloved hand; the hand pose it produces drives the
synthetic RGB-D source, so every trial runs through the whole pipeline.

The model is intermittent, feedback-corrected aiming (Woodworth 1899; Meyer et al. 1988):

1. Perceive the scene as it was ``visual_delay_s`` ago, with perceptual noise.
2. Compute the error between where the robot (or the held block) is and where the current task
   phase wants it, in the robot base frame.
3. Turn it into a hand displacement through the operator's *internal estimate* of the
   hand-to-robot gain (people adapt to a visuomotor gain within a few movements: Krakauer et al.
   2000), mapped from the robot base frame to the console frame by the mapping the operator has
   learned (``console_to_base``).
4. Execute it as one minimum-jerk submovement (Flash & Hogan 1985) whose duration follows Fitts'
   law (Fitts 1954; Shannon form, MacKenzie 1992), with signal-dependent endpoint noise (Harris &
   Wolpert 1998; van Beers, Haggard & Wolpert 2004) and physiological tremor (8–12 Hz, about
   0.1 mm RMS: Elble & Koller 1990).
5. Wait for the result to become visible and the robot to look still, then correct again, until the error looks smaller than
   the task's tolerance or the operator's patience (corrections per phase) runs out.

What makes big movements cost a person time (the comfortable workspace, the peak hand speed,
clutching) is in :mod:`operator_station.sim.human`, and every parameter is in its
:class:`~operator_station.sim.human.OperatorParameters`, with its source; they are fixed and identical
for every mapping method. The task tolerances there are the instructions given to the operator
("edges aligned"), not properties of the human, and are the same for both methods too.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from operator_station.cameras.truth import GloveState
from operator_station.sim.human import (GLOVE_HALF_SIZE_M, HOME, OperatorParameters, Submovement, Tremor,
                                        fitts_duration_s, workspace)
from shared.geometry import CONSOLE_TO_BASE, matrix_from_quat, matrix_from_rotation_vector
from shared.messages import SceneState

PHASES = ("approach", "descend", "grasp", "lift", "transport", "lower", "release", "retreat", "done")


@dataclass
class OperatorLog:
    """What the operator did: corrections and clutches per phase and when each phase began (s)."""

    corrections: dict[str, int] = field(default_factory=dict)
    phase_start_s: dict[str, float] = field(default_factory=dict)
    gave_up: list[str] = field(default_factory=list)
    clutches: dict[str, int] = field(default_factory=dict)

    @property
    def total_corrections(self) -> int:
        return sum(self.corrections.values())


def _yaw_of(R: np.ndarray) -> float:
    """Yaw (rad) of a frame about the base z axis, from its x axis projected on the base xy plane."""
    return math.atan2(R[1, 0], R[0, 0])


def _wrap_half_turn(angle_rad: float) -> float:
    """Angle wrapped into (−π/2, π/2]: the block and its outline look the same turned by π."""
    return (angle_rad + math.pi / 2) % math.pi - math.pi / 2


class SimulatedOperator:
    """Closed-loop operator: ``observe`` scenes as they arrive, ``step`` once per camera frame.

    ``console_to_base`` is the hand-to-robot mapping the operator has learned (the site's).
    """

    def __init__(self, seed: int, console_to_base=CONSOLE_TO_BASE, home: GloveState = HOME,
                 params: OperatorParameters = OperatorParameters()):
        self.params = params
        self.R_cb = np.asarray(console_to_base, dtype=float)
        # Hand rotation about the console axis that the learned mapping turns into base z (yaw).
        self.yaw_axis_console = self.R_cb.T @ np.array([0.0, 0.0, 1.0])
        self.home = home
        self.rng = np.random.default_rng(seed)
        self.phase = "approach"
        self.log = OperatorLog(phase_start_s={"approach": 0.0})
        self._scenes: deque[tuple[float, SceneState]] = deque()
        self._seen: SceneState | None = None
        self._seen_history: deque[tuple[float, SceneState]] = deque()  # over motion_integration_s
        self._robot_still = False
        self._hand_m = np.array(home.palm_position_m, dtype=float)
        self._hand_yaw_rad = 0.0
        self._aperture_m = params.aperture_open_m
        self._move: Submovement | None = None
        self._wait_until_s = params.visual_delay_s
        self._gain = 1.0  # internal estimate of robot displacement per hand displacement
        self._gain_probe: tuple[np.ndarray, np.ndarray] | None = None  # (robot start, intended)
        self._pinch: tuple[float, float, float] | None = None  # (t0, from, to)
        self._table_top_m: float | None = None
        self._tremor = Tremor(params, self.rng)
        self._ws_lo, self._ws_hi = workspace(home, params)
        self._clutch: tuple[float, float, np.ndarray] | None = None  # (t0, duration, out-of-view position)

    # -- perception ---------------------------------------------------------------------------
    def observe(self, t_s: float, scene: SceneState) -> None:
        """A scene arrived at time ``t_s`` (it is seen ``visual_delay_s`` later)."""
        self._scenes.append((t_s, scene))
        if self._table_top_m is None:
            self._table_top_m = scene.block_position_m[2] - scene.block_size_m[2] / 2

    def _perceived(self, t_s: float) -> SceneState | None:
        """The newest scene old enough to have been seen; updates the robot-is-still judgement."""
        visible_before = t_s - self.params.visual_delay_s
        history = self._seen_history
        while self._scenes and self._scenes[0][0] <= visible_before:
            seen_t, seen = self._scenes.popleft()
            history.append((seen_t, seen))
            while len(history) > 2 and history[1][0] <= seen_t - self.params.motion_integration_s:
                history.popleft()
            self._robot_still = self._still(history[0][1], seen, seen_t - history[0][0])
            self._seen = seen
        return self._seen

    def _still(self, a: SceneState, b: SceneState, dt_s: float) -> bool:
        if dt_s <= 0.0:
            return self._robot_still
        speed = np.linalg.norm(np.subtract(b.ee_position_m, a.ee_position_m)) / dt_s
        Ra, Rb = matrix_from_quat(a.ee_orientation_wxyz), matrix_from_quat(b.ee_orientation_wxyz)
        rate = abs(_wrap_half_turn(_yaw_of(Rb) - _yaw_of(Ra))) / dt_s
        claws = abs(b.gripper_opening_m - a.gripper_opening_m) / dt_s
        return (speed <= self.params.settle_speed_m_s and rate <= self.params.settle_rate_rad_s
                and claws <= self.params.settle_speed_m_s)

    def _noisy(self, error: np.ndarray, floor: float) -> np.ndarray:
        sigma = self.params.perception_fraction * np.abs(error) + floor
        return error + self.rng.normal(0.0, 1.0, size=np.shape(error)) * sigma

    # -- the task -------------------------------------------------------------------------------
    def _goal(self, scene: SceneState) -> tuple[np.ndarray, float, float, float] | None:
        """Position error (base, m), yaw error (rad), and tolerances for the current phase."""
        p = self.params
        ee = np.asarray(scene.ee_position_m)
        ee_yaw = _yaw_of(matrix_from_quat(scene.ee_orientation_wxyz))
        block = np.asarray(scene.block_position_m)
        target = np.asarray(scene.target_position_m)
        table = self._table_top_m if self._table_top_m is not None else block[2] - scene.block_size_m[2] / 2
        rest_z = table + scene.block_size_m[2] / 2
        if self.phase == "approach":
            goal, yaw_err = block + [0, 0, scene.block_size_m[2] / 2 + p.clearance_m], scene.block_yaw_rad - ee_yaw
            return goal - ee, _wrap_half_turn(yaw_err), p.travel_tolerance_m, p.travel_tolerance_rad
        if self.phase == "descend":
            return block - ee, _wrap_half_turn(scene.block_yaw_rad - ee_yaw), p.grasp_tolerance_m, p.grasp_tolerance_rad
        if self.phase == "lift":
            goal = np.array([ee[0], ee[1], rest_z + p.clearance_m])
            return goal - block, 0.0, p.travel_tolerance_m, p.travel_tolerance_rad
        if self.phase == "transport":
            goal = target + [0, 0, rest_z - target[2] + p.clearance_m]
            return goal - block, _wrap_half_turn(scene.target_yaw_rad - scene.block_yaw_rad), \
                p.travel_tolerance_m, p.travel_tolerance_rad
        if self.phase == "lower":
            goal = np.array([target[0], target[1], rest_z + p.place_clearance_m])
            return goal - block, _wrap_half_turn(scene.target_yaw_rad - scene.block_yaw_rad), \
                p.place_tolerance_m, p.place_tolerance_rad
        if self.phase == "retreat":
            goal = np.array([ee[0], ee[1], rest_z + scene.block_size_m[2] / 2 + p.clearance_m])
            return goal - ee, 0.0, p.travel_tolerance_m, p.travel_tolerance_rad
        return None

    def _next_phase(self, t_s: float) -> None:
        self.phase = PHASES[PHASES.index(self.phase) + 1]
        self.log.phase_start_s[self.phase] = t_s
        self._gain_probe = None

    @property
    def done(self) -> bool:
        return self.phase == "done"

    # -- acting ---------------------------------------------------------------------------------
    def step(self, t_s: float) -> GloveState:
        """The hand pose at time ``t_s`` (call once per camera frame, in time order)."""
        scene = self._perceived(t_s)
        if self._move is not None and t_s >= self._move.t0_s + self._move.duration_s:
            self._finish_move()
            self._wait_until_s = t_s + self.params.visual_delay_s
        if self._pinch is not None and t_s >= self._pinch[0] + self.params.pinch_time_s:
            self._aperture_m = self._pinch[2]
            self._pinch = None
            self._wait_until_s = t_s + self.params.visual_delay_s
        if self._clutch is not None and t_s >= self._clutch[0] + self._clutch[1]:
            self._clutch = None
            self._wait_until_s = t_s + self.params.visual_delay_s
        if (self._move is None and self._pinch is None and self._clutch is None and t_s >= self._wait_until_s
                and scene is not None and self._robot_still):
            self._decide(t_s, scene)
        return self._hand_at(t_s)

    def _decide(self, t_s: float, scene: SceneState) -> None:
        p = self.params
        if self.phase == "grasp" or self.phase == "release":
            want_closed = self.phase == "grasp"
            if scene.grasped == want_closed and scene.gripper_closed == want_closed:
                self._next_phase(t_s)
                return
            if (self._aperture_m < 0.5 * (p.aperture_open_m + p.aperture_closed_m)) != want_closed:
                self._start_pinch(t_s, p.aperture_closed_m if want_closed else p.aperture_open_m)
                return
            # Closed but nothing grasped (or open but still held): try again from the approach height.
            self._count(t_s)
            if want_closed:
                self._start_pinch(t_s, p.aperture_open_m)
                self.phase = "descend"
            return
        goal = self._goal(scene)
        if goal is None:
            return
        error_m, yaw_err, tol_m, tol_rad = goal
        self._update_gain(scene)
        seen_m = self._noisy(error_m, p.perception_floor_m)
        seen_yaw = float(self._noisy(np.array([yaw_err]), p.perception_floor_rad)[0])
        if np.linalg.norm(seen_m) <= tol_m and abs(seen_yaw) <= tol_rad:
            self._next_phase(t_s)
            return
        if self.log.corrections.get(self.phase, 0) >= p.max_corrections_per_phase:
            self.log.gave_up.append(self.phase)
            self._next_phase(t_s)
            return
        hand_delta = self.R_cb.T @ seen_m / self._gain
        if self._clutch_if_needed(t_s, hand_delta, seen_yaw):
            return
        self._count(t_s)
        self._start_move(t_s, scene, seen_m, seen_yaw, tol_m)

    def _count(self, t_s: float) -> None:
        self.log.corrections[self.phase] = self.log.corrections.get(self.phase, 0) + 1

    def _clutch_if_needed(self, t_s: float, hand_delta: np.ndarray, yaw_delta: float) -> bool:
        """Start a clutch if the movement leaves the workspace and a new start would fit more of it.

        The new start centres the movement in the workspace (clipped to it); if the hand is already
        within ``clutch_width_m`` (and 5°) of that start, the movement is made as far as the
        workspace allows instead (one stroke of several).
        """
        p = self.params
        now = np.array([*self._hand_m, self._hand_yaw_rad])
        delta = np.array([*hand_delta, yaw_delta])
        lo, hi = self._ws_lo, self._ws_hi
        if np.all((now + delta >= lo) & (now + delta <= hi)):
            return False
        start = np.clip((lo + hi) / 2 - delta / 2, lo, hi)
        if np.linalg.norm(start[:3] - now[:3]) <= p.clutch_width_m and abs(start[3] - now[3]) <= math.radians(5.0):
            return False
        below_m = lo[2] * math.tan(math.radians(p.camera_fov_deg[1]) / 2) + GLOVE_HALF_SIZE_M + p.clutch_below_view_m
        out = np.array([now[0], below_m, now[2]])
        duration = (fitts_duration_s(float(np.linalg.norm(out - now[:3])), p.clutch_width_m, p)
                    + fitts_duration_s(float(np.linalg.norm(start[:3] - out)), p.clutch_width_m, p))
        self._clutch = (t_s, duration, out)
        self._hand_m, self._hand_yaw_rad = start[:3], float(start[3])  # where it comes back into view
        self.log.clutches[self.phase] = self.log.clutches.get(self.phase, 0) + 1
        return True

    def _start_pinch(self, t_s: float, to_m: float) -> None:
        self._pinch = (t_s, self._aperture_m, to_m)

    def _start_move(self, t_s: float, scene: SceneState, robot_err_m: np.ndarray, yaw_err: float,
                    tol_m: float) -> None:
        p = self.params
        hand_delta = self.R_cb.T @ robot_err_m / self._gain
        yaw_delta = yaw_err  # hand rotation maps to robot rotation at about 1:1 (learned as for position)
        # a movement beyond the workspace that no clutch can shorten is made as far as it allows
        hand_delta = np.clip(self._hand_m + hand_delta, self._ws_lo[:3], self._ws_hi[:3]) - self._hand_m
        yaw_delta = float(np.clip(self._hand_yaw_rad + yaw_delta, self._ws_lo[3], self._ws_hi[3]) - self._hand_yaw_rad)
        amplitude_m = float(np.linalg.norm(hand_delta))
        width_m = max(tol_m / self._gain, 1e-4)
        rot_bits = math.log2(abs(yaw_delta) / p.travel_tolerance_rad + 1.0)
        duration = fitts_duration_s(amplitude_m, width_m, p, rot_bits)
        noise = self.rng.normal(0.0, p.motor_noise_fraction * amplitude_m, 3)
        yaw_noise = self.rng.normal(0.0, p.motor_noise_fraction * abs(yaw_delta))
        self._move = Submovement(
            t0_s=t_s, duration_s=duration, start_m=self._hand_m.copy(), delta_m=hand_delta + noise,
            start_yaw_rad=self._hand_yaw_rad, delta_yaw_rad=yaw_delta + yaw_noise,
        )
        self._gain_probe = (np.asarray(scene.ee_position_m, dtype=float), self.R_cb @ hand_delta * self._gain)

    def _finish_move(self) -> None:
        m = self._move
        self._hand_m = m.start_m + m.delta_m
        self._hand_yaw_rad = m.start_yaw_rad + m.delta_yaw_rad
        self._move = None

    def _update_gain(self, scene: SceneState) -> None:
        """Adapt the internal hand-to-robot gain from what the last submovement achieved.

        The new estimate is the geometric mean of the old one and the gain just observed (the
        robot's displacement along the intended direction over the one intended), so that a
        movement the robot did not follow (e.g. one too slow to pass a dead band) makes the next
        hand movement larger, as a person would.
        """
        if self._gain_probe is None:
            return
        start, intended = self._gain_probe
        self._gain_probe = None
        intended_norm = float(np.linalg.norm(intended))
        if intended_norm < 5 * self.params.perception_floor_m:
            return  # too small a movement to judge the gain by
        achieved = float(np.dot(np.asarray(scene.ee_position_m) - start, intended) / intended_norm)
        observed_gain = float(np.clip(self._gain * achieved / intended_norm, 0.05, 20.0))
        self._gain = float(np.clip(math.sqrt(self._gain * observed_gain), 0.05, 20.0))

    def _hand_at(self, t_s: float) -> GloveState:
        p_m, yaw = self._hand_m, self._hand_yaw_rad
        if self._clutch is not None:  # out of view
            p_m = self._clutch[2]
        if self._move is not None:
            s = self._move.progress(t_s)
            p_m = self._move.start_m + s * self._move.delta_m
            yaw = self._move.start_yaw_rad + s * self._move.delta_yaw_rad
        aperture = self._aperture_m
        if self._pinch is not None:
            t0, a0, a1 = self._pinch
            tau = min(max((t_s - t0) / self.params.pinch_time_s, 0.0), 1.0)
            aperture = a0 + (a1 - a0) * tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)
        R = matrix_from_rotation_vector(self.yaw_axis_console * yaw) @ self.home.orientation
        return GloveState(palm_position_m=p_m + self._tremor(t_s), orientation=R, aperture_m=aperture)
