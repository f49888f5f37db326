"""How far the desired (virtual) TCP pose may lead the arm: what the arm closes in a short time.

A velocity mapping integrates the hand's displacement into the virtual pose, and the arm follows
it within its joint limits (:mod:`robot_site.kinematics.ik`, :mod:`robot_site.motion.trajectory`). A fast hand
(or a large K) moves the virtual pose ahead of the arm; that lead is kept, not thrown away, and
the arm closes it after the hand has stopped. The lead is bounded only so that the arm does not
wind up behind a target it cannot reach (a joint at its limit, the edge of its reach): it may
not exceed what the arm closes **from rest in** ``catch_up_s`` **at its limits, in its slowest
direction at the home posture**:

* Cartesian limits from the joint limits (Jacobian at the home posture ``q_home``, orientation
  held): a TCP velocity ``s·u`` (unit direction ``u``) needs the joint velocities ``s·J⁺[u; 0]``,
  so the TCP's speed limit along ``u`` is ``min_i q̇_max,i / |(J⁺[u; 0])_i|``; acceleration and
  jerk alike (the ``J̇ q̇`` term neglected). The slowest of ``DIRECTIONS`` directions spread over the
  sphere is taken; angular limits likewise with ``J⁺[0; u]``.
* the distance: the time-optimal, jerk-limited rest-to-rest profile with those limits (Ruckig,
  position interface) that lasts ``catch_up_s`` (bisection on the distance).

So a lead within the bound is one the arm could close in ``catch_up_s`` whatever its direction
(the IK closes it more gently: it brakes at half the deceleration limit toward a point at most
``ik.max_error_m`` ahead); a longer lead means the arm is held back, and the excess is dropped
(the lead is pulled back onto the bound). ``catch_up_s = 1 s`` is about the duration of one of
the operator's aimed movements (Fitts' law for the task's movements gives 0.5–1.3 s): the arm
finishes a movement within about the time of the next. Shipped arms: GRB3016 0.32 m, 1.64 rad;
PUMA 560 0.30 m, 1.11 rad.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from robot_site.kinematics.model import RobotModel

#: directions searched for the slowest one
DIRECTIONS = 200


@dataclass(frozen=True)
class LeadBound:
    """Largest lead of the virtual pose over the commanded TCP: ``linear_m``, ``angular_rad``."""

    linear_m: float
    angular_rad: float
    catch_up_s: float


def _directions(n: int = DIRECTIONS) -> np.ndarray:
    """``n`` unit vectors spread evenly over the sphere (a Fibonacci lattice)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5.0 ** 0.5) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack((r * np.cos(phi), r * np.sin(phi), z))


def cartesian_limits(model: RobotModel, q: np.ndarray, angular: bool) -> tuple[float, float, float]:
    """TCP speed, acceleration and jerk limits (m or rad, per s, s², s³) at ``q`` in the slowest
    direction (module docstring)."""
    J = model.jacobian(q)
    J_pinv = np.linalg.pinv(J)
    limits = np.full(3, np.inf)
    for u in _directions():
        twist = np.concatenate((np.zeros(3), u) if angular else (u, np.zeros(3)))
        dq = np.abs(J_pinv @ twist) + 1e-12
        for k, joint_limit in enumerate((model.dq_max, model.ddq_max, model.dddq_max)):
            limits[k] = min(limits[k], float(np.min(joint_limit / dq)))
    return float(limits[0]), float(limits[1]), float(limits[2])


def rest_to_rest_distance(v_max: float, a_max: float, j_max: float, duration_s: float) -> float:
    """The distance a time-optimal jerk-limited rest-to-rest motion covers in ``duration_s``."""
    otg, traj = Ruckig(1), Trajectory(1)
    inp = InputParameter(1)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v_max], [a_max], [j_max]
    inp.current_position = [0.0]
    lo, hi = 0.0, v_max * duration_s  # covered at full speed from the start: an upper bound
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        inp.target_position = [mid]
        if otg.calculate(inp, traj) not in (Result.Working, Result.Finished):
            raise ValueError(f"Ruckig could not plan a rest-to-rest motion of {mid} (limits {v_max}, {a_max}, {j_max})")
        lo, hi = (mid, hi) if traj.duration <= duration_s else (lo, mid)
    return lo


def lead_bound(model: RobotModel, catch_up_s: float) -> LeadBound:
    """The bound of the module docstring for ``model`` at its home posture."""
    linear = rest_to_rest_distance(*cartesian_limits(model, model.q_home, angular=False), catch_up_s)
    angular = rest_to_rest_distance(*cartesian_limits(model, model.q_home, angular=True), catch_up_s)
    return LeadBound(linear, angular, catch_up_s)
