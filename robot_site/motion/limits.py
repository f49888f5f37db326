"""The one limit guard: :class:`LimitGuard`, the last check of every joint set-point, used by the
trajectory stage (on Ruckig's output, :mod:`robot_site.motion.trajectory`) and by every driver
(on what it is asked to send, :mod:`robot_site.drivers`).

A set-point passes if it is finite and inside the model's limits:

* position ``q_min ≤ q ≤ q_max`` and velocity ``q̇_lower(q) ≤ q̇ ≤ q̇_upper(q)``, always: the
  model's velocity bounds at the set-point's own position
  (:meth:`~robot_site.kinematics.model.RobotModel.velocity_bounds`: ``∓q̇_max``, or the FR3's
  limits that shrink near its position limits);
* given the acceleration ``q̈`` (the trajectory's), ``|q̈| ≤ q̈_max`` and the jerk as the change of
  acceleration per cycle, ``|Δq̈| / Δt ≤ j_max``;
* from the positions alone, up to ``differences`` finite differences over the cycle ``Δt``
  (``|Δq| ≤ q̇_max Δt``, ``|Δ²q| ≤ q̈_max Δt²``, ``|Δ³q| ≤ j_max Δt³``, which hold for every
  sampled trajectory within those limits): what a driver can check of a stream of positions; the
  first difference within the velocity bounds at the previous set-point's position (the loosest
  along the step, as they only shrink toward a limit);
* where the model has Cartesian limits (:class:`~robot_site.kinematics.model.CartesianLimitSpec`),
  the TCP's twist ``J(q) q̇`` within the speed limits and its first and second differences over
  ``Δt`` within the acceleration and jerk limits (translation and rotation, on the norms).

Limits are widened by the relative tolerance ``rtol`` (floating-point rounding). The test is one
conjunction of ``<=`` comparisons, so a NaN anywhere fails it. A set-point that passes becomes the
one the next is judged against; one that fails changes nothing, and :meth:`LimitGuard.check`
says what is wrong.
"""

from __future__ import annotations

import numpy as np

from robot_site.kinematics.model import RobotModel

#: absolute slack of the velocity limit (rad/s), the jerk limit (rad/s³), the finite-difference
#: bounds (rad) and the Cartesian limits (m or rad, per second to the power of their order)
VELOCITY_SLACK_RAD_S = 1e-12
JERK_SLACK = 1e-9
DIFFERENCE_SLACK_RAD = 1e-12
CARTESIAN_SLACK = 1e-9
#: the finite differences' names, by order
DIFFERENCE_NAMES = ("velocity", "acceleration", "jerk")
#: the TCP's motion, by order (speed, acceleration, jerk)
CARTESIAN_NAMES = ("speed", "acceleration", "jerk")


class LimitGuard:
    """``check(q, dq, ddq=None) -> None | what is wrong`` for one set-point per cycle ``dt_s``;
    ``reset(q)`` starts at rest at ``q`` (module docstring)."""

    def __init__(self, model: RobotModel, dt_s: float, rtol: float, differences: int = 0):
        if not 0 <= differences <= len(DIFFERENCE_NAMES):
            raise ValueError(f"differences: expected 0..{len(DIFFERENCE_NAMES)}, got {differences}")
        self.model, self.dt_s, self.differences = model, dt_s, differences
        self._tol = tol = 1.0 + rtol
        self._ddq_lim = model.ddq_max * tol
        self._jerk_lim = model.dddq_max * tol + JERK_SLACK
        limits = (model.ddq_max * dt_s**2, model.dddq_max * dt_s**3)  # the first difference's: _velocity_ok
        self._difference_lim = [lim * tol + DIFFERENCE_SLACK_RAD for lim in limits[:max(differences - 1, 0)]]
        self._history = [np.zeros(model.n)] * 3  # the last three set-points, newest first
        self._ddq_prev = np.zeros(model.n)
        c = model.cartesian
        #: (speed, acceleration, jerk) limits of translation (m) and rotation (rad), widened
        self._cartesian_lim = None if c is None else (
            np.array([[c.tcp_speed_m_s, c.rotation_speed_rad_s],
                      [c.tcp_acceleration_m_s2, c.rotation_acceleration_rad_s2],
                      [c.tcp_jerk_m_s3, c.rotation_jerk_rad_s3]]) * tol + CARTESIAN_SLACK)
        self._twist_prev = np.zeros(6)  # the TCP's twist and its rate at the last set-point
        self._twist_rate_prev = np.zeros(6)

    def reset(self, q: np.ndarray) -> None:
        """The arm at rest at ``q``: the set-points before it were ``q``."""
        self._history = [np.array(q, float)] * 3
        self._ddq_prev[:] = 0.0
        self._twist_prev[:] = 0.0
        self._twist_rate_prev[:] = 0.0

    def _velocity_ok(self, q: np.ndarray, dq: np.ndarray, slack: float = VELOCITY_SLACK_RAD_S) -> np.ndarray:
        """Per joint: ``dq`` (rad/s) within the velocity bounds at ``q`` (rad), widened."""
        lo, hi = self.model.velocity_bounds(q)
        return (dq >= lo * self._tol - slack) & (dq <= hi * self._tol + slack)

    def _cartesian(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The TCP's twist and its first two differences over ``Δt`` (3 × 6), and which of their
        translation and rotation norms are within the limits (3 × 2); None without limits."""
        if self._cartesian_lim is None:
            return None
        twist = self.model.tcp_twist(q, dq)
        rate = (twist - self._twist_prev) / self.dt_s
        motion = np.array([twist, rate, (rate - self._twist_rate_prev) / self.dt_s])
        norms = np.sqrt(np.add.reduceat(motion * motion, [0, 3], axis=1))  # translation, rotation
        return motion, norms <= self._cartesian_lim

    def _differences(self, q: np.ndarray) -> list[np.ndarray]:
        """The first ``differences`` finite differences of the positions ending at ``q`` (rad)."""
        if not self.differences:
            return []
        q1, q2, q3 = self._history
        d1 = q - q1
        if self.differences == 1:
            return [d1]
        d2 = d1 - (q1 - q2)
        return [d1, d2, d2 - ((q1 - q2) - (q2 - q3))][:self.differences]

    def check(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray | None = None) -> str | None:
        """None if the set-point (rad, rad/s, rad/s²) is within every limit, else what is wrong."""
        m = self.model
        ok = (q >= m.q_min) & (q <= m.q_max) & self._velocity_ok(q, dq)
        jerk = None
        if ddq is not None:
            jerk = np.abs(ddq - self._ddq_prev) / self.dt_s
            ok &= (np.abs(ddq) <= self._ddq_lim) & (jerk <= self._jerk_lim)
        differences = self._differences(q)
        step_ok = None
        if differences:
            step_ok = self._velocity_ok(self._history[0], differences[0] / self.dt_s, DIFFERENCE_SLACK_RAD / self.dt_s)
            ok &= step_ok
        for d, lim in zip(differences[1:], self._difference_lim):
            ok &= np.abs(d) <= lim
        cartesian = self._cartesian(q, dq)
        if ok.all() and (cartesian is None or cartesian[1].all()):
            if self.differences:
                self._history = [np.array(q, float), *self._history[:2]]
            if ddq is not None:
                self._ddq_prev[:] = ddq
            if cartesian is not None:
                self._twist_prev[:], self._twist_rate_prev[:] = cartesian[0][0], cartesian[0][1]
            return None
        if not (np.isfinite(q).all() and np.isfinite(dq).all() and (ddq is None or np.isfinite(ddq).all())):
            return "not finite"
        if (q < m.q_min).any() or (q > m.q_max).any():
            return f"position {np.round(q, 5).tolist()} rad outside the joint limits"
        if not self._velocity_ok(q, dq).all():
            lo, hi = m.velocity_bounds(q)
            return (f"velocity {np.round(dq, 5).tolist()} rad/s beyond the limits at that position "
                    f"({np.round(lo, 5).tolist()} .. {np.round(hi, 5).tolist()} rad/s)")
        if ddq is not None and (np.abs(ddq) > self._ddq_lim).any():
            return f"acceleration {np.round(ddq, 5).tolist()} rad/s² beyond the limits"
        if jerk is not None and (jerk > self._jerk_lim).any():
            return f"jerk {np.round(jerk, 3).tolist()} rad/s³ beyond the limits"
        if step_ok is not None and not step_ok.all():
            return f"velocity beyond the limits (finite difference {np.abs(differences[0]).max():.3g} rad)"
        for name, d, lim in zip(DIFFERENCE_NAMES[1:], differences[1:], self._difference_lim):
            if (np.abs(d) > lim).any():
                return f"{name} beyond the limits (finite difference {np.abs(d).max():.3g} rad)"
        motion, within = cartesian
        order, part = np.argwhere(~within)[0]
        value = np.linalg.norm(motion[order, 3 * part:3 * part + 3])
        return (f"TCP {('translation', 'rotation')[part]} {CARTESIAN_NAMES[order]} {value:.4g} "
                f"{('m', 'rad')[part]}/s{('', '²', '³')[order]} beyond the limit {self._cartesian_lim[order, part]:.4g}")
