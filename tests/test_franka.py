"""The FR3 driver against franky-sim: a simulated FR3 in a separate process, reached through
libfranka's own network protocol (no mock of the robot's protocol)."""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
import pytest

from experiment.franka_sim import FrankySim, free_loopback_host
from robot_site.drivers.franka import FrankaDriver, FrankaUnavailable, check_host
from robot_site.link import FAULT, HOLD, TRACK
from robot_site.loader import load_robot
from tests.franka_support import RealTimeSite, circle, sim_config

franky = pytest.importorskip("franky")

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    with FrankySim(log_file=tmp_path_factory.mktemp("franky") / "sim.log") as s:
        yield s


@pytest.fixture
def fresh_sim(tmp_path):
    with FrankySim(log_file=tmp_path / "sim.log") as s:
        yield s


def test_fr3_model_agrees_with_libfranka_model_at_100_random_postures(sim):
    """The site's FK (Franka's DH table + the hand's TCP) against libfranka's own model."""
    model = load_robot("fr3")
    robot = franky.Robot(sim.host, realtime_config=franky.RealtimeConfig.Ignore)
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
    with pytest.raises(FrankaUnavailable, match=host):
        FrankaDriver(load_robot("fr3"), host, sim_config(), 500.0)
    assert time.monotonic() - start < 5.0


def test_start_reads_the_arm_and_commands_stay_where_it_is(sim):
    site = RealTimeSite(sim)
    try:
        q0, _ = site.driver.read_joints()
        assert site.model.within_limits(q0)
        site.run(0.5)  # no station: HOLD, the set-point stays at the measured start
        commanded = np.array([entry[3] for entry in site.log if entry[2]])
        assert len(commanded) > 100
        assert np.abs(commanded - q0).max() < 1e-6
        assert site.driver.fault() is None and site.driver.violations == 0
    finally:
        site.close()
