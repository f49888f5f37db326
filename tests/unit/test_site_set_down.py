"""Setting a held object down (robot_site/safety/set_down.py): the held object may touch the table,
no faster than ``safety.set_down_speed_m_s``, and comes to rest there; lifting is free, and
with nothing held the tool keeps its own stop margin. In process, on the GRB3016: the safety
stage's output integrated as the arm would follow it."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from robot_site.config import SiteConfig
from robot_site.kinematics.loader import load_robot
from robot_site.safety.motion_safety import MotionSafety
from robot_site.safety.set_down import SET_DOWN_PRESS_M

DT_S = 0.002


@pytest.fixture(scope="module")
def site():
    config = SiteConfig()
    model = load_robot(config.robot.model)
    return config, model, MotionSafety(model, config.safety, config.ik)


def _posture(model, height_m: float, box_m) -> np.ndarray:
    """Joints putting the TCP straight above the home TCP, the held box's bottom ``height_m`` over the table."""
    q = model.q_home.copy()
    goal = model.fk(q).copy()
    goal[2, 3] = model.cell.table_z_m + height_m + box_m[2] / 2
    for _ in range(100):
        err = pin.log6(pin.SE3(np.linalg.inv(model.fk(q)) @ goal)).vector
        J = model.jacobian(q)
        R = model.fk(q)[:3, :3]
        q = q + np.linalg.pinv(J) @ np.concatenate([R @ err[:3], R @ err[3:]])
    assert np.allclose(model.fk(q), goal, atol=1e-9)
    return q


def _descend(site, q, speed_m_s: float, holding: bool, seconds: float, safety=None):
    """Ask the TCP to go straight down at ``speed_m_s`` for ``seconds``: the heights (m) of the
    held box's lowest corner over the table that the arm passes, and its last joints
    (``safety``: a stage of its own instead of the module's)."""
    _, model, shared = site
    safety = safety or shared
    heights = [safety.set_down.rows(model.fk(q), model.jacobian(q))[0].min()]
    for _ in range(round(seconds / DT_S)):
        J = model.jacobian(q)
        dq = np.linalg.pinv(J) @ np.array([0, 0, -speed_m_s, 0, 0, 0])
        q = q + safety.filter(q, J, dq, holding).dq_rad_s * DT_S
        heights.append(safety.set_down.rows(model.fk(q), model.jacobian(q))[0].min())
    return np.array(heights), q


def test_the_rate_rows_are_the_corners_rates(site):
    config, model, safety = site
    q = _posture(model, 0.01, config.safety.held_box_m) + np.radians([3, -2, 4, 5, -6, 7])
    h, rows = safety.set_down.rows(model.fk(q), model.jacobian(q))
    dq = np.random.default_rng(1).normal(size=model.n)
    eps = 1e-7
    h2, _ = safety.set_down.rows(model.fk(q + eps * dq), model.jacobian(q + eps * dq))
    assert (h2 - h) / eps == pytest.approx(rows @ dq, rel=1e-4, abs=1e-8)


def test_a_held_object_is_set_down_slowly_and_rests_on_the_table(site):
    """Asked down at 0.3 m/s from 5 cm: it comes down fast, meets the table no faster than the
    set-down speed, touches and stops within the press allowance."""
    config, model, safety = site
    box, speed = config.safety.held_box_m, config.safety.set_down_speed_m_s
    bottom, _ = _descend(site, _posture(model, 0.05, box), 0.3, holding=True, seconds=2.0)
    descent_m_s = -np.diff(bottom) / DT_S
    bound = safety.set_down.bound(bottom[:-1])
    assert np.all(descent_m_s <= bound * (1 + 1e-3) + 1e-6)  # one 2 ms Euler step of the linearised rate
    assert descent_m_s[:10].min() > 0.2  # far above the table it is not slowed
    assert descent_m_s[np.flatnonzero(bottom[:-1] <= 0.0)].max() <= speed * (1 + 1e-3)  # touches slowly
    assert bottom[-1] <= 0.0  # it touches the table ...
    assert bottom.min() >= -SET_DOWN_PRESS_M  # ... and is never pressed on further than the allowance
    assert descent_m_s[-50:].max() < 1e-4  # at rest


def test_lifting_a_held_object_is_free(site):
    config, model, _ = site
    q = _posture(model, 0.0, config.safety.held_box_m)
    bottom, _ = _descend(site, q, -0.2, holding=True, seconds=0.1)
    assert np.diff(bottom) / DT_S == pytest.approx(0.2, rel=1e-3)


def test_with_nothing_held_the_tool_keeps_its_own_stop_margin(site):
    """Not holding, the set-down bound is off: the tool–table pair's damper lets the arm come down
    faster, and stops it outside the tool's stop margin."""
    config, model, safety = site
    bottom, q = _descend(site, _posture(model, 0.05, config.safety.held_box_m), 0.3, holding=False, seconds=3.0)
    assert (-np.diff(bottom) / DT_S).max() > 2 * config.safety.set_down_speed_m_s
    near = safety.collision.update(q, False, np.inf)
    assert near.closest_pair == "tool–table"
    assert near.min_clearance_m >= 0.0


@pytest.mark.parametrize("grasp_below_middle_m", [0.006, -0.006])
def test_a_box_grasped_off_its_middle_is_set_down_on_its_own_bottom(site, grasp_below_middle_m):
    """The gripper closes on a box standing on the table with the TCP 6 mm below (or above) its
    middle: the held box is attached with its bottom on the table, not centred on the TCP, so that
    lifted 4 cm and asked down at 0.3 m/s the real box meets the table no faster than the set-down
    speed and comes to rest on it, within the press allowance."""
    config, model, _ = site
    box, speed = config.safety.held_box_m, config.safety.set_down_speed_m_s
    safety = MotionSafety(model, config.safety, config.ik)
    q = _posture(model, -grasp_below_middle_m, box)  # a box centred on the TCP would stand this low
    safety.filter(q, model.jacobian(q), np.zeros(model.n), holding=True)  # the grasp closes here
    bottom_at_grasp = safety.set_down.rows(model.fk(q), model.jacobian(q))[0].min()
    assert bottom_at_grasp == pytest.approx(0.0, abs=1e-9)
    lifted, q = _descend(site, q, -0.2, holding=True, seconds=0.2, safety=safety)
    assert lifted[-1] == pytest.approx(0.04, abs=1e-3)
    bottom, _ = _descend(site, q, 0.3, holding=True, seconds=2.0, safety=safety)
    descent_m_s = -np.diff(bottom) / DT_S
    assert descent_m_s[np.flatnonzero(bottom[:-1] <= 0.0)].max() <= speed * (1 + 1e-3)
    assert -SET_DOWN_PRESS_M <= bottom[-1] <= 0.0
    assert descent_m_s[-50:].max() < 1e-4


def test_a_box_grasped_high_above_the_table_stays_centred_on_the_tcp(site):
    config, model, _ = site
    safety = MotionSafety(model, config.safety, config.ik)
    q = _posture(model, 0.05, config.safety.held_box_m)
    safety.filter(q, model.jacobian(q), np.zeros(model.n), holding=True)
    assert safety.set_down.offset_m == pytest.approx(np.zeros(3))
    assert safety.set_down.rows(model.fk(q), model.jacobian(q))[0].min() == pytest.approx(0.05, abs=1e-9)
