"""The FR3 driver against franky-sim: a simulated FR3 in a separate process, reached through
libfranka's own network protocol (no mock of the robot's protocol)."""

from __future__ import annotations

import os
import time

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from experiment.franka_sim import FrankySim, free_loopback_host
from robot_site.config import check_host
from robot_site.drivers.base import ArmUnavailable
from robot_site.drivers.franka import FrankaDriver
from robot_site.kinematics.loader import load_robot
from shared.messages import EStop, Mode
from tests.support.franka import RealTimeSite, assert_within_fr3_limits, circle, near_limit_posture, sim_config

franky = pytest.importorskip("franky")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    with FrankySim(log_file=tmp_path_factory.mktemp("franky") / "sim.log") as s:
        yield s


def test_fr3_model_agrees_with_libfranka_model_at_100_random_postures(sim):
    """The site's FK (Franka's DH table + the hand's TCP) against libfranka's own model."""
    model = load_robot("fr3")
    # libfranka puts the calling thread under SCHED_FIFO even with RealtimeConfig.Ignore (as root):
    # this is the test process's main thread, which must get the normal scheduler back
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        robot = franky.Robot(sim.host, realtime_config=franky.RealtimeConfig.Ignore)
    finally:
        os.sched_setscheduler(0, policy, param)
    libfranka = robot.model
    state = robot.state
    F_T_EE, EE_T_K = state.F_T_EE, state.EE_T_K
    rng = np.random.default_rng(7)
    worst_mm = worst_deg = 0.0
    for _ in range(100):
        q = rng.uniform(model.q_min, model.q_max)
        for frame, ours in ((franky.Frame.Flange, model.flange_pose(q)), (franky.Frame.EndEffector, model.fk(q))):
            theirs = libfranka.pose(frame, q, F_T_EE, EE_T_K).matrix
            worst_mm = max(worst_mm, 1e3 * np.linalg.norm(ours[:3, 3] - theirs[:3, 3]))
            # the angle of the relative rotation (log map: arccos of the trace is ill-conditioned at 0)
            worst_deg = max(worst_deg, np.degrees(np.linalg.norm(pin.log3(ours[:3, :3].T @ theirs[:3, :3]))))
    assert worst_mm <= 0.1 and worst_deg <= 0.01, (worst_mm, worst_deg)


def test_bad_hosts_are_refused():
    for bad in ("", "1.2.3", "bad host", "-x.example", "a" * 64):
        with pytest.raises(ValueError):
            check_host(bad)
    assert check_host("172.16.0.2") == "172.16.0.2" and check_host("fr3.lab") == "fr3.lab"


def test_an_arm_that_is_not_there_is_a_clear_error_within_5_s():
    host = free_loopback_host()  # nothing listens there
    start = time.monotonic()
    with pytest.raises(ArmUnavailable, match=host):
        FrankaDriver(load_robot("fr3"), host, sim_config(), 500.0)
    assert time.monotonic() - start < 5.0


#: the measured TCP follows the site's commanded TCP within this while tracking the hand circle
#: (mm, every cycle): the 25 mm franky-sim's own tests allow. franky-sim's joint servo lags its
#: commanded position by about 0.1 s of simulated time, and on this shared 2-core host it runs at
#: 0.2-0.8x real time, which stretches that lag in wall time (measured here: median 4-7 mm,
#: largest 9-14 mm for the hand's 24 mm/s).
TRACKING_MAX_MM = 25.0
#: franky-sim on this shared host pauses up to ~0.15 s (its state stops, as a robot that does not
#: answer): the tests that are not about a lost connection allow that much
PAUSE_S = 0.3


def test_start_reads_the_arm_and_commands_stay_where_it_is(sim):
    site = RealTimeSite(sim, state_timeout_s=PAUSE_S)
    try:
        # the controller's set-point before its first cycle: where the driver holds the arm, the
        # joints libfranka read from it at the start
        q0 = site.controller.out.q.copy()
        assert site.model.within_limits(q0) and np.all(q0 == site.driver.held_joints())
        # that was the arm's position: a fresh reading agrees within what franky-sim's idle arm
        # sags under gravity until control holds it (at this posture up to 1.6 mrad measured)
        assert np.abs(site.driver.read_joints()[0] - q0).max() < 5e-3
        # no station: HOLD, the set-point stays at the start (250 cycles: 0.5 s at 500 Hz, longer
        # on a loaded host)
        site.run(5.0, until=lambda out: len(site.log) >= 250)
        commanded = np.array([entry[3] for entry in site.log if entry[2]])
        assert len(commanded) > 100
        assert np.abs(commanded - q0).max() < 1e-6
        assert site.driver.fault() is None and site.driver.violations == 0
    finally:
        site.close()


def test_the_site_drives_the_simulated_fr3_along_the_hand_circle_and_grips(sim):
    site = RealTimeSite(sim, state_timeout_s=PAUSE_S)
    try:
        site.run(10.0, circle(0.03, 8.0), grip=lambda t: 3.0 < t < 6.0)
        closed = min(entry[6] for entry in site.log)
        site.run(15.0, circle(0.03, 8.0), until=lambda out: site.driver.gripper_width_m > 0.07)
        assert site.driver.fault() is None, site.driver.fault()
        assert site.driver.violations == 0
        modes = [entry[1] for entry in site.log]
        assert modes.count(Mode.TRACK) > 0.5 * len(modes)
        err = site.tcp_error_mm(Mode.TRACK)
        assert err.max() <= TRACKING_MAX_MM, (np.median(err), err.max())
        travel = np.ptp([site.model.fk(entry[4])[:3, 3] for entry in site.log], axis=0)
        assert travel[:2].min() > 0.02  # it did move along the circle (measured)
        assert closed < 0.01 and site.driver.gripper_width_m > 0.07  # the hand closed, then opened
    finally:
        site.close()


def assert_at_rest(entries) -> None:
    """The last 0.5 s of ``entries`` (site log rows): libfranka's command at rest, and the arm
    (measured) within 2 mrad."""
    last = [entry for entry in entries if entry[0] >= entries[-1][0] - 0.5]
    assert np.abs(last[-1][5] - last[0][5]).max() < 1e-6
    assert np.abs(last[-1][4] - last[0][4]).max() < 2e-3


def assert_no_jump(site, since: int) -> None:
    """Every command sent from log row ``since`` on moved each joint at most one cycle's travel at
    its velocity limit, and the driver neither faulted nor violated a limit."""
    commands = np.array([entry[3] for entry in site.log[since:] if entry[2]])
    step = np.abs(np.diff(commands, axis=0)).max(axis=0)
    assert np.all(step <= site.model.dq_max / 500.0 * (1 + 1e-6))
    assert site.driver.fault() is None and site.driver.violations == 0


def test_link_cut_holds_the_arm_at_rest_and_it_resumes_without_a_jump(sim):
    site = RealTimeSite(sim, state_timeout_s=PAUSE_S)
    try:
        path = circle(0.03, 8.0)
        site.run(3.0, path)
        cut = len(site.log)
        site.run(2.0, None, station_alive=False)  # the station is gone: no samples, no liveliness
        held = site.log[cut:]
        assert held[-1][1] == Mode.HOLD
        assert_at_rest(held)
        resume = len(site.log)
        site.run(2.0, path)
        assert any(entry[1] == Mode.TRACK for entry in site.log[resume:])
        assert_no_jump(site, cut - 1)
    finally:
        site.close()


def test_an_estop_brakes_the_arm_to_rest_and_after_the_release_it_resumes_without_a_jump(sim):
    site = RealTimeSite(sim, state_timeout_s=PAUSE_S)
    try:
        path = circle(0.03, 4.0)
        site.run(2.0, path)
        assert site.log[-1][1] == Mode.TRACK
        engaged = len(site.log)
        site.run(2.0, path, estop=EStop(seq=1, t=time.time(), engage=True, source="test", reason="drill"))
        stopped = site.log[engaged:]
        assert all(entry[1] == Mode.ESTOP for entry in stopped)  # latched while the station streams on
        assert_at_rest(stopped)
        released = len(site.log)
        site.run(2.0, path, estop=EStop(seq=2, t=time.time(), engage=False, source="test"))
        assert any(entry[1] == Mode.TRACK for entry in site.log[released:])
        assert_no_jump(site, engaged - 1)
    finally:
        site.close()


def _hand_streams():
    """Random hand streams: a walk of jumps up to 0.3 m a sample (far beyond a hand's speed),
    the glove's grip and tracking flags at random."""
    step = st.tuples(*[st.floats(-0.3, 0.3)] * 3, st.booleans(), st.integers(0, 9))
    return st.lists(step, min_size=20, max_size=60)


#: franky-sim's arm for the random streams starts 0.05 rad (2.9°) from three joint limits: joint 4's
#: upper (the elbow stretched), joint 6's lower and joint 7's upper (``near_limit_posture``)
NEAR_LIMITS = [(3, 0.05, True), (5, 0.05, False), (6, 0.05, True)]
#: each stream starts with the command at rest this close to that posture (rad)
NEAR_START_RAD = 1e-3


@pytest.fixture(scope="module")
def fr3_near_limits(tmp_path_factory):
    """One franky-sim for the random streams, its arm started at rest near the limits, and one
    driver on it: control runs from the first stream to the last (franky-sim's arm, unlike an
    FR3, sags under gravity whenever it is not controlled: joint 6 by 70 mrad between two drivers)."""
    start = near_limit_posture(load_robot("fr3"), NEAR_LIMITS)
    with FrankySim(initial_q=start, log_file=tmp_path_factory.mktemp("franky") / "sim.log") as sim:
        driver = FrankaDriver(load_robot("fr3"), sim.host, sim_config(state_timeout_s=PAUSE_S), 500.0)
        try:
            yield driver, start
        finally:
            driver.close()


@settings(max_examples=3, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                HealthCheck.function_scoped_fixture])
@given(stream=_hand_streams())
def test_a_random_hand_stream_never_makes_the_driver_send_a_command_outside_the_fr3_limits(fr3_near_limits, stream):
    """From 0.05 rad of three joint limits, joint 6's among them (one simulator and one driver:
    before each stream the command is brought there, after it the site stops the arm), every
    set-point the driver sends, from the one it held the arm at, within the FR3's limits, its
    joint velocity bounds at each position and its Cartesian limits included, and the driver
    refused none. The first stream's site starts where the driver's start read the arm, which
    franky-sim's arm sags away from until control holds it (tens of mrad at joint 6 here): a
    site starting from a later reading stepped by more than the velocity bound near joint 6's
    limit allows in a cycle, and faulted. Three streams, each a few seconds of real time: the
    limit guard under random streams from drawn near-limit postures is the in-process tests'
    (test_site_fr3_limits), what this adds is libfranka's path from the guard to the arm."""
    driver, start = fr3_near_limits
    site = RealTimeSite(driver, mapping="position")
    try:
        # the site starts where the driver holds the arm: the first stream where libfranka read
        # it at the driver's start (franky-sim's arm sagging meanwhile), the others where the
        # last one left it; then its command is brought to rest at the start (checked too)
        held = driver.held_joints()
        assert np.all(site.controller.out.q == held)
        sent = site.sent()
        site.move_to(start, tolerance_rad=NEAR_START_RAD)
        moved = len(sent)
        position = np.array([0.0, 0.0, 0.8])
        steps = iter(stream)
        left = len(stream)

        def path(t):
            nonlocal position, left
            dx, dy, dz, _, _ = next(steps, (0.0, 0.0, 0.0, False, 0))
            left -= 1
            position = np.clip(position + (dx, dy, dz), -1.5, 1.5)
            return position

        # the whole stream at 30 Hz, and at least 150 commands to judge (a loaded host runs fewer
        # of the 500 Hz cycles in the stream's time)
        site.run(len(stream) / 30.0 + 5.0, path, grip=lambda t: bool(int(t * 7) % 2),
                 until=lambda out: left <= 0 and len(sent) - moved >= 150)
        assert left <= 0 and len(sent) - moved >= 150, (left, len(sent) - moved)
        # the station gone: the site's stop to rest, where the next stream's site starts
        site.run(3.0, station_alive=False, until=lambda out: np.abs(out.dq).max() < 1e-9)
        m, dt = site.model, 1.0 / 500.0
        q = np.array([held, *sent])  # from where the arm was held at rest: the first step too
        assert np.all((q >= m.q_min) & (q <= m.q_max))
        tol = 1.0 + 1e-6
        d1 = np.diff(q, axis=0)
        assert np.all(np.abs(d1) <= m.dq_max * dt * tol + 1e-12)
        assert np.all(np.abs(np.diff(d1, axis=0)) <= m.ddq_max * dt**2 * tol + 1e-12)
        assert np.all(np.abs(np.diff(d1, n=2, axis=0)) <= m.dddq_max * dt**3 * tol + 1e-12)
        assert_within_fr3_limits(m, q, dt)
        # what libfranka commanded the arm; franky-sim reports q_d = 0 in some of its first states
        # of a motion (outside the FR3's joint 4 and 6 limits: no command of the arm's)
        q_d = np.array([entry[5] for entry in site.log])
        q_d = q_d[np.abs(q_d).sum(axis=1) > 0.0]
        assert np.all((q_d >= m.q_min) & (q_d <= m.q_max))
        assert site.driver.violations == 0 and site.driver.fault() is None, site.driver.fault()
    finally:
        site.close()
