"""The paper's pick-and-place (§6.1) through the whole site: a scripted closed-loop operator moves
the hand, the controller (AMT, direct or position) drives the sim arm, the world grasps and releases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_site.worlds.base import placement_error
from shared.geometry import matrix_from_rotation_vector, quat_from_matrix
from tests.support.site import Rig

P0 = np.array([0.0, 0.0, 0.8])


#: within this distance of a goal (m) the scripted operator waits for the arm to be still (joint
#: speeds under STILL_RAD_S, rad/s) before its next correction
SETTLE_WITHIN_M = 0.005
STILL_RAD_S = 0.005


class ScriptedOperator:
    """Looks at the TCP, moves the hand toward the next TCP goal at 30 Hz (never slower than
    1.5·v_min, so each motion registers), turns it about 'up' to align the claws."""

    def __init__(self, rig: Rig):
        self.rig = rig
        self.hand = P0.copy()
        self.R_hand = np.eye(3)
        self.grip = False

    def _tcp_yaw(self) -> float:
        R = self.rig.ee()[:3, :3]
        return math.atan2(R[1, 0], R[0, 0])

    def _frame(self, v_base: np.ndarray, w_up: float) -> None:
        """One camera frame: move the hand (its velocity mapped back into the console frame),
        publish the sample, let the site run until the next frame."""
        rig, period = self.rig, 1.0 / 30.0
        self.hand = self.hand + rig.R_bc.T @ v_base * period
        self.R_hand = matrix_from_rotation_vector(rig.R_bc.T @ [0, 0, w_up * period]) @ self.R_hand
        rig.step(rig.sample(self.hand, orientation=quat_from_matrix(self.R_hand), grip_closed=self.grip))
        for _ in range(round(period / rig.dt) - 1):
            rig.step()

    def go(self, goal_xyz, goal_yaw: float, tol_m: float = 0.0005, tol_rad: float = 0.007, timeout_s: float = 8.0):
        """Servo the TCP to ``goal_xyz`` and the claws to ``goal_yaw``; False on timeout."""
        amt = self.rig.config.amt
        for _ in range(int(timeout_s * 30)):
            e = np.asarray(goal_xyz) - self.rig.ee()[:3, 3]
            e_yaw = math.remainder(goal_yaw - self._tcp_yaw(), math.pi)  # the claws are symmetric
            dist = np.linalg.norm(e)
            if dist < tol_m and abs(e_yaw) < tol_rad:
                return True
            if dist < SETTLE_WITHIN_M and np.abs(self.rig.controller.out.dq).max() > STILL_RAD_S:
                # close to the goal, as a person does: let the arm finish the last correction
                # before the next (the mapping keeps every movement, so a correction made while
                # the arm still moves is added to the one it is finishing)
                self._frame(np.zeros(3), 0.0)
                continue
            # slowest speed that passes the dead band in this direction (an ellipsoid in the console frame)
            u_console = self.rig.R_bc.T @ e / max(dist, 1e-12)
            v_pass = 1.0 / np.linalg.norm(u_console / [amt.v_min_m_s, amt.v_min_m_s, amt.v_min_depth_m_s])
            v = np.zeros(3) if dist < tol_m else e / dist * np.clip(2.0 * dist, 1.5 * v_pass, 0.15)
            w = 0.0 if abs(e_yaw) < tol_rad else math.copysign(np.clip(2.0 * abs(e_yaw), 1.5 * amt.w_min_rad_s, 1.0),
                                                               e_yaw)
            self._frame(v, w)
        return False

    def wait(self, seconds: float) -> None:
        """Keep the hand still (samples keep coming, with the grip) for ``seconds``."""
        for _ in range(int(seconds * 30)):
            self._frame(np.zeros(3), 0.0)


@pytest.mark.parametrize("mapping", ["direct", "amt", "position"])
def test_scripted_pick_and_place_puts_the_block_on_the_target(mapping):
    rig = Rig(mapping=mapping, seed=5)
    op = ScriptedOperator(rig)
    op.wait(0.3)
    w = rig.world
    table = rig.model.cell.table_z_m
    block, target = w.block_pose[:3, 3].copy(), w.target_pose[:3, 3].copy()
    yaw_b = math.atan2(w.block_pose[1, 0], w.block_pose[0, 0])
    yaw_t = math.atan2(w.target_pose[1, 0], w.target_pose[0, 0])
    assert op.go([block[0], block[1], table + 0.15], yaw_b)
    assert op.go(block, yaw_b)                      # TCP at the block's mid-height
    op.grip = True
    op.wait(0.2)
    assert w.grasped
    assert op.go([block[0], block[1], table + 0.15], yaw_b)
    assert op.go([target[0], target[1], table + 0.15], yaw_t)
    assert op.go([target[0], target[1], table + 0.025], yaw_t)
    op.grip = False
    op.wait(0.2)
    assert not w.grasped
    assert op.go([target[0], target[1], table + 0.15], yaw_t)
    e = placement_error(w.scene(0, rig.now))
    assert e.x_mm <= 1.5 and e.y_mm <= 1.5 and e.rotation_deg <= 0.5, e
    assert rig.driver.violations == 0
