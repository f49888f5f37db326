"""The kinematic world (the default): the paper's cell (:mod:`~robot_site.worlds.base`) where a
grasp is a tolerance test and a grasped block moves rigidly with the TCP.

Grasp (when the gripper closes, open → closed), all of:

* tool z axis within ``GRASP_TILT_DEG`` = 20° of straight down;
* claw axis (tool y) within ``GRASP_YAW_DEG`` = 15° of the block's short axis, seen from above
  (either way round);
* TCP (between the claw tips) within ±30 mm of the block centre along its length, ±20 mm across
  it (claws open 130 mm around the 90 mm width), and between 20 mm below and 15 mm above the
  block's mid-height (the tips reach at least 10 mm down its sides, and stay above the table).

Opening the gripper releases the block: it drops onto the table keeping its x, y and yaw.
Collisions, friction and gravity are not simulated (:mod:`~robot_site.worlds.mujoco_world` does).
"""

from __future__ import annotations

import math

import numpy as np

from robot_site.kinematics.model import CellSpec
from robot_site.worlds import base
from shared.messages import SceneState

GRASP_TILT_DEG = 20.0
GRASP_YAW_DEG = 15.0
GRASP_ALONG_M = 0.030
GRASP_ACROSS_M = 0.020
GRASP_BELOW_MID_M = 0.020
GRASP_ABOVE_MID_M = 0.015


class KinematicWorld:
    """Table, block, target and gripper (module docstring); ``update`` once per command."""

    def __init__(self, cell: CellSpec | None = None, seed: int = 0):
        self.cell = cell or CellSpec()
        self.block_size_m = base.BLOCK_SIZE_M
        self.block_pose, self.target_pose = base.place_block_and_target(self.cell, seed)
        self.tcp_pose = np.eye(4)
        self.gripper_closed = False
        self.grasped = False
        self._T_tcp_block = np.eye(4)

    def update(self, tcp_pose: np.ndarray, gripper_closed: bool) -> None:
        """Move the TCP, open or close the gripper: grasp, carry, release (module docstring)."""
        self.tcp_pose = tcp_pose
        if gripper_closed and not self.gripper_closed and self.can_grasp(tcp_pose):
            self.grasped = True
            self._T_tcp_block = np.linalg.inv(tcp_pose) @ self.block_pose
        elif not gripper_closed and self.grasped:
            self.grasped = False
            held = tcp_pose @ self._T_tcp_block
            z = self.cell.table_z_m + base.BLOCK_SIZE_M[2] / 2
            self.block_pose = base.flat_pose((held[0, 3], held[1, 3], z), base.yaw_of(held[:3, :3]))
        if self.grasped:
            self.block_pose = tcp_pose @ self._T_tcp_block
        self.gripper_closed = gripper_closed

    @property
    def gripper_opening_m(self) -> float:
        """How far apart the claws are (m): they open and close at once in this world, and closed
        they meet unless the block's width is between them."""
        if not self.gripper_closed:
            return base.GRIPPER_OPEN_M
        return base.BLOCK_SIZE_M[1] if self.grasped else 0.0

    def can_grasp(self, tcp_pose: np.ndarray) -> bool:
        """Whether closing the gripper at ``tcp_pose`` grasps the block (tolerances above)."""
        R_tcp = tcp_pose[:3, :3]
        if -R_tcp[2, 2] < math.cos(math.radians(GRASP_TILT_DEG)):
            return False
        R_block = self.block_pose[:3, :3]
        claws, across = R_tcp[:2, 1], R_block[:2, 1]  # seen from above
        alignment = abs(float(claws @ across)) / (np.linalg.norm(claws) * np.linalg.norm(across) + 1e-12)
        if alignment < math.cos(math.radians(GRASP_YAW_DEG)):
            return False
        x, y, z = R_block.T @ (tcp_pose[:3, 3] - self.block_pose[:3, 3])
        return abs(x) <= GRASP_ALONG_M and abs(y) <= GRASP_ACROSS_M and -GRASP_BELOW_MID_M <= z <= GRASP_ABOVE_MID_M

    def goal_marker(self) -> tuple[np.ndarray, np.ndarray]:
        return base.goal_marker(self)

    def scene(self, seq: int, t: float) -> SceneState:
        return base.scene(self, seq, t)
