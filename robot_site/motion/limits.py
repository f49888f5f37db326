"""The one limit guard: :class:`LimitGuard`, the last check of every joint set-point, used by the
trajectory stage (on Ruckig's output, :mod:`robot_site.motion.trajectory`) and by every driver
(on what it is asked to send, :mod:`robot_site.drivers`).

A set-point passes if it is finite and inside the model's limits:

* position ``q_min ≤ q ≤ q_max`` and velocity ``|q̇| ≤ q̇_max``, always;
* given the acceleration ``q̈`` (the trajectory's), ``|q̈| ≤ q̈_max`` and the jerk as the change of
  acceleration per cycle, ``|Δq̈| / Δt ≤ j_max``;
* from the positions alone, up to ``differences`` finite differences over the cycle ``Δt``
  (``|Δq| ≤ q̇_max Δt``, ``|Δ²q| ≤ q̈_max Δt²``, ``|Δ³q| ≤ j_max Δt³``, which hold for every
  sampled trajectory within those limits): what a driver can check of a stream of positions.

Limits are widened by the relative tolerance ``rtol`` (floating-point rounding). The test is one
conjunction of ``<=`` comparisons, so a NaN anywhere fails it. A set-point that passes becomes the
one the next is judged against; one that fails changes nothing, and :meth:`LimitGuard.check`
says what is wrong.
"""

from __future__ import annotations

import numpy as np

from robot_site.kinematics.model import RobotModel

#: absolute slack of the jerk limit (rad/s³) and of the finite-difference bounds (rad)
JERK_SLACK = 1e-9
DIFFERENCE_SLACK_RAD = 1e-12
#: the finite differences' names, by order
DIFFERENCE_NAMES = ("velocity", "acceleration", "jerk")


class LimitGuard:
    """``check(q, dq, ddq=None) -> None | what is wrong`` for one set-point per cycle ``dt_s``;
    ``reset(q)`` starts at rest at ``q`` (module docstring)."""

    def __init__(self, model: RobotModel, dt_s: float, rtol: float, differences: int = 0):
        if not 0 <= differences <= len(DIFFERENCE_NAMES):
            raise ValueError(f"differences: expected 0..{len(DIFFERENCE_NAMES)}, got {differences}")
        self.model, self.dt_s, self.differences = model, dt_s, differences
        tol = 1.0 + rtol
        self._dq_lim = model.dq_max * tol
        self._ddq_lim = model.ddq_max * tol
        self._jerk_lim = model.dddq_max * tol + JERK_SLACK
        limits = (model.dq_max * dt_s, model.ddq_max * dt_s**2, model.dddq_max * dt_s**3)
        self._difference_lim = [lim * tol + DIFFERENCE_SLACK_RAD for lim in limits[:differences]]
        self._history = [np.zeros(model.n)] * 3  # the last three set-points, newest first
        self._ddq_prev = np.zeros(model.n)

    def reset(self, q: np.ndarray) -> None:
        """The arm at rest at ``q``: the set-points before it were ``q``."""
        self._history = [np.array(q, float)] * 3
        self._ddq_prev[:] = 0.0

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
        ok = (q >= m.q_min) & (q <= m.q_max) & (np.abs(dq) <= self._dq_lim)
        jerk = None
        if ddq is not None:
            jerk = np.abs(ddq - self._ddq_prev) / self.dt_s
            ok &= (np.abs(ddq) <= self._ddq_lim) & (jerk <= self._jerk_lim)
        differences = self._differences(q)
        for d, lim in zip(differences, self._difference_lim):
            ok &= np.abs(d) <= lim
        if ok.all():
            if self.differences:
                self._history = [np.array(q, float), *self._history[:2]]
            if ddq is not None:
                self._ddq_prev[:] = ddq
            return None
        if not (np.isfinite(q).all() and np.isfinite(dq).all() and (ddq is None or np.isfinite(ddq).all())):
            return "not finite"
        if (q < m.q_min).any() or (q > m.q_max).any():
            return f"position {np.round(q, 5).tolist()} rad outside the joint limits"
        if (np.abs(dq) > self._dq_lim).any():
            return f"velocity {np.round(dq, 5).tolist()} rad/s beyond the limits"
        if ddq is not None and (np.abs(ddq) > self._ddq_lim).any():
            return f"acceleration {np.round(ddq, 5).tolist()} rad/s² beyond the limits"
        if jerk is not None and (jerk > self._jerk_lim).any():
            return f"jerk {np.round(jerk, 3).tolist()} rad/s³ beyond the limits"
        name, d = next((name, d) for name, d, lim in zip(DIFFERENCE_NAMES, differences, self._difference_lim)
                       if (np.abs(d) > lim).any())
        return f"{name} beyond the limits (finite difference {np.abs(d).max():.3g} rad)"
