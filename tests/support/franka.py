"""Helpers for the tests of the Franka driver against franky-sim (a separate process, as the
router is): the simulator, the driver on it, and the site's controller run in real time on it."""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
from hypothesis import strategies as st

from experiment.franka_sim import FrankySim
from robot_site.config import FrankaConfig, SiteConfig
from robot_site.control.controller import SiteController
from robot_site.drivers.franka import FrankaDriver
from robot_site.kinematics.loader import load_robot
from robot_site.kinematics.model import RobotModel
from shared.messages import EStop
from tests.support.site import hand_sample

RATE_HZ = 500.0
#: ``RealTimeSite.move_to``'s velocity target per rad left (1/s)
GOAL_GAIN_PER_S = 20.0

# Franka's "Limits for Franka Research 3" as libfranka's rate_limiting.h computes them
# (computeUpperLimitsJointVelocity / computeLowerLimitsJointVelocity, kLimitEps = 0.001), written
# out here apart from the robot file: upper(q) = min(v, max(0, -o + sqrt(c (u - q)))) - 0.001,
# lower(q) = max(-v, min(0, o - sqrt(c (q - l)))) + 0.001
FR3_V_MAX = np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26])
FR3_OFFSET = np.array([0.30, 0.20, 0.20, 0.30, 0.35, 0.35, 0.35])
FR3_COEFF = np.array([12.0, 5.17, 7.0, 8.0, 34.0, 11.0, 34.0])
FR3_UPPER = np.array([2.75010, 1.79180, 2.90650, -0.1458, 2.81010, 4.52050, 3.01960])
FR3_LOWER = np.array([-2.750100, -1.791800, -2.906500, -3.048100, -2.810100, 0.54092, -3.019600])
FR3_EPS = 0.001
#: translation (m) and rotation (rad): speed, acceleration, jerk
FR3_CARTESIAN = np.array([[3.0, 2.5], [9.0, 17.0], [4500.0, 8500.0]])
#: rounding in the checks (relative)
CHECK_RTOL = 1e-6


def fr3_velocity_bounds(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) joint velocity limits (rad/s) at ``q`` (rad), Franka's formula; 0 where
    the formula gives the wrong sign (standing still, libfranka's limiter moves back at 1 mrad/s)."""
    upper = np.minimum(FR3_V_MAX, np.maximum(0.0, -FR3_OFFSET + np.sqrt(np.maximum(0.0, FR3_COEFF * (FR3_UPPER - q)))))
    lower = np.maximum(-FR3_V_MAX, np.minimum(0.0, FR3_OFFSET - np.sqrt(np.maximum(0.0, FR3_COEFF * (q - FR3_LOWER)))))
    return np.minimum(lower + FR3_EPS, 0.0), np.maximum(upper - FR3_EPS, 0.0)


def _rotation_rates(R: np.ndarray, dt: float) -> np.ndarray:
    """The angular velocities (rad/s, base frame) from each rotation to the next."""
    return np.array([R[i] @ pin.log3(R[i].T @ R[i + 1]) for i in range(len(R) - 1)]) / dt


def assert_within_fr3_limits(model: RobotModel, q: np.ndarray, dt: float, dq: np.ndarray | None = None) -> None:
    """A stream of set-points ``q`` (one per ``dt``; with their velocities ``dq``) within the FR3's
    position limits, its joint velocity bounds (``dq`` at each position; each step at the
    position it starts from, the loosest along it) and, by finite differences of the TCP's
    poses (which bound the derivatives), its Cartesian speed, acceleration and jerk limits."""
    tol = CHECK_RTOL * FR3_V_MAX + 1e-9
    assert np.all((q >= model.q_min) & (q <= model.q_max))
    if dq is not None:
        lo, hi = fr3_velocity_bounds(q)
        assert np.all((dq >= lo - tol) & (dq <= hi + tol))
    lo, hi = fr3_velocity_bounds(q[:-1])
    step = np.diff(q, axis=0) / dt
    assert np.all((step >= lo - tol) & (step <= hi + tol))
    poses = np.array([model.fk(x) for x in q])
    rates = [np.diff(poses[:, :3, 3], axis=0) / dt, _rotation_rates(poses[:, :3, :3], dt)]
    for order in range(3):
        for part in range(2):
            peak = np.linalg.norm(rates[part], axis=1).max(initial=0.0)
            assert peak <= FR3_CARTESIAN[order, part] * (1 + CHECK_RTOL), (order, part, peak)
            rates[part] = np.diff(rates[part], axis=0) / dt


def near_limit_starts():
    """Starts near the joint limits: up to three joints (of 7), each ``(joint, gap_rad,
    toward_max)``, this far from its upper (or lower) position limit (:func:`near_limit_posture`)."""
    return st.lists(st.tuples(st.integers(0, 6), st.floats(0.03, 0.4), st.booleans()), min_size=1, max_size=3,
                    unique_by=lambda t: t[0])


def near_limit_posture(model: RobotModel, start) -> np.ndarray:
    """The home posture with the joints of ``start`` (:func:`near_limit_starts`) near their limits."""
    q = model.q_home.copy()
    for k, gap, up in start:
        q[k] = model.q_max[k] - gap if up else model.q_min[k] + gap
    return q


def sim_config(**overrides) -> FrankaConfig:
    """The driver's settings for the simulator: no realtime kernel here."""
    return FrankaConfig(realtime="ignore", **overrides)


def circle(radius_m: float = 0.04, period_s: float = 4.0, centre=(0.0, 0.0, 0.8)):
    """The synthetic hand's circle in the console's x-y plane: ``path(t_s) -> position``."""
    c = np.asarray(centre, float)

    def path(t_s: float) -> np.ndarray:
        a = 2 * np.pi * t_s / period_s
        return c + radius_m * np.array([np.cos(a) - 1.0, np.sin(a), 0.0])

    return path


class RealTimeSite:
    """The site's controller on the FR3 driver, stepped at ``RATE_HZ`` on the wall clock, fed
    synthetic hand samples at 30 Hz. ``record`` keeps, per cycle: the mode, the site's command,
    the measured joints (libfranka's state), libfranka's own commanded joints and the hand's width."""

    def __init__(self, sim: FrankySim | FrankaDriver, mapping: str = "direct", **driver_settings):
        self.model = load_robot("fr3")
        self.config = SiteConfig()
        self.config.robot.model, self.config.amt.mapping = "fr3", mapping
        #: on a simulator, a driver of its own (closed by ``close``); else the driver given, left open
        self._owns_driver = isinstance(sim, FrankySim)
        self.driver = (FrankaDriver(self.model, sim.host, sim_config(**driver_settings), RATE_HZ)
                       if self._owns_driver else sim)
        self.controller = SiteController(self.config, self.model, self.driver)
        self.seq = 0
        self.log: list[tuple] = []

    def run(self, duration_s: float, path=None, grip=lambda t: False, sample_hz: float = 30.0,
            station_alive: bool = True, until=None, estop: EStop | None = None, recover: EStop | None = None) -> None:
        """Step for ``duration_s`` (or until ``until(out)`` is true); ``path(t) -> position``
        (None: no samples) sampled at ``sample_hz``; ``estop`` and the recovery request ``recover``
        arrive with the first cycle."""
        next_sample = time.perf_counter()
        for t_rel in self._cycles(duration_s):
            sample = None
            if path is not None and time.perf_counter() >= next_sample:
                self.seq += 1
                sample = hand_sample(self.seq, time.time(), path(t_rel), grip_closed=grip(t_rel))
                next_sample += 1.0 / sample_hz
            out = self.controller.step(time.time(), sample, station_alive, estop, recover)
            estop = recover = None
            self._record(out.mode, out.commanded, out.q)
            if until is not None and until(out):
                return

    def move_to(self, q_goal: np.ndarray, timeout_s: float = 5.0, tolerance_rad: float = 1e-3) -> None:
        """Bring the site's command to rest within ``tolerance_rad`` of ``q_goal`` (rad) in joint
        space, on the wall clock: the controller's own trajectory (Ruckig, every limit of it)
        toward a velocity target proportional to what is left, every set-point through the
        driver and its guard. Between a test's runs; the arm's servo follows as it can."""
        trajectory, goal = self.controller.trajectory, np.asarray(q_goal, float)
        speed = self.model.dq_max
        for _ in self._cycles(timeout_s):
            out = trajectory.update(np.clip(GOAL_GAIN_PER_S * (goal - trajectory.output.position), -speed, speed))
            assert out.error is None, out.error
            self.driver.command(out.position, out.velocity, False)
            self._record(self.controller.mode, True, out.position)
            if np.abs(goal - out.position).max() < tolerance_rad and np.abs(out.velocity).max() < 1e-3:
                return
        raise AssertionError(f"the command not at rest at {goal.tolist()} within {timeout_s:g} s")

    def _cycles(self, duration_s: float):
        """Yield at ``RATE_HZ`` on the wall clock for ``duration_s`` (the time since the start, s)."""
        start = release = time.perf_counter()
        while (now := time.perf_counter()) - start < duration_s:
            if now < release:
                time.sleep(release - now)
            yield time.perf_counter() - start
            release += 1.0 / RATE_HZ

    def _record(self, mode, commanded: bool, q_command: np.ndarray) -> None:
        q, _ = self.driver.read_joints()
        self.log.append((time.perf_counter(), mode, commanded, q_command.copy(), q,
                         self.driver.commanded_joints(), self.driver.gripper_width_m))

    def tcp_error_mm(self, mode=None) -> np.ndarray:
        """Per cycle (of ``mode``, or all): distance (mm) from the measured TCP to the TCP of the
        site's command."""
        return np.array([1e3 * np.linalg.norm(self.model.fk(measured)[:3, 3] - self.model.fk(commanded)[:3, 3])
                         for _, m, _, commanded, measured, *_ in self.log if mode is None or m == mode])

    def sent(self) -> list[np.ndarray]:
        """Spy on the set-points the driver actually sends to libfranka (the call goes through)."""
        sent, send = [], FrankaDriver._send_target.__get__(self.driver)  # the driver's own, not an earlier spy

        def record(q):
            sent.append(np.array(q, float))
            send(q)

        self.driver._send_target = record
        return sent

    def close(self) -> None:
        if self._owns_driver:
            self.driver.close()
