"""The virtual pose's lead over the arm (robot_site/mapping/lead.py): what the arm closes in catch_up_s at
its limits; a lead within it is kept (a brisk movement arrives whole), a longer one is cut."""

from __future__ import annotations

import numpy as np
import pytest
from ruckig import InputParameter, Ruckig, Trajectory

from robot_site.kinematics.loader import load_robot
from robot_site.mapping.lead import cartesian_limits, lead_bound
from tests.support.site import Rig

P0 = np.array([0.0, 0.0, 0.8])  # hand at rest, console frame


@pytest.mark.parametrize("robot, linear_m, angular_rad", [("grb3016", 0.324, 1.638), ("puma560", 0.300, 1.112)])
def test_the_bound_is_the_rest_to_rest_motion_of_catch_up_s_at_the_arms_limits(robot, linear_m, angular_rad):
    model = load_robot(robot)
    bound = lead_bound(model, 1.0)
    assert bound.linear_m == pytest.approx(linear_m, abs=1e-3)
    assert bound.angular_rad == pytest.approx(angular_rad, abs=1e-3)
    # Ruckig's time-optimal rest-to-rest motion over the bound at the slowest direction's limits lasts catch_up_s
    inp, traj = InputParameter(1), Trajectory(1)
    v, a, j = cartesian_limits(model, model.q_home, angular=False)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
    inp.current_position, inp.target_position = [0.0], [bound.linear_m]
    Ruckig(1).calculate(inp, traj)
    assert traj.duration == pytest.approx(1.0, abs=1e-6)
    assert lead_bound(model, 0.5).linear_m < bound.linear_m < lead_bound(model, 2.0).linear_m


def _fast_move(rig: Rig, delta, duration_s: float) -> float:
    """The hand moves by ``delta`` (console, m) in ``duration_s``; returns the largest lead (m)."""
    delta = np.asarray(delta, float)
    lead = 0.0
    for k in range(int(duration_s * 30) + 16):
        s = min((k + 1) / (30 * duration_s), 1.0)
        rig.step(rig.sample(P0 + delta * s))
        for _ in range(round(500 / 30) - 1):
            rig.step()
        lead = max(lead, float(np.linalg.norm(rig.controller.virtual_pose[:3, 3] - rig.ee()[:3, 3])))
    return lead


def test_a_lead_the_arm_can_close_is_kept():
    rig = Rig(mapping="direct", camera=False)
    rig.run(0.3, lambda t: P0)
    start = rig.ee()[:3, 3].copy()
    delta = np.array([-0.2, 0.0, 0.0])  # 0.2 m to the robot's left in 0.2 s: 1 m/s, faster than the arm
    lead = _fast_move(rig, delta, 0.2)
    assert lead > 0.1, "the arm should trail this hand"
    rig.run(2.0, lambda t: P0 + delta)  # the hand still (a dropout would HOLD where the arm is)
    np.testing.assert_allclose(rig.ee()[:3, 3] - start, rig.R_bc @ delta, atol=1e-3)
    assert rig.driver.violations == 0


def test_a_lead_beyond_the_bound_is_cut_when_the_arm_is_held_back():
    rig = Rig(mapping="direct", camera=False)
    rig.run(0.3, lambda t: P0)
    bound = rig.controller.virtual.lead
    lead = _fast_move(rig, [0.0, -1.0, 0.0], 2.0)  # 1 m forward: beyond the arm's reach
    # the bound holds against the TCP at the start of a cycle; the arm measured here is one cycle on
    # (at most ~1.5 m/s × 2 ms away)
    assert lead <= bound.linear_m + 1.5 * rig.dt
    assert lead > 0.9 * bound.linear_m
    assert rig.driver.violations == 0
