"""Differential inverse kinematics: damped least squares on Pinocchio's Jacobian (paper §5.2).

The paper solves the inverse problem of the DH chain for the joint angles. In a velocity-
controlled loop the robust form is differential: each cycle the desired TCP twist

    ẋ = ẋ_ff + k_p · e,        e = [p_d − p ;  log(R_d Rᵀ)]   (base-aligned, linear first)

becomes joint velocities by weighted damped least squares (Wampler 1986; Nakamura & Hanafusa 1986):

    q̇ = s · (J⁺ ẋ_ff + k_p · δq),     δq = J⁺ e,     J⁺ = W Jᵀ (J W Jᵀ + λ² I)⁻¹

* ``δq`` is the joint motion that closes the pose error, its position part shortened to at most
  ``max_error_m`` and its rotation to ``max_error_rad``: ``J⁺e`` is a linearisation, good near
  the arm; a goal further away (a virtual pose that leads the arm) is aimed at through the point
  on the way, recomputed every cycle (with the whole lead in it, near the edge of the reach, the
  linearised direction swung the arm about its goal). Near the goal ``s = 1`` (a P-loop with
  feed-forward); otherwise the whole joint velocity is scaled onto the braking curve,
  ``|q̇| ≤ √(2 A d)``: ``d = δq · q̇/|q̇|`` is the (aimed-at) goal's distance ahead along the motion and
  ``A = min_i ½q̈_max,i / |q̇_i/|q̇||`` the deceleration along it that every joint allows at half
  its limit. So the arm can always stop at the goal should the goal stop there (a hand's movement
  always ends): a goal that leads the arm (a fast hand, a large K, the arm held back) is
  closed without overshoot, which a P-loop with feed-forward under acceleration limits would
  not do. ``s`` scales all joints alike, keeping the TCP's direction.
* Damping grows near singularities from the manipulability w = √det(J Jᵀ) (Yoshikawa):
  λ² = λ_max² (1 − w / w₀)² for w < w₀, else 0. Away from singularities this is the exact
  inverse; near one the solution stays bounded (at most ‖ẋ‖ / 2λ_max in the lost direction)
  instead of spiking.
* Joint-limit avoidance (weighted least norm, after Chan & Dubey 1995): a joint inside its
  margin that the unweighted solution drives further toward its limit gets the weight
  w_i = (distance / margin)², so it slows while the other joints take over the task; and no
  joint moves toward its limit faster than ``k_p · distance``, so it approaches the limit
  exponentially and never reaches it.

The result is the joint velocity target; velocity, acceleration, jerk and position limits are
enforced downstream by :mod:`robot_site.motion.trajectory`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from robot_site.config import IKConfig
from robot_site.kinematics.model import RobotModel

#: The pose-error feedback never asks a joint for more than this fraction of its deceleration
#: limit to stop at the goal (the rest is margin for the jerk-limited ramp).
APPROACH_DECEL = 0.5


def pose_error(T_current: np.ndarray, T_desired: np.ndarray) -> np.ndarray:
    """6-vector ``[p_d − p ; log(R_d Rᵀ)]`` (m, rad) between two 4×4 poses, base-aligned axes."""
    e = np.empty(6)
    e[:3] = T_desired[:3, 3] - T_current[:3, 3]
    e[3:] = pin.log3(T_desired[:3, :3] @ T_current[:3, :3].T)
    return e


@dataclass(slots=True)
class IKResult:
    """What one :meth:`DampedLeastSquaresIK.solve` gives: the joint velocity target
    ``dq_rad_s``, the TCP Jacobian at ``q`` it used (the safety stage's), whether a joint was
    slowed inside its limit margin or its approach to the limit clipped (``at_joint_limit``), and
    the damping λ and manipulability w of the solve."""

    dq_rad_s: np.ndarray
    jacobian: np.ndarray
    at_joint_limit: bool
    damping: float
    manipulability: float


class DampedLeastSquaresIK:
    """``solve(q, pose, target) -> IKResult``: joint velocities (rad/s) that take the TCP from
    ``pose`` (at ``q``) to ``target``."""

    def __init__(self, model: RobotModel, config: IKConfig | None = None):
        self.model = model
        self.config = config or IKConfig()
        self._margin = np.radians(self.config.joint_margin_deg)
        self._eye = np.eye(6)
        self._rhs = np.zeros((6, 2))
        self._approach_decel = APPROACH_DECEL * model.ddq_max
        self._k = self.config.gain_1_s
        self._reach = ((slice(0, 3), self.config.max_error_m), (slice(3, 6), self.config.max_error_rad))
        self._across, self._decel = np.zeros(model.n), np.zeros(model.n)  # _approach's scratch

    def damping_for(self, manipulability: float) -> float:
        """λ(w) = λ_max (1 − w/w₀) below the threshold w₀, else 0."""
        w0 = self.config.manipulability_threshold
        return self.config.damping_max * (1.0 - manipulability / w0) if manipulability < w0 else 0.0

    def solve(self, q: np.ndarray, pose: np.ndarray, target: np.ndarray,
              twist_ff: np.ndarray | None = None) -> IKResult:
        """The joint velocity target (rad/s) closing the error from the TCP ``pose`` at ``q`` to
        ``target`` (4×4, base frame; :func:`pose_error`) on top of ``twist_ff``."""
        J = self.model.jacobian(q)
        rhs = self._rhs
        rhs[:, 0] = error = pose_error(pose, target)
        for rows, reach in self._reach:
            size = math.sqrt(error[rows] @ error[rows])  # the 2-norm, as np.linalg.norm computes it
            if size > reach:  # a goal further away: aim at the point on the way within reach
                rhs[rows, 0] *= reach / size
        rhs[:, 1] = 0.0 if twist_ff is None else twist_ff
        JJt = J @ J.T
        w = math.sqrt(max(np.linalg.det(JJt), 0.0))
        damping = lam = self.damping_for(w)
        steps = J.T @ np.linalg.solve(JJt + (lam * lam) * self._eye if lam else JJt, rhs)
        dq = self._approach(steps[:, 0], steps[:, 1])
        weights = self._limit_weights(q, dq)
        if weights is not None:
            # a joint weighted to 0 removes a column; a damping floor keeps J W Jᵀ invertible
            lam = max(lam, 0.1 * self.config.damping_max)
            JW = J * weights
            steps = JW.T @ np.linalg.solve(JW @ J.T + (lam * lam) * self._eye, rhs)
            dq = self._approach(steps[:, 0], steps[:, 1])
        clipped = np.minimum(np.maximum(dq, self._k * (self.model.q_min - q)), self._k * (self.model.q_max - q))
        return IKResult(clipped, J, weights is not None or bool((clipped != dq).any()), damping, w)

    def _approach(self, dq_error: np.ndarray, dq_ff: np.ndarray) -> np.ndarray:
        """``dq_ff + k_p · δq``, scaled down (keeping its direction) onto the braking curve
        ``|q̇| ≤ √(2 A d)`` toward the goal (module docstring)."""
        dq = dq_ff + self._k * dq_error
        speed = math.sqrt(dq @ dq)
        if speed == 0.0:
            return dq
        u = dq / speed
        ahead = max(float(dq_error @ u), 0.0)
        across, decel = np.abs(u, out=self._across), self._decel
        decel.fill(np.inf)  # a joint with u_i = 0 bounds no deceleration
        np.divide(self._approach_decel, across, out=decel, where=across > 0.0)
        limit = math.sqrt(2.0 * float(decel.min()) * ahead)
        return dq * (limit / speed) if speed > limit else dq

    def _limit_weights(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray | None:
        """Weights (distance/margin)² for joints inside the margin moving toward the limit."""
        to_max = self.model.q_max - q
        to_min = q - self.model.q_min
        if min(to_max.min(), to_min.min()) >= self._margin:  # no joint inside its margin
            return None
        near = ((to_max < self._margin) & (dq > 0)) | ((to_min < self._margin) & (dq < 0))
        if not near.any():
            return None
        distance = np.where(dq > 0, to_max, to_min)
        return np.where(near, np.clip(distance / self._margin, 0.0, 1.0) ** 2, 1.0)
