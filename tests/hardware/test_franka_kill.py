"""The FR3 driver when franky-sim dies mid-motion. A module of its own, so that no other simulator
runs beside the one it kills: an idle franky-sim takes 30 % of a core, and two of them starved
the driver's bridge into a false "no state" before the kill."""

from __future__ import annotations

import importlib.util
import time

import pytest

from experiment.franka_sim import FrankySim
from shared.messages import Mode
from tests.support.franka import RealTimeSite, circle

if importlib.util.find_spec("franky_sim") is None:
    pytest.skip("franky-sim (the test extra) is not installed", allow_module_level=True)

pytestmark = pytest.mark.slow


@pytest.fixture
def fresh_sim(tmp_path):
    with FrankySim(log_file=tmp_path / "sim.log") as s:
        yield s


def test_the_simulator_killed_mid_motion_faults_within_100_ms_and_nothing_more_is_sent(fresh_sim):
    site = RealTimeSite(fresh_sim)
    try:
        path = circle(0.03, 4.0)
        site.run(1.5, path)
        assert site.log[-1][1] == Mode.TRACK
        fresh_sim.kill()
        killed = time.perf_counter()
        site.run(2.0, path, until=lambda out: out.mode == Mode.FAULT)
        faulted = site.log[-1][0]
        assert site.log[-1][1] == Mode.FAULT
        assert faulted - killed <= 0.1, faulted - killed
        assert "FR3" in site.controller.reason
        commands = site.driver.commands
        after = len(site.log)
        site.run(1.0, path)  # the station keeps sending: no TRACK, no command
        assert all(entry[1] == Mode.FAULT and not entry[2] for entry in site.log[after:])
        assert site.driver.commands == commands
    finally:
        site.close()
