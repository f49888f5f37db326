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
* **velocity near the position limits** (the FR3's, where the model's
  :meth:`~robot_site.kinematics.model.RobotModel.velocity_bounds` shrink toward each limit) --
  each cycle the target is capped by the bounds a cycle's travel ahead
  (:data:`BOUND_LOOKAHEAD_CYCLES`), less :data:`BOUND_MARGIN_RAD_S`, so the arm slows as it
  nears a limit; and the brake check below also samples the brake's velocity against the bounds
  at its positions (:data:`BRAKE_SAMPLES` intervals, each judged by its fastest end against its
  tightest position), so a joint that could not stop within them is braked instead;
* **Cartesian limits** (where the model has them: the TCP's speed, acceleration, jerk) -- the
  target is scaled uniformly (direction kept) so the TCP's speed and rotation speed are at most
  :data:`CARTESIAN_MARGIN` of their limits on the whole way from the current velocity to it, not
  only at it (:meth:`CartesianScale.speed_factor`: the joints reach their targets at different
  times, and a 7-joint arm's joints can cancel each other's motion of the TCP); Ruckig's joint
  acceleration and jerk limits are scaled, each cycle, by the largest factor that keeps the TCP
  within :data:`CARTESIAN_MARGIN` of its acceleration and jerk limits whatever the joints do
  inside them, at the command's posture (:class:`CartesianScale`): the worst case of ``‖J q̈‖`` over the box ``|q̈ᵢ| ≤ q̈ᵢ,max``
  is at one of its corners (a norm is convex), so it is the largest of ``‖J diag(q̈_max) σ‖`` over
  the sign vectors σ, translation and rotation apart; the acceleration's budget is what the
  velocity-product term ``J̇ q̇`` (:meth:`~robot_site.kinematics.model.RobotModel.tcp_drift`) leaves
  of it. The factor is rounded down to :data:`SCALE_STEP` and never below the posture-free one
  of :func:`cartesian_scale` (the bound ``‖J q̈‖ ≤ Σᵢ rᵢ |q̈ᵢ|``, ``rᵢ`` the length of the chain
  from joint i to the TCP): the FR3's is 0.129 there, 0.31 at its home posture. A posture moves
  little in a cycle, and a limit that falls below the acceleration a joint has is met at once
  (Ruckig takes it back to the limit in that cycle, a jerk far inside the joint's); the rest of
  the margin is for that and for the velocity-product terms of the jerk (``2 J̇ q̈ + J̈ q̇``), small
  against Franka's 4500 m/s³ at an arm's speeds;
* **position** -- Ruckig's velocity interface does not know positions, so the loop keeps the
  invariant "a full time-optimal brake from the current state stays inside the limits". A target
  is first capped by the braking curve ``q̇ ≤ √(2 · ½q̈_max · distance)`` (smooth approach);
  then the candidate next state is checked with a second Ruckig that computes the brake to
  rest from it (``Trajectory.position_extrema``). A joint whose brake would leave the limits is
  given the target 0 instead: its brake profile from the current state, which the invariant
  already proved safe (Bellman: the rest of a time-optimal brake is the time-optimal brake).
  Synchronisation is off, so each joint's profile is independently time-optimal. The invariant
  holds at the limits of the cycle that proved it: when a new cycle's Cartesian factor leaves a
  joint's brake unsafe, that cycle is planned again at the last cycle's limits.

Every command is re-checked by :class:`~robot_site.motion.limits.LimitGuard` (finite numbers,
position, velocity, acceleration, jerk as ``Δq̈ / Δt``, at :data:`GUARD_RTOL`); one that fails
is the output's ``error``, and the controller sends it to no driver.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
from ruckig import ControlInterface, InputParameter, OutputParameter, Result, Ruckig, Synchronization, Trajectory

from robot_site.kinematics.model import RobotModel
from robot_site.motion.limits import LimitGuard

#: Positions are kept this far inside the joint limits (rad): room for rounding.
LIMIT_EPS_RAD = 1e-6
#: Relative tolerance of the limit guard on Ruckig's output (floating-point rounding).
GUARD_RTOL = 1e-9
#: The velocity target stays this far inside the position-dependent velocity bounds (rad/s),
#: evaluated this many cycles ahead at the current velocity (module docstring).
BOUND_MARGIN_RAD_S = 0.01
BOUND_LOOKAHEAD_CYCLES = 2.0
#: Intervals at which a brake's velocity is checked against the position-dependent bounds.
BRAKE_SAMPLES = 16
#: Fraction of the Cartesian limits the trajectory plans to (module docstring).
CARTESIAN_MARGIN = 0.8
#: The per-cycle factor on the joint acceleration and jerk limits is rounded down to this step.
SCALE_STEP = 0.01


def cartesian_scale(model: RobotModel) -> tuple[float, float]:
    """The factors (acceleration, jerk), at most 1, on the joint limits that keep the TCP within
    :data:`CARTESIAN_MARGIN` of the model's Cartesian limits with every joint at its limit (module
    docstring); (1, 1) without Cartesian limits."""
    c = model.cartesian
    if c is None:
        return 1.0, 1.0
    m = model.model
    # the chain from joint i on: each later joint's placement, the flange's and the tool's offsets
    links = [np.linalg.norm(m.jointPlacements[int(j)].translation) for j in range(2, m.njoints)]
    tail = np.linalg.norm(m.frames[model.flange_frame_id].placement.translation) + np.linalg.norm(model.tool[:3, 3])
    reach = np.array([sum(links[i:]) for i in range(model.n)]) + tail  # m, joint i to the TCP
    scales = []
    for limits, linear, angular in ((model.ddq_max, c.tcp_acceleration_m_s2, c.rotation_acceleration_rad_s2),
                                    (model.dddq_max, c.tcp_jerk_m_s3, c.rotation_jerk_rad_s3)):
        scales.append(min(1.0, CARTESIAN_MARGIN * linear / float(reach @ limits),
                          CARTESIAN_MARGIN * angular / float(limits.sum())))
    return scales[0], scales[1]


class CartesianScale:
    """``at(J, q, dq) -> (acceleration, jerk)``: the factors, at most 1, on the joint limits that
    keep the TCP within :data:`CARTESIAN_MARGIN` of the model's Cartesian limits at the posture
    ``q`` (rad) with Jacobian ``J``, moving at ``dq`` (rad/s), whatever the joints do within the
    scaled limits; never below :func:`cartesian_scale`'s (module docstring)."""

    def __init__(self, model: RobotModel):
        self.model, c = model, model.cartesian
        self.floor = cartesian_scale(model)
        # the corners of the box of joint accelerations (jerks), one of each ±σ pair
        signs = np.array(list(itertools.product((1.0, -1.0), repeat=model.n - 1)))
        signs = np.hstack([np.ones((len(signs), 1)), signs])
        self._corners = np.vstack([signs * model.ddq_max, signs * model.dddq_max])
        self._parts = np.repeat(np.eye(2), 3, axis=0)  # sums a twist's squares: translation, rotation
        #: every corner of the box between two joint velocities: 1 takes the current one
        self._keep = np.array(list(itertools.product((1.0, 0.0), repeat=model.n)))
        self._move = 1.0 - self._keep
        self._speeds = CARTESIAN_MARGIN * np.array([c.tcp_speed_m_s, c.rotation_speed_rad_s])
        self._budgets = ((CARTESIAN_MARGIN * c.tcp_acceleration_m_s2, CARTESIAN_MARGIN * c.rotation_acceleration_rad_s2),
                         (CARTESIAN_MARGIN * c.tcp_jerk_m_s3, CARTESIAN_MARGIN * c.rotation_jerk_rad_s3))

    def at(self, J: np.ndarray, q: np.ndarray, dq: np.ndarray) -> tuple[float, float]:
        # the TCP's acceleration, then jerk, at each corner: the largest norms (translation, rotation)
        (acc_lin, acc_rot), (jerk_lin, jerk_rot) = np.sqrt(
            (np.square(self._corners @ J.T) @ self._parts).reshape(2, -1, 2).max(axis=1)).tolist()
        drift_lin, drift_rot = np.sqrt(np.square(self.model.tcp_drift(q, dq)) @ self._parts).tolist()
        (b_acc_lin, b_acc_rot), (b_jerk_lin, b_jerk_rot) = self._budgets
        acc = min(1.0, max(b_acc_lin - drift_lin, 0.0) / max(acc_lin, 1e-12),
                  max(b_acc_rot - drift_rot, 0.0) / max(acc_rot, 1e-12))
        jerk = min(1.0, b_jerk_lin / max(jerk_lin, 1e-12), b_jerk_rot / max(jerk_rot, 1e-12))
        return (max(math.floor(acc / SCALE_STEP) * SCALE_STEP, self.floor[0]),
                max(math.floor(jerk / SCALE_STEP) * SCALE_STEP, self.floor[1]))

    def speed_factor(self, J: np.ndarray, dq: np.ndarray, target: np.ndarray) -> float:
        """The largest factor ``s`` (at most 1) on the joint velocity ``target`` (rad/s) for which
        no corner of the box between ``dq`` and ``s · target`` has the TCP (Jacobian ``J``) faster
        than :data:`CARTESIAN_MARGIN` of its speed limits, or than that corner with the target 0,
        translation and rotation apart: each joint's velocity goes from ``dq`` toward its target
        on its own profile (no synchronisation), so the velocities on the way are in that box, and
        the TCP's speed, convex in them, is largest at a corner."""
        peak = np.maximum(np.abs(dq), np.abs(target))
        if np.all(np.sqrt(self._parts.T @ (J * J)) @ peak <= self._speeds):
            return 1.0  # even with every joint's share of the TCP's motion added up: the usual case
        a = self._keep @ (J * dq).T  # each corner's current part, and its target part
        b = self._move @ (J * target).T
        aa, ab, bb = np.stack([a * a, a * b, b * b]) @ self._parts
        # ‖a + s b‖² ≤ max(L², ‖a‖²): feasible on [0, root]
        room = np.maximum(self._speeds ** 2 - aa, 0.0)
        moving = bb > 1e-18
        root = (np.sqrt(ab * ab + bb * room) - ab)[moving] / bb[moving]
        return float(min(1.0, root.min(initial=1.0)))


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
        self.model, self.n, self.dt_s = model, n, dt_s
        self.q_lo = model.q_min + LIMIT_EPS_RAD
        self.q_hi = model.q_max - LIMIT_EPS_RAD
        self.dq_max = model.dq_max
        self._cartesian = None if model.cartesian is None else CartesianScale(model)
        self._bounded = model.spec.joint_velocity_bound is not None
        self._otg = Ruckig(n, dt_s)
        self._inp = self._input(model)
        self._out = OutputParameter(n)
        self._brake_otg = Ruckig(n)
        self._brake_inp = self._input(model)
        self._brake_inp.target_velocity = [0.0] * n
        # the joint acceleration and jerk limits planned with, their factors and the braking curve
        self._use_scales((1.0, 1.0) if self._cartesian is None else self._cartesian.floor)
        self._zero = [0.0] * n
        self._brake_traj = Trajectory(n)
        self.guard = LimitGuard(model, dt_s, GUARD_RTOL)
        self.output = TrajectoryOutput(n)

    def _input(self, model: RobotModel) -> InputParameter:
        inp = InputParameter(model.n)
        inp.control_interface = ControlInterface.Velocity
        inp.synchronization = Synchronization.No
        inp.max_velocity = model.dq_max.tolist()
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
        previous = self._scales
        if self._cartesian is not None:
            J = self.model.jacobian(q)
            scales = self._cartesian.at(J, q, out.velocity)
            if scales != previous:
                self._use_scales(scales)
        # braking curve toward each limit: v ≤ √(2 a d)
        v_hi = np.sqrt(2.0 * self._brake_decel * np.maximum(self.q_hi - q, 0.0))
        v_lo = np.sqrt(2.0 * self._brake_decel * np.maximum(q - self.q_lo, 0.0))
        if self._bounded:  # the position-dependent bounds a little ahead
            ahead = q + BOUND_LOOKAHEAD_CYCLES * self.dt_s * out.velocity
            lo, hi = self.model.velocity_bounds(ahead)
            v_hi = np.minimum(v_hi, np.maximum(hi - BOUND_MARGIN_RAD_S, 0.0))
            v_lo = np.minimum(v_lo, np.maximum(-lo - BOUND_MARGIN_RAD_S, 0.0))
        target = np.minimum(np.maximum(target, -v_lo), v_hi)
        if self._cartesian is not None:
            target = target * self._cartesian.speed_factor(J, out.velocity, target)
        self._inp.target_velocity = target.tolist()
        if not self._step():
            return out
        unsafe = self._unsafe_brakes()
        if unsafe.any() and self._scales != previous:  # the invariant holds at the last limits
            self._use_scales(previous)
            if not self._step():
                return out
            unsafe = self._unsafe_brakes()
        out.braking[:] = unsafe
        if unsafe.any():
            target[unsafe] = 0.0
            self._inp.target_velocity = target.tolist()
            if not self._step():
                return out
            # the brake from the current state, accepted last cycle: its positions again (rounding
            # only, still inside); its velocities are its tail's, judged then
            if self._unsafe_brakes(slack=0.5 * LIMIT_EPS_RAD, velocities=False).any():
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

    def _use_scales(self, scales: tuple[float, float]) -> None:
        """Plan (and brake) with the joint acceleration and jerk limits scaled by ``scales``."""
        self._scales = scales
        self.ddq_max, self.dddq_max = self.model.ddq_max * scales[0], self.model.dddq_max * scales[1]
        self._brake_decel = 0.5 * self.ddq_max  # braking curve of the target cap
        for inp in (self._inp, self._brake_inp):
            inp.max_acceleration = self.ddq_max.tolist()
            inp.max_jerk = self.dddq_max.tolist()

    def _unsafe_brakes(self, slack: float = 0.0, velocities: bool = True) -> np.ndarray:
        """Joints whose time-optimal brake from the candidate state would leave the limits
        (kept ``LIMIT_EPS_RAD − slack`` inside the joint limits), or, with ``velocities`` and
        position-dependent velocity bounds, exceed them on the way (:meth:`_brake_beyond_bounds`).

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
        unsafe = (lo < self.q_lo - slack) | (hi > self.q_hi + slack)
        if velocities and self._bounded and not self._brake_within_bounds_at_ends(lo, hi):
            unsafe |= self._brake_beyond_bounds(start)
        return unsafe

    def _brake_within_bounds_at_ends(self, q_lo: np.ndarray, q_hi: np.ndarray) -> bool:
        """Whether every joint's brake, from the candidate velocity, is within the bounds even
        at its extreme positions ``q_lo``, ``q_hi`` (rad): then it is all along (the bounds only
        shrink toward a limit, and a brake's velocity stays between 0 and the start's, but for a
        rise of ``q̈²/2j``), and the sampled check is not needed."""
        v = np.asarray(self._out.new_velocity)
        rise = self.ddq_max**2 / (2.0 * self.dddq_max)
        (lo, _), (_, hi) = np.moveaxis(np.stack(self.model.velocity_bounds(np.stack([q_lo, q_hi]))), 1, 0)
        return bool(np.all((np.maximum(v, 0.0) + rise <= hi) & (np.minimum(v, 0.0) - rise >= lo)))

    def _brake_beyond_bounds(self, start: np.ndarray) -> np.ndarray:
        """Joints whose brake (``self._brake_traj``, from position 0; ``start`` its true start)
        exceeds the velocity bounds: on each of :data:`BRAKE_SAMPLES` intervals, its fastest
        end against the bounds at its position nearest the limit it moves toward (the bounds
        only shrink toward a limit; a brake's speed only falls, after at most a rise of
        ``q̈²/2j`` at its start, allowed for on the first interval)."""
        traj = self._brake_traj
        samples = [traj.at_time(traj.duration * k / BRAKE_SAMPLES) for k in range(BRAKE_SAMPLES + 1)]
        q = start + np.array([p for p, _, _ in samples])
        v = np.array([v for _, v, _ in samples])
        v_top, v_bottom = np.maximum(v[1:], v[:-1]), np.minimum(v[1:], v[:-1])
        rise = self.ddq_max**2 / (2.0 * self.dddq_max)
        v_top[0] += rise
        v_bottom[0] -= rise
        lo, _ = self.model.velocity_bounds(np.minimum(q[1:], q[:-1]))
        _, hi = self.model.velocity_bounds(np.maximum(q[1:], q[:-1]))
        return ((v_top > hi) | (v_bottom < lo)).any(axis=0)
