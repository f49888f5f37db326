"""The FR3's full limits: the joint velocity bounds that shrink near its position limits and the
TCP's Cartesian limits, enforced by the limit guard and kept by the site's trajectory (so the arm
slows near a limit rather than faults), checked here against Franka's published figures written
out independently of the robot file."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot_site.config import SiteConfig
from robot_site.control.controller import SiteController
from robot_site.drivers.sim import SimDriver
from robot_site.kinematics.loader import load_robot
from robot_site.motion.limits import LimitGuard
from robot_site.motion.trajectory import CartesianScale, VelocityTrajectory
from shared.messages import Mode
from tests.support.franka import (CHECK_RTOL, FR3_CARTESIAN, FR3_V_MAX, assert_within_fr3_limits,
                                  near_limit_posture, near_limit_starts)
from tests.support.franka import fr3_velocity_bounds as franka_bounds
from tests.support.site import T0, hand_sample

RATE_HZ = 500.0
DT = 1.0 / RATE_HZ


@pytest.fixture(scope="module")
def fr3():
    return load_robot("fr3")


def test_the_model_has_frankas_position_dependent_bounds(fr3):
    rng = np.random.default_rng(3)
    q = rng.uniform(fr3.q_min, fr3.q_max, size=(500, 7))
    lo, hi = fr3.velocity_bounds(q)
    want_lo, want_hi = franka_bounds(q)
    # the file's 2.62 rad/s is 150.1149 deg/s: 2e-8 rad/s apart
    np.testing.assert_allclose(lo, want_lo, atol=1e-6)
    np.testing.assert_allclose(hi, want_hi, atol=1e-6)
    # at each position limit the velocity toward it is (about) 0; away from it the full range
    lo_max, hi_max = fr3.velocity_bounds(fr3.q_max)
    assert np.all(hi_max < 0.004) and np.all(lo_max < -2.0)


def test_the_guard_refuses_a_velocity_beyond_the_bound_near_a_limit_and_takes_it_further_away(fr3):
    q = fr3.q_home.copy()
    q[3] = -0.30  # joint 4, 0.148 rad from its upper limit: bound 0.81 rad/s toward it

    def check(dq4: float) -> str | None:
        guard = LimitGuard(fr3, DT, 1e-9)
        guard.reset(q)
        dq = np.zeros(7)
        dq[3] = dq4
        return guard.check(q, dq)

    assert check(0.01) is None
    assert "beyond the limits at that position" in check(1.0)  # within the constant 2.62 rad/s
    # away from that limit the bound is not the one that refuses (the TCP's acceleration from rest is)
    assert "TCP translation acceleration" in check(-1.0)


def test_the_guard_refuses_tcp_speed_and_acceleration_beyond_frankas_cartesian_limits(fr3):
    guard = LimitGuard(fr3, DT, 1e-9)
    q = fr3.q_home.copy()
    q[3] = -1.5  # the elbow half stretched
    guard.reset(q)
    J = fr3.jacobian(q)
    # every joint at 0.8 of its velocity bound, each turning the way that moves the TCP along the
    # Jacobian's strongest direction: beyond 3.0 m/s
    u = np.linalg.svd(J[:3])[0][:, 0]
    lo, hi = fr3.velocity_bounds(q)
    dq = 0.8 * np.where(J[:3].T @ u > 0, hi, lo)
    assert np.linalg.norm(J[:3] @ dq) > 3.3
    problem = guard.check(q, dq)
    assert problem is not None and "TCP translation speed" in problem
    # 0.05 m/s from rest in one 2 ms cycle: 25 m/s², beyond 9 m/s²
    dq = np.linalg.pinv(J) @ np.array([0.05, 0, 0, 0, 0, 0])
    problem = guard.check(q, dq)
    assert problem is not None and "TCP translation acceleration" in problem
    # 0.01 m/s: 5 m/s², but from rest that is a jerk of 2500 m/s³ (limit 4500): passes
    dq = np.linalg.pinv(J) @ np.array([0.01, 0, 0, 0, 0, 0])
    assert guard.check(q, dq) is None


def _hand_streams():
    """Hand jumps up to 0.3 m a sample (far beyond a hand's speed), at 30 Hz, and the hand
    turning up to 0.6 rad a sample about a random axis."""
    step = st.tuples(*[st.floats(-0.3, 0.3)] * 3, *[st.floats(-0.6, 0.6)] * 3)
    return st.lists(step, min_size=15, max_size=40)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
@given(start=near_limit_starts(), stream=_hand_streams())
def test_random_hand_streams_near_the_joint_limits_never_make_a_command_beyond_the_fr3_limits(fr3, start, stream):
    """From a posture near up to three joint limits, a random hand stream (position mapping) for
    its length at 30 Hz, then 1 s: every command the driver receives is within Franka's joint
    velocity bounds at its position and, from the TCP's commanded poses, its speed, acceleration
    and jerk; the driver refused none and the site never faulted (it slowed instead)."""
    q0 = near_limit_posture(fr3, start)
    config = SiteConfig()
    config.robot.model, config.amt.mapping = "fr3", "position"
    driver = SimDriver(fr3, None, RATE_HZ, q0=q0)
    received = []
    command = driver.command

    def spy(q, dq, gripper_closed):
        received.append((np.array(q, float), np.array(dq, float)))
        command(q, dq, gripper_closed)

    driver.command = spy
    controller = SiteController(config, fr3, driver)
    now, seq, position, rotation = T0, 0, np.array([0.0, 0.0, 0.8]), np.eye(3)
    cycles = int((len(stream) / 30.0 + 1.0) * RATE_HZ)
    for k in range(cycles):
        now += DT
        sample = None
        if k % round(RATE_HZ / 30.0) == 0:
            step = stream[seq] if seq < len(stream) else (0.0,) * 6
            position = np.clip(position + step[:3], -1.5, 1.5)
            rotation = rotation @ pin.exp3(np.array(step[3:]))
            seq += 1
            sample = hand_sample(seq, now, position, tuple(pin.Quaternion(rotation).coeffs()[[3, 0, 1, 2]]))
        out = controller.step(now, sample)
        assert out.mode != Mode.FAULT, controller.reason
    assert driver.violations == 0 and driver.fault() is None
    q = np.array([c[0] for c in received])
    assert len(q) == cycles
    assert_within_fr3_limits(fr3, q, DT, np.array([c[1] for c in received]))
    # and it ran where the bounds shrink: some command's bound was below the constant maximum
    lo_all, hi_all = franka_bounds(q)
    assert np.any(np.minimum(hi_all, -lo_all) < FR3_V_MAX - 2e-3)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(start=near_limit_starts(), pushes=st.lists(st.tuples(*[st.floats(-1.0, 1.0)] * 7), min_size=2, max_size=5))
def test_velocity_targets_that_push_into_the_joint_limits_slow_the_trajectory_within_the_fr3_bounds(fr3, start, pushes):
    """The trajectory stage alone, as an IK without joint-limit avoidance would drive it: from a
    posture near up to three limits, each push (a fraction of the joint speed limits, toward or
    away from the limits, for 0.3 s) is followed, and every command stays within Franka's bounds
    at its position and the TCP's speed limits, and none fails the guard: the arm slows."""
    q0 = near_limit_posture(fr3, start)
    trajectory = VelocityTrajectory(fr3, DT)
    trajectory.reset(q0)
    commands = []
    for push in pushes:
        for _ in range(int(0.3 * RATE_HZ)):
            out = trajectory.update(np.array(push) * fr3.dq_max)
            assert out.error is None, out.error
            commands.append((out.position.copy(), out.velocity.copy()))
    q = np.array([c[0] for c in commands])
    dq = np.array([c[1] for c in commands])
    assert np.all((q >= fr3.q_min) & (q <= fr3.q_max))
    lo, hi = franka_bounds(q)
    tol = CHECK_RTOL * FR3_V_MAX + 1e-9
    assert np.all((dq >= lo - tol) & (dq <= hi + tol))
    twist = np.array([fr3.tcp_twist(x, v) for x, v in commands])
    assert np.linalg.norm(twist[:, :3], axis=1).max() <= FR3_CARTESIAN[0, 0]
    assert np.linalg.norm(twist[:, 3:], axis=1).max() <= FR3_CARTESIAN[0, 1]


def test_the_posture_scale_bounds_the_tcp_acceleration_and_jerk_and_beats_the_posture_free_one(fr3):
    """At random postures at rest, random joint accelerations and jerks inside the scaled limits
    (corners of the box among them) keep ``J q̈`` and ``J q⃛`` within 0.8 of Franka's limits; the
    factor is at least the posture-free one, and at home well above it."""
    scale = CartesianScale(fr3)
    rng = np.random.default_rng(7)
    for q in rng.uniform(fr3.q_min, fr3.q_max, size=(40, 7)):
        J = fr3.jacobian(q)
        s_acc, s_jerk = scale.at(J, q, np.zeros(7))
        assert s_acc >= scale.floor[0] and s_jerk >= scale.floor[1]
        u = np.vstack([rng.choice([-1.0, 1.0], size=(200, 7)), rng.uniform(-1.0, 1.0, size=(200, 7))])
        for limits, factor, order in ((fr3.ddq_max, s_acc, 1), (fr3.dddq_max, s_jerk, 2)):
            tcp = (u * limits * factor) @ J.T
            assert np.linalg.norm(tcp[:, :3], axis=1).max() <= 0.8 * FR3_CARTESIAN[order, 0] * (1 + CHECK_RTOL)
            assert np.linalg.norm(tcp[:, 3:], axis=1).max() <= 0.8 * FR3_CARTESIAN[order, 1] * (1 + CHECK_RTOL)
    home = scale.at(fr3.jacobian(fr3.q_home), fr3.q_home, np.zeros(7))
    assert min(home) >= 2.0 * max(scale.floor)
    # moving, the velocity-product term takes its share of the acceleration's budget
    assert scale.at(fr3.jacobian(fr3.q_home), fr3.q_home, np.full(7, 1.0))[0] < home[0]


def test_a_start_from_rest_at_home_is_sooner_with_the_posture_scale(fr3):
    """The TCP 0.5 mm along +x from rest at home (the joints toward ``J⁺ [0.1 m/s, 0…]``): sooner
    than with the posture-free factor on the joint limits, whose start is slower by its cube root."""
    dq = np.linalg.pinv(fr3.jacobian(fr3.q_home)) @ np.array([0.1, 0, 0, 0, 0, 0])
    start = fr3.fk(fr3.q_home)[0, 3]

    def cycles_to_half_mm(trajectory) -> int:
        trajectory.reset(fr3.q_home)
        for k in range(1, 200):
            out = trajectory.update(dq)
            assert out.error is None, out.error
            if fr3.fk(out.position)[0, 3] - start >= 0.5e-3:
                return k
        raise AssertionError("not 0.5 mm along in 0.4 s")

    posture = cycles_to_half_mm(VelocityTrajectory(fr3, DT))
    fixed = VelocityTrajectory(fr3, DT)
    fixed._cartesian = None  # the posture-free factor every cycle, as before the posture scale
    assert posture <= 0.85 * cycles_to_half_mm(fixed)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(q0=st.lists(st.floats(0.05, 0.95), min_size=7, max_size=7),
       switches=st.lists(st.tuples(st.lists(st.sampled_from([-1.0, 0.0, 1.0]), min_size=7, max_size=7),
                                   st.integers(1, 40)), min_size=3, max_size=12))
def test_full_speed_reversals_anywhere_keep_the_tcp_within_frankas_limits(fr3, q0, switches):
    """The trajectory alone from a random posture, its velocity target switched between the joint
    speed limits' corners (the hardest accelerations) every 1–40 cycles: no command fails the
    guard, and the commanded stream is within Franka's limits by finite differences of the TCP."""
    q = fr3.q_min + np.array(q0) * (fr3.q_max - fr3.q_min)
    trajectory = VelocityTrajectory(fr3, DT)
    trajectory.reset(q)
    commands = [q]
    for signs, cycles in switches:
        for _ in range(cycles):
            out = trajectory.update(np.array(signs) * fr3.dq_max)
            assert out.error is None, out.error
            commands.append(out.position.copy())
    assert_within_fr3_limits(fr3, np.array(commands), DT)


def test_a_joint_reversing_under_full_speed_keeps_the_tcp_rotation_within_its_limit(fr3):
    """Joints 1, 3 and 7 at full speed, then joint 3 reversed: on the way its motion of the TCP
    no longer cancels the others', so scaling only the target's twist let the TCP turn at
    2.5 rad/s and fail the guard; the whole way is bounded (0.8 of 2.5 rad/s)."""
    trajectory = VelocityTrajectory(fr3, DT)
    q = fr3.q_home.copy()
    q[4] = fr3.q_min[4] + 0.25
    trajectory.reset(q)
    peak = 0.0
    for push in ((1.0, 0, 1.0, 0, 0, 0, 0.5), (1.0, 0, -1.0, 0, 0, 0, 0.5)):
        for _ in range(int(1.2 * RATE_HZ)):
            out = trajectory.update(np.array(push) * fr3.dq_max)
            assert out.error is None, out.error
            peak = max(peak, np.linalg.norm(fr3.tcp_twist(out.position, out.velocity)[3:]))
    assert 1.9 < peak <= 0.8 * FR3_CARTESIAN[0, 1] * 1.01

def _ramp_to_rest_s(speed: float, acceleration: float, jerk: float) -> float:
    """The time-optimal jerk-limited ramp from a steady ``speed`` to rest (rad/s, rad/s², rad/s³)."""
    if speed * jerk >= acceleration ** 2:
        return speed / acceleration + acceleration / jerk
    return 2.0 * math.sqrt(speed / jerk)


@pytest.mark.parametrize("speed_rad_s", [0.1, 0.5])
def test_the_sites_stop_on_the_fr3_is_its_jerk_limited_ramp(fr3, speed_rad_s):
    """The site's part of an e-stop's time to rest (docs/franka.md): from a steady joint speed, the
    trajectory's target 0 brings every joint to rest no later than the jerk-limited ramp at the
    posture-free Cartesian factor (the slowest the trajectory ever plans) and no sooner than the
    ramp at the joints' full limits (no step to rest)."""
    floor_acc, floor_jerk = CartesianScale(fr3).floor
    for joint in range(fr3.n):
        trajectory = VelocityTrajectory(fr3, DT)
        trajectory.reset(fr3.q_home.copy())
        target = np.zeros(fr3.n)
        target[joint] = speed_rad_s
        for _ in range(round(1.5 / DT)):
            trajectory.update(target)
        assert trajectory.update(target).velocity[joint] == pytest.approx(speed_rad_s)
        cycles = 1
        while np.abs(trajectory.update(np.zeros(fr3.n)).velocity).max() > 1e-9:
            cycles += 1
        a, j = fr3.ddq_max[joint], fr3.dddq_max[joint]
        fastest = _ramp_to_rest_s(speed_rad_s, a, j)
        slowest = _ramp_to_rest_s(speed_rad_s, a * floor_acc, j * floor_jerk)
        assert fastest - DT <= cycles * DT <= slowest + DT, (joint, cycles * DT, fastest, slowest)
