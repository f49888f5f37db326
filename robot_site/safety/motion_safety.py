"""Safety in the motion itself: collision avoidance, singularity slow-down and the workspace box.

:class:`MotionSafety` is the stage between the IK and Ruckig. Once per cycle,
:meth:`MotionSafety.filter` takes the IK's joint velocity target ``q̇_d`` and returns the target
the arm may follow, with why it slowed the arm and the nearest pair (:class:`SafetyResult`);
:func:`workspace_box` is the cell's box the virtual pose is kept in
(:class:`robot_site.mapping.virtual_pose.VirtualPose`). The margins and thresholds are :class:`~robot_site.config.SafetyConfig`, in the manner of
MoveIt Servo's safety parameters. Ruckig's velocity, acceleration and jerk limits and the limit
check stay downstream (:mod:`robot_site.motion.trajectory`).

**Singularity slow-down** (MoveIt Servo's ``velocityScalingFactorForSingularity``). With the
Jacobian's singular values σ₁ ≥ … ≥ σ₆ and condition number κ = σ₁/σ₆ (metres and radians
mixed, as MoveIt Servo does), a joint velocity ``q̇_d`` that raises κ (κ at ``q + q̇_d ·``
:data:`LOOK_AHEAD_S` against κ at ``q``) moves toward a singularity and is scaled by

    s = 1 − (κ − κ_slow) / (κ_stop − κ_slow)    for κ_slow < κ < κ_stop,   0 at κ ≥ κ_stop,

(κ_slow = 17, κ_stop = 30: MoveIt Servo's ``lower_singularity_threshold`` and
``hard_stop_singularity_threshold``); motion that does not raise κ is not slowed, so the arm
can always leave. (MoveIt Servo judges the direction by a look-ahead step along the last left
singular vector; where κ rises both ways along it, that test can hold the arm whichever way the
operator turns, which the look-ahead on the motion asked for cannot.) The damped least squares
of :mod:`robot_site.kinematics.ik` stay underneath.

**Velocity damper** (Faverjon & Tournassoud 1987; Kanoun, Lamiraux & Wieber 2011 give the QP form).
For every pair of :mod:`robot_site.safety.collision` whose clearance ``c = d − d_s`` (distance beyond the
pair's stop margin ``d_s``) is below ``slowdown_margin_m``, the distance's rate ``ḋ = J_d q̇`` is
bounded from below:

    J_d q̇ ≥ −v(c),     v(c) = min(k_p c,  √(2 A c))   (c ≥ 0),     v(c) = k_p c   (c < 0)

``k_p`` is the IK's gain (``ik.gain_1_s``): the pair closes its clearance exponentially with the
IK's own time constant, as a joint approaches its limit (:mod:`robot_site.kinematics.ik`). ``√(2 A c)`` is
the braking curve: ``A = ‖J_d‖ · min_i ½ q̈_max,i / |ĵ_i|`` (ĵ = J_dᵀ/‖J_d‖) is the rate at which
the joints, at half their deceleration limits, can stop the pair closing, so the closing speed
is always one the arm can brake to zero before the stop margin (the other half is the jerk-
limited ramp's margin, as the IK's approach braking). Inside the stop margin (c < 0) the bound
is positive: the pair must open. The bound acts on ``c`` less :data:`BRAKING_ALLOWANCE_M`, so
that what Ruckig lags it by stays outside the stop margin. While holding, the held object's
corners over the table get the set-down bounds of :mod:`robot_site.safety.set_down` (it may
touch, at most at ``set_down_speed_m_s``) beside the pairs' bounds. When ``q̇_d`` meets every bound it passes unchanged; otherwise
the quadratic programme

    min ½ (q̇ − q̇_d)ᵀ (JᵀJ + ε I) (q̇ − q̇_d)    subject to the bounds

(quadprog, Goldfarb & Idnani's dual active set) keeps the TCP motion closest to the one asked:
motion along the obstacle or away from it stays free, so the operator can slide along the
table and back off. Bounds that contradict each other (pinched between two obstacles) give
``q̇ = 0``, which meets every bound of a pair outside its stop margin.

**Workspace box**: the desired TCP position is clipped to ``safety.workspace_*`` (default: the
cell's region widened by :data:`WORKSPACE_MARGIN_M`, from ``control.floor_clearance_m`` above
the table to :data:`WORKSPACE_HEIGHT_M`), by the virtual pose's owner, applied to the target as
the floor clearance was: HOLD's rules are unchanged.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import quadprog

from robot_site.config import ControlConfig, IKConfig, SafetyConfig
from robot_site.kinematics.model import RobotModel
from robot_site.safety.collision import CollisionModel
from robot_site.safety.set_down import SetDown
from shared.messages import SlowDown

log = logging.getLogger(__name__)

#: the default workspace box: the cell's region widened by this on each side (m) ...
WORKSPACE_MARGIN_M = 0.4
#: ... and up to this height above the table (m)
WORKSPACE_HEIGHT_M = 0.8
#: the joint-space weight ε of the damper's QP (m²/rad², against the task-space term JᵀJ): keeps
#: the programme strictly convex at a singularity and a redundant arm's null space still
QP_JOINT_WEIGHT = 1e-3
#: the damper's bound reaches zero this far beyond the stop margin (m): what the jerk-limited
#: ramp and the linearisation of the distance lag the bound by (≤ 0.5 mm on the shipped arms and
#: example-robot-data's UR5 and Panda driven straight at the table and their base)
BRAKING_ALLOWANCE_M = 0.001
#: the singularity look-ahead: κ where the asked joint velocity leads in this time (s)
LOOK_AHEAD_S = 0.02


def workspace_box(model: RobotModel, safety: SafetyConfig, control: ControlConfig) -> tuple[np.ndarray, np.ndarray]:
    """(low, high) corners (m, base frame) of the TCP's box (module docstring)."""
    cell = model.cell
    floor_z = cell.table_z_m + control.floor_clearance_m
    default = (
        (cell.region_x_m[0] - WORKSPACE_MARGIN_M, cell.region_x_m[1] + WORKSPACE_MARGIN_M),
        (cell.region_y_m[0] - WORKSPACE_MARGIN_M, cell.region_y_m[1] + WORKSPACE_MARGIN_M),
        (floor_z, cell.table_z_m + WORKSPACE_HEIGHT_M),
    )
    given = (safety.workspace_x_m, safety.workspace_y_m, safety.workspace_z_m)
    low, high = np.array([g[0] if g else d[0] for g, d in zip(given, default)]), \
        np.array([g[1] if g else d[1] for g, d in zip(given, default)])
    low[2] = max(low[2], floor_z)  # the floor clearance holds whatever the box says
    if not np.all(low < high):
        raise ValueError(f"safety.workspace: the box {low.round(3).tolist()}–{high.round(3).tolist()} m is empty "
                         f"(its floor is {control.floor_clearance_m} m above the table)")
    return low, high


class SingularitySlowDown:
    """``scale(q, J, dq) -> s ∈ [0, 1]``: MoveIt Servo's slow-down toward a singularity (module docstring)."""

    def __init__(self, model: RobotModel, config: SafetyConfig):
        self.model = model
        self.slow, self.stop = config.singularity_slowdown_condition, config.singularity_stop_condition
        #: κ of the last call
        self.condition = 1.0

    def scale(self, q: np.ndarray, J: np.ndarray, dq: np.ndarray) -> float:
        sigma = np.linalg.svd(J, compute_uv=False)
        self.condition = kappa = float(sigma[0] / sigma[-1]) if sigma[-1] > 0 else np.inf
        if kappa <= self.slow:
            return 1.0
        ahead = np.linalg.svd(self.model.jacobian(q + dq * LOOK_AHEAD_S), compute_uv=False)
        if not ahead[0] > kappa * ahead[-1]:  # the motion does not raise κ: away from the singularity
            return 1.0
        return float(np.clip(1.0 - (kappa - self.slow) / (self.stop - self.slow), 0.0, 1.0))


class VelocityDamper:
    """``limit(J, dq_d, clearance_m, rate_rows) -> dq``: the velocity damper's QP (module docstring)."""

    def __init__(self, model: RobotModel, ik: IKConfig):
        self.gain_1_s = ik.gain_1_s
        self._inv_half_decel = 1.0 / (0.5 * model.ddq_max)
        self._eye = QP_JOINT_WEIGHT * np.eye(model.n)
        self._zero = np.zeros(model.n)
        #: the last call's outcome: the QP changed q̇, or the bounds contradicted each other
        self.active = False
        self.infeasible = False

    def closing_speed_bound(self, clearance_m: np.ndarray, rate_rows: np.ndarray) -> np.ndarray:
        """v(c) (m/s) per pair: the fastest it may close (negative: it must open).

        ``A = ‖J_d‖ · min_i h_i / |ĵ_i| = ‖J_d‖² / max_i (|J_d,i| / h_i)`` (``h``: half the
        deceleration limits; a pair no joint moves has ``A = 0``); below the stop margin
        (``c < 0``) the braking curve is 0 and the linear bound, negative, is the smaller."""
        worst = (np.abs(rate_rows) * self._inv_half_decel).max(axis=1)
        square = np.einsum("ij,ij->i", rate_rows, rate_rows)
        decel = np.divide(square, worst, out=np.zeros_like(square), where=worst > 0.0)  # m/s²
        return np.minimum(self.gain_1_s * clearance_m, np.sqrt(2.0 * decel * np.maximum(clearance_m, 0.0)))

    def limit(self, J: np.ndarray, dq_d: np.ndarray, clearance_m: np.ndarray, rate_rows: np.ndarray,
              set_down: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
        """``set_down``: the held object's rate rows over the table and their descent bounds v(h)
        (m/s; :mod:`robot_site.safety.set_down`), more bounds ``j q̇ ≥ −v``."""
        self.active = self.infeasible = False
        if not len(clearance_m) and set_down is None:
            return dq_d
        lower = -self.closing_speed_bound(clearance_m - BRAKING_ALLOWANCE_M, rate_rows)
        if set_down is not None:
            rate_rows, lower = np.vstack([rate_rows, set_down[0]]), np.append(lower, -set_down[1])
        if np.all(rate_rows @ dq_d >= lower):
            return dq_d
        self.active = True
        H = J.T @ J + self._eye
        try:
            return quadprog.solve_qp(H, H @ dq_d, rate_rows.T, lower, 0)[0]
        except ValueError:  # "constraints are inconsistent, no solution"
            self.infeasible = True
            return self._zero


@dataclass(slots=True)
class SafetyResult:
    """What the safety stage gives for one cycle: the joint velocity target the arm may follow
    (``dq_rad_s``), why it slowed the arm (``slowed``: :data:`SlowDown.SINGULARITY`,
    :data:`SlowDown.COLLISION`), the nearest pair's distance and name (None, "" with collision
    checking off)."""

    dq_rad_s: np.ndarray
    slowed: tuple[SlowDown, ...]
    min_distance_m: float | None
    closest_pair: str
    #: the velocity damper held the motion asked for back (``slowed`` has COLLISION)
    holds_back: bool = False


class MotionSafety:
    """The safety stage between IK and Ruckig: ``filter`` once per cycle while tracking,
    ``observe`` otherwise, each a :class:`SafetyResult` (module docstring)."""

    def __init__(self, model: RobotModel, config: SafetyConfig, ik: IKConfig):
        self.config = config
        self.collision = CollisionModel(model, config) if config.collision else None
        self.singularity = SingularitySlowDown(model, config)
        self.damper = VelocityDamper(model, ik)
        self.model = model
        self.set_down = SetDown(config.held_box_m, model.cell.table_z_m, config.set_down_speed_m_s, ik.gain_1_s)
        self._zero = np.zeros(model.n)
        self._warned_infeasible = False
        self._holding = False

    def _grasp(self, q: np.ndarray, holding: bool) -> None:
        """The gripper closed at ``q``: attach the held object's box where it closed on it (set_down)."""
        if holding and not self._holding:
            offset_m = self.set_down.attach(self.model.fk(q))
            if self.collision is not None:
                self.collision.attach_held(offset_m)
        self._holding = holding

    def observe(self, q: np.ndarray, holding: bool) -> SafetyResult:
        """The collision model's distances at ``q`` without filtering (HOLD, ESTOP): the target
        is rest."""
        self._grasp(q, holding)
        near = self._distances(q, holding)
        return SafetyResult(self._zero, (), *near)

    def filter(self, q: np.ndarray, J: np.ndarray, dq_d: np.ndarray, holding: bool) -> SafetyResult:
        """The joint velocity target (rad/s) the arm may follow at ``q`` toward the IK's ``dq_d``
        (``J``: the TCP Jacobian at ``q``; ``holding``: the gripper is closed)."""
        self._grasp(q, holding)
        slowed = []
        min_distance_m, closest_pair, holds_back = None, "", False
        s = self.singularity.scale(q, J, dq_d)
        if s < 1.0:
            dq_d = dq_d * s
            slowed.append(SlowDown.SINGULARITY)
        if self.collision is not None:
            near = self.collision.update(q, holding, self.config.slowdown_margin_m)
            min_distance_m, closest_pair = near.min_distance_m, near.closest_pair
            set_down = None
            if holding:  # the held object may touch the table, slowly (set_down)
                heights_m, rows = self.set_down.rows(self.model.fk(q), J)
                near_table = heights_m < self.config.slowdown_margin_m
                if near_table.any():
                    set_down = (rows[near_table], self.set_down.bound(heights_m[near_table]))
            dq_d = self.damper.limit(J, dq_d, near.clearance_m, near.rate_rows, set_down)
            if self.damper.active:
                slowed.append(SlowDown.COLLISION)
                holds_back = True
            if self.damper.infeasible and not self._warned_infeasible:
                self._warned_infeasible = True
                log.warning("the collision bounds contradict each other near %s: the arm stops", closest_pair)
        return SafetyResult(dq_d, tuple(slowed), min_distance_m, closest_pair, holds_back)

    def _distances(self, q: np.ndarray, holding: bool) -> tuple[float | None, str]:
        """The nearest pair's distance (m) and name at ``q`` (None, "" with collision checking off)."""
        if self.collision is None:
            return None, ""
        near = self.collision.update(q, holding, self.config.slowdown_margin_m)
        return near.min_distance_m, near.closest_pair
