"""Jerk-limited joint commands: Ruckig in velocity-control mode, plus the loop's own position-
limit braking; every command is then checked by the limit guard (:mod:`robot_site.motion.limits`)
before it is handed out.

Each control cycle :meth:`VelocityTrajectory.update` takes a joint velocity target (from the IK)
and returns the next command ``(q, q̇, q̈)`` one cycle ahead, following the Ruckig style: one
explicit input, one output object reused every cycle.

Why each limit holds, whatever the target:

* **velocity** -- the target is scaled uniformly into ``|q̇_t| ≤ q̇_max`` (keeping the TCP
  direction). Ruckig's time-optimal velocity profile never overshoots a target it can reach, and
  when the target drops below the velocity already committed (``q̇ + q̈|q̈|/2j``) it ramps the
  acceleration down at full jerk, which keeps that committed peak constant; so with targets
  inside the limit and a start at rest, ``|q̇| ≤ q̇_max`` always;
* **acceleration, jerk** -- Ruckig's ``max_acceleration`` and ``max_jerk``;
* **position** -- Ruckig's velocity interface does not know positions, so the loop keeps the
  invariant "a full time-optimal brake from the current state stays inside the limits". A target
  is first capped by the braking curve ``q̇ ≤ √(2 · ½q̈_max · distance)`` (smooth approach);
  then the candidate next state is checked with a second Ruckig that computes the brake to
  rest from it (``Trajectory.position_extrema``). A joint whose brake would leave the limits is
  given the target 0 instead: its brake profile from the current state, which the invariant
  already proved safe (Bellman: the rest of a time-optimal brake is the time-optimal brake).
  Synchronisation is off, so each joint's profile is independently time-optimal.

Every command is re-checked by :class:`~robot_site.motion.limits.LimitGuard` (finite numbers,
position, velocity, acceleration, jerk as ``Δq̈ / Δt``, at :data:`GUARD_RTOL`); one that fails
is the output's ``error``, and the controller sends it to no driver.
"""

from __future__ import annotations

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, Synchronization, Trajectory

from robot_site.kinematics.model import RobotModel
from robot_site.motion.limits import LimitGuard

#: Positions are kept this far inside the joint limits (rad): room for rounding.
LIMIT_EPS_RAD = 1e-6
#: Relative tolerance of the limit guard on Ruckig's output (floating-point rounding).
GUARD_RTOL = 1e-9


class TrajectoryOutput:
    """The next joint command (rad, rad/s, rad/s²) and what shaped it; ``error``: why there is
    none (Ruckig failed, or the command failed the limit guard). Reused every cycle."""

    def __init__(self, n: int):
        self.position = np.zeros(n)
        self.velocity = np.zeros(n)
        self.acceleration = np.zeros(n)
        #: joints whose target was replaced by a brake to keep the position limits
        self.braking = np.zeros(n, dtype=bool)
        self.error: str | None = None


class VelocityTrajectory:
    """Ruckig (``ControlInterface.Velocity``) from a joint velocity target to jerk-limited commands.

    ``reset(q)`` starts at rest at ``q``; ``update(target_velocity)`` advances one cycle ``dt_s``.
    """

    def __init__(self, model: RobotModel, dt_s: float):
        n = model.n
        self.n, self.dt_s = n, dt_s
        self.q_lo = model.q_min + LIMIT_EPS_RAD
        self.q_hi = model.q_max - LIMIT_EPS_RAD
        self.dq_max = model.dq_max
        self._brake_decel = 0.5 * model.ddq_max  # braking curve of the target cap
        self._otg = Ruckig(n, dt_s)
        self._inp = self._input(model)
        self._out = OutputParameter(n)
        self._brake_otg = Ruckig(n)
        self._brake_inp = self._input(model)
        self._brake_inp.target_velocity = [0.0] * n
        self._zero = [0.0] * n
        self._brake_traj = Trajectory(n)
        self.guard = LimitGuard(model, dt_s, GUARD_RTOL)
        self.output = TrajectoryOutput(n)

    @staticmethod
    def _input(model: RobotModel) -> InputParameter:
        inp = InputParameter(model.n)
        inp.control_interface = ControlInterface.Velocity
        inp.synchronization = Synchronization.No
        inp.max_velocity = model.dq_max.tolist()
        inp.max_acceleration = model.ddq_max.tolist()
        inp.max_jerk = model.dddq_max.tolist()
        inp.target_acceleration = [0.0] * model.n
        return inp

    def reset(self, q: np.ndarray) -> None:
        """Start at rest at ``q`` (must be inside the limits)."""
        q = np.asarray(q, float)
        if not (np.all(q >= self.q_lo) and np.all(q <= self.q_hi)):
            raise ValueError(f"start position {np.round(q, 4).tolist()} rad is outside the joint limits")
        self._inp.current_position = q.tolist()
        self._inp.current_velocity = [0.0] * self.n
        self._inp.current_acceleration = [0.0] * self.n
        out = self.output
        out.position[:] = q
        out.velocity[:] = 0.0
        out.acceleration[:] = 0.0
        out.braking[:] = False
        out.error = None
        self.guard.reset(q)

    def update(self, target_velocity: np.ndarray) -> TrajectoryOutput:
        """One cycle toward ``target_velocity`` (rad/s); the output holds the next command."""
        out = self.output
        q = out.position
        target = np.asarray(target_velocity, float)
        peak = float(np.max(np.abs(target) / self.dq_max))
        if not np.isfinite(peak):
            target = np.zeros(self.n)
        elif peak > 1.0:
            target = target / peak
        # braking curve toward each limit: v ≤ √(2 a d)
        v_hi = np.sqrt(2.0 * self._brake_decel * np.maximum(self.q_hi - q, 0.0))
        v_lo = np.sqrt(2.0 * self._brake_decel * np.maximum(q - self.q_lo, 0.0))
        target = np.minimum(np.maximum(target, -v_lo), v_hi)
        self._inp.target_velocity = target.tolist()
        if not self._step():
            return out
        unsafe = self._unsafe_brakes()
        out.braking[:] = unsafe
        if unsafe.any():
            target[unsafe] = 0.0
            self._inp.target_velocity = target.tolist()
            if not self._step():
                return out
            if self._unsafe_brakes(slack=0.5 * LIMIT_EPS_RAD).any():  # rounding only, still inside
                out.error = "position-limit brake failed: joint state beyond its braking distance"
                return out
        self._out.pass_to_input(self._inp)
        out.position[:] = self._out.new_position
        out.velocity[:] = self._out.new_velocity
        out.acceleration[:] = self._out.new_acceleration
        out.error = self.guard.check(out.position, out.velocity, out.acceleration)
        return out

    def _step(self) -> bool:
        result = self._otg.update(self._inp, self._out)
        if result not in (Result.Working, Result.Finished):
            self.output.error = f"Ruckig failed: {result}"
            return False
        return True

    def _unsafe_brakes(self, slack: float = 0.0) -> np.ndarray:
        """Joints whose time-optimal brake from the candidate state would leave the limits
        (kept ``LIMIT_EPS_RAD − slack`` inside the joint limits).

        The brake is computed from position 0 and shifted: Ruckig's velocity-interface position
        extrema always span 0 (ruckig 0.19: a brake from q = 2 moving down reports min 0), which
        is exact only when the brake starts at 0 -- and wrong for a joint whose range excludes 0
        (the Panda's elbow, -176°..-4°)."""
        b = self._brake_inp
        b.current_position = self._zero
        b.current_velocity = self._out.new_velocity
        b.current_acceleration = self._out.new_acceleration
        self._brake_otg.calculate(b, self._brake_traj)
        extrema = self._brake_traj.position_extrema
        start = np.asarray(self._out.new_position)
        lo = start + np.array([e.min for e in extrema])
        hi = start + np.array([e.max for e in extrema])
        return (lo < self.q_lo - slack) | (hi > self.q_hi + slack)
