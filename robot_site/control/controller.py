"""The robot site's control cycle: modes → mapping (AMT) → virtual pose → DLS IK → safety →
motion (Ruckig, position-limit braking, the limit guard) → driver.

:meth:`SiteController.step` is one cycle, deterministic: no threads, no Zenoh, no sleeping, no
clock of its own. The real-time CLI calls it from its fixed-rate loop with the wall-clock time;
the lock-step experiment calls it at 500 Hz of simulated time. One cycle:

1. :class:`~robot_site.intake.modes.ModeMachine` decides the mode from the new sample (if any), the
   station's liveliness, e-stop messages and the driver's fault.
2. Every ``rate_hz / camera.rate_hz`` cycles the EE camera measures ``d`` (AMT's distance).
3. A new hand sample gives, through :class:`~robot_site.mapping.amt.AdaptiveMultispaceTransform`, a
   TCP twist for the sample's interval ``Δt`` (with ``mapping = "position"``,
   :class:`~robot_site.mapping.position.PositionMapping`, a target pose), which
   :class:`~robot_site.mapping.virtual_pose.VirtualPose`, the owner of the desired TCP pose (the
   paper's *virtual position*), integrates over the next ``Δt``; each cycle it bounds the pose's
   lead over the arm (:mod:`robot_site.mapping.lead`) and keeps it inside the workspace box, whose
   floor is ``floor_clearance_m`` above the table (:func:`robot_site.safety.motion_safety.workspace_box`).
4. :class:`~robot_site.kinematics.ik.DampedLeastSquaresIK`: ``q̇_des`` from the pose error and the
   twist (an :class:`~robot_site.kinematics.ik.IKResult`);
   :class:`~robot_site.safety.motion_safety.MotionSafety` slows it near singularities and limits the speed at
   which the arm closes on itself, the table and the cell's obstacles (a velocity damper; a
   :class:`~robot_site.safety.motion_safety.SafetyResult`). Motion the damper holds back is
   dropped, not kept as lead: the virtual pose restarts at the arm's, so the arm leaves an
   obstacle as soon as the hand turns away (the feed-forward twist still carries the motion
   along the obstacle).
5. :class:`~robot_site.motion.trajectory.VelocityTrajectory` (Ruckig, velocity interface) makes the
   jerk-limited command and brakes before position limits; its
   :class:`~robot_site.motion.limits.LimitGuard` checks it.
6. ``driver.command(q, q̇, gripper_closed)``; the gripper follows the newest sample's
   ``grip_closed`` while tracking and keeps its state in HOLD/ESTOP.

In HOLD/ESTOP the joint velocity target is 0 (a jerk-limited stop) and the desired pose is
frozen at the last commanded pose; on resume it restarts there, with the hand re-referenced.
A command that fails the limit check, a Ruckig error or a driver fault latches FAULT and no
further command is sent, until an authorised recovery request (``step(recover=...)``, from
``hmi/<robot>/estop/recover``) finds the cause gone: the driver clears its fault
(``RobotDriver.recover``, for the FR3 libfranka's automatic error recovery, its process restarted
if it ended), then the trajectory, its limit guard and the virtual pose restart at rest in HOLD
where the driver now holds the arm (``RobotDriver.held_joints``: for the FR3 its *measured*
joints, never a jump toward the last command), and TRACK follows fresh samples as after any
hold. The site starts there too: from the driver's held set-point, which the driver's limit
check stands at, so that the first command is judged as every later one. While the cause remains the request is refused: logged, counted
(``refused_recoveries``) and its reason added to the mode's.
"""

from __future__ import annotations

import logging

import numpy as np

from robot_site.camera.ee_camera import EECamera
from robot_site.config import SiteConfig
from robot_site.drivers.base import RobotDriver
from robot_site.intake.modes import ModeMachine
from robot_site.kinematics.ik import DampedLeastSquaresIK
from robot_site.kinematics.model import RobotModel
from robot_site.mapping.amt import AdaptiveMultispaceTransform, amt_scale
from robot_site.mapping.lead import lead_bound
from robot_site.mapping.position import PositionMapping
from robot_site.mapping.virtual_pose import VirtualPose
from robot_site.motion.trajectory import VelocityTrajectory
from robot_site.safety.motion_safety import MotionSafety, SafetyResult, workspace_box
from shared.geometry import quat_from_matrix
from shared.messages import MAX_TEXT, EStop, HandSample, Mode, RobotState, SlowDown

log = logging.getLogger(__name__)


class CycleOutput:
    """What one cycle did. One object, overwritten by every ``step``."""

    def __init__(self, n: int):
        self.mode = Mode.HOLD
        self.reason = ""
        self.q = np.zeros(n)
        self.dq = np.zeros(n)
        self.gripper_closed = False
        self.commanded = False
        self.distance_m: float | None = None
        #: why the arm was slowed: the safety stage's reasons, the IK's joint limit, the workspace box
        self.slowed: tuple[SlowDown, ...] = ()
        self.min_distance_m: float | None = None
        self.closest_pair = ""


class SiteController:
    """``step(now_s, sample, station_alive, estop) -> CycleOutput`` (module docstring). It holds
    the step's state; the ``driver`` and the ``ee_camera`` are handed to it and closed by whoever
    opened them (:class:`robot_site.site.Site`)."""

    def __init__(self, config: SiteConfig, model: RobotModel, driver: RobotDriver,
                 ee_camera: EECamera | None = None):
        self.config, self.model, self._driver, self._camera = config, model, driver, ee_camera
        c = config.control
        self.dt_s = 1.0 / c.rate_hz
        self.modes = ModeMachine(config.link)
        self.mapping = (PositionMapping(config.amt) if config.amt.mapping == "position"
                        else AdaptiveMultispaceTransform(config.amt))
        self.ik = DampedLeastSquaresIK(model, config.ik)
        self.trajectory = VelocityTrajectory(model, self.dt_s)
        self._camera_every = max(1, round(c.rate_hz / config.camera.rate_hz))
        self.safety = MotionSafety(model, config.safety, config.ik)
        lead = lead_bound(model, c.catch_up_s)
        log.info("the virtual pose leads the arm by at most %.3f m, %.3f rad (what it closes in %g s at its limits)",
                 lead.linear_m, lead.angular_rad, c.catch_up_s)
        box = workspace_box(model, config.safety, c)
        q = self._start_joints()
        self.trajectory.reset(q)  # raises ValueError outside the limits
        self._q_cmd = self.trajectory.output.position
        self.virtual = VirtualPose(model.fk(q), lead, box, self.dt_s)
        #: the safety stage's last report, and why the arm was slowed
        self._safety = SafetyResult(np.zeros(model.n), (), None, "")
        self._slowed: tuple[SlowDown, ...] = ()
        self._cycle = 0
        self.out = CycleOutput(model.n)
        self.out.q[:] = q
        self.gripper_closed = False
        self.distance_m: float | None = None
        self.last_sample: HandSample | None = None
        self.hand_seq: int | None = None
        self.hand_latency_s: float | None = None
        #: the recovery request being carried out (the driver still ``recovering``), or None
        self._recovery: EStop | None = None
        #: recovery requests that cleared FAULT, and that were refused (the cause remained)
        self.recoveries = 0
        self.refused_recoveries = 0

    @property
    def mode(self) -> Mode:
        """The mode now (:class:`~robot_site.intake.modes.ModeMachine`)."""
        return self.modes.mode

    @property
    def reason(self) -> str:
        """Why the site is in its mode."""
        return self.modes.reason

    def fault(self, reason: str) -> None:
        """Latch FAULT for ``reason`` (e.g. a cycle that raised): no further command."""
        self.modes.fault(reason)

    # -- one cycle --------------------------------------------------------------------------
    def step(self, now_s: float, sample: HandSample | None = None, station_alive: bool = True,
             estop: EStop | None = None, recover: EStop | None = None) -> CycleOutput:
        out, wd = self.out, self.modes
        was_tracking = wd.mode == Mode.TRACK
        mode = wd.update(now_s, sample, station_alive, estop, self._driver.fault())
        if mode == Mode.FAULT and (recover is not None or self._recovery is not None):
            mode = self._recover(recover)
        elif recover is not None:
            log.info("recovery requested by %s in %s: nothing to recover", recover.source, mode)
        out.mode, out.reason, out.commanded = mode, wd.reason, False
        if mode == Mode.FAULT:
            return out
        pose = self.model.fk(self._q_cmd)
        if self._camera is not None and self._cycle % self._camera_every == 0:
            self.distance_m = self._camera.distance(pose)
        self._cycle += 1
        resuming = mode == Mode.TRACK and not was_tracking
        if resuming:  # re-reference the hand: no twist from motion before the resume
            self.mapping.reset()
        if sample is not None:
            self.last_sample = sample
            if not sample.tracking:
                self.mapping.reset()
        virtual = self.virtual
        if mode == Mode.TRACK:
            if resuming:  # start from where the arm is
                virtual.restart(pose)
            motion = None
            if sample is not None:
                motion = self.mapping.update(sample, self.distance_m) if sample.tracking else None
                self.gripper_closed = sample.grip_closed
                self.hand_seq, self.hand_latency_s = sample.seq, max(0.0, now_s - sample.t_capture)
            step = virtual.step(pose, sample is not None, motion)
            ik = self.ik.solve(self._q_cmd, pose, step.pose, step.twist_ff)
            safety = self.safety.filter(self._q_cmd, ik.jacobian, ik.dq_rad_s, self.gripper_closed)
            if safety.holds_back:  # what the damper held back is dropped: no wind-up against an obstacle
                virtual.drop_lead(pose)
            self._slowed = (safety.slowed + ((SlowDown.JOINT_LIMIT,) if ik.at_joint_limit else ())
                            + ((SlowDown.WORKSPACE,) if step.clamped else ()))
        else:
            if was_tracking:
                self.mapping.reset()
            virtual.restart(pose)
            safety = self.safety.observe(self._q_cmd, self.gripper_closed)
            self._slowed = ()
        self._safety = safety
        return self._command(safety.dq_rad_s)

    def _recover(self, request: EStop | None) -> Mode:
        """Carry out a recovery request (module docstring); the mode after it."""
        wd, driver = self.modes, self._driver
        if request is not None:
            if self._recovery is not None:
                log.info("recovery requested by %s: one is under way", request.source)
                return wd.mode
            why = driver.recover()
            if why is not None:
                return self._refuse(request, why)
            self._recovery = request
            if driver.recovering:
                wd.recovery_under_way(request.source)
        if driver.recovering:
            return wd.mode
        request, self._recovery = self._recovery, None
        why = driver.fault()
        if why is not None:
            return self._refuse(request, why)
        q = self._start_joints()
        try:
            self.trajectory.reset(q)  # at rest where the driver holds the arm: the limit guard too
        except ValueError as exc:  # the measured joints outside the limits
            return self._refuse(request, str(exc))
        self._q_cmd = self.trajectory.output.position
        self.virtual.restart(self.model.fk(q))
        self.mapping.reset()
        self.recoveries += 1
        return wd.recovered(request.source)

    def _start_joints(self) -> np.ndarray:
        """Where the trajectory starts (rad): the set-point the driver holds the arm at, which its
        limit check stands at (``RobotDriver.held_joints``), not a later reading of the arm, which
        may have moved a little since (the first command would step by that much)."""
        q = self._driver.held_joints()
        measured, _ = self._driver.read_joints()
        log.info("starting at the driver's held set-point %s deg (the measured joints at most %.2f mrad from it)",
                 np.round(np.degrees(q), 2).tolist(), 1e3 * np.abs(measured - q).max())
        return q

    def _refuse(self, request: EStop, why: str) -> Mode:
        self.refused_recoveries += 1
        self.modes.recovery_refused(request.source, why)
        return Mode.FAULT

    def _command(self, dq_target: np.ndarray) -> CycleOutput:
        out, wd = self.out, self.modes
        traj = self.trajectory.update(dq_target)
        if traj.error is not None:
            wd.fault(traj.error)
            out.mode, out.reason = wd.mode, wd.reason
            return out
        self._driver.command(traj.position, traj.velocity, self.gripper_closed)
        out.q[:] = traj.position
        out.dq[:] = traj.velocity
        out.gripper_closed, out.commanded, out.distance_m = self.gripper_closed, True, self.distance_m
        out.slowed, out.min_distance_m, out.closest_pair = self._slowed, self._safety.min_distance_m, self._safety.closest_pair
        return out

    # -- telemetry --------------------------------------------------------------------------
    def state_message(self, seq: int, t: float, overruns: int = 0, rejected: int = 0) -> RobotState:
        """Telemetry (paper's robot side, in the base frame) at time ``t`` (UNIX s), with the
        real-time loop's ``overruns`` and the payloads the link ``rejected`` so far."""
        q, dq = self._driver.read_joints()
        pose = self.model.fk(q)
        sample = self.last_sample
        return RobotState(
            seq=seq, t=t,
            mode=self.modes.mode,
            reason=self.modes.reason[:MAX_TEXT],
            q_rad=tuple(q.tolist()),
            dq_rad_s=tuple(dq.tolist()),
            ee_position_m=tuple(pose[:3, 3].tolist()),
            ee_orientation_wxyz=tuple(quat_from_matrix(pose[:3, :3]).tolist()),
            distance_m=self.distance_m,
            amt_scale=amt_scale(self.distance_m, self.config.amt),
            gripper_closed=self.gripper_closed,
            hand_age_s=None if sample is None else max(0.0, t - sample.t_capture),
            overruns=overruns,
            rejected=rejected,
            violations=self._driver.violations,
            hand_seq=self.hand_seq,
            hand_latency_s=self.hand_latency_s,
            min_distance_m=self._safety.min_distance_m,
            closest_pair=self._safety.closest_pair[:MAX_TEXT],
            slowed=self._slowed,
        )

    @property
    def virtual_pose(self) -> np.ndarray:
        """The desired TCP pose (4×4, base frame): the paper's virtual position."""
        return self.virtual.pose.copy()

