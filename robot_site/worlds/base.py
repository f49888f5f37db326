"""What every simulated world shares (paper §6.1): the cell's objects and how they are placed,
the scene the operator's video shows, and the placement error the experiment measures.

The cell: a table, a 180 × 90 × 50 mm block lying flat, an outlined target of the same
footprint, and a parallel gripper whose claws close along the tool y axis. Poses are in the
robot base frame; block and target are placed from a seed inside the robot's cell region
(:func:`place_block_and_target`). A world implements :class:`World`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from robot_site.kinematics.model import CellSpec
from shared.geometry import quat_from_matrix, rpy_matrix
from shared.messages import SceneState

BLOCK_SIZE_M = (0.18, 0.09, 0.05)
#: how far apart the open claws are (m): 130 mm around the block's 90 mm width
GRIPPER_OPEN_M = 0.130
#: least distance between block and target centres when they are placed (m)
MIN_SEPARATION_M = 0.22


class World(Protocol):
    """A simulated cell: poses (4×4, base frame) and the gripper's state."""

    cell: CellSpec
    block_pose: np.ndarray
    target_pose: np.ndarray
    tcp_pose: np.ndarray
    gripper_closed: bool
    grasped: bool
    #: how far apart the claws are (m)
    gripper_opening_m: float

    def goal_marker(self) -> tuple[np.ndarray, np.ndarray]: ...

    def scene(self, seq: int, t: float) -> SceneState: ...


def yaw_of(R: np.ndarray) -> float:
    """Heading (rad) of a frame's x axis projected onto the base xy plane."""
    return math.atan2(R[1, 0], R[0, 0])


def flat_pose(position, yaw_rad: float) -> np.ndarray:
    """Pose (4×4) at ``position`` turned ``yaw_rad`` about the vertical."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(0.0, 0.0, yaw_rad)
    T[:3, 3] = position
    return T


def place_block_and_target(cell: CellSpec, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Block (lying flat on the table) and target (on the table top) poses from ``seed``: centres
    uniform in the cell region at least ``MIN_SEPARATION_M`` apart, yaws uniform in ±90°."""
    rng = np.random.default_rng(seed)
    (x0, x1), (y0, y1) = cell.region_x_m, cell.region_y_m
    if math.hypot(x1 - x0, y1 - y0) < MIN_SEPARATION_M:
        raise ValueError("cell region too small to place block and target apart")
    while True:
        xy = rng.uniform((x0, y0, x0, y0), (x1, y1, x1, y1))
        if math.hypot(*(xy[:2] - xy[2:])) >= MIN_SEPARATION_M:
            break
    yaw_block, yaw_target = rng.uniform(-math.pi / 2, math.pi / 2, 2)
    block = flat_pose((xy[0], xy[1], cell.table_z_m + BLOCK_SIZE_M[2] / 2), yaw_block)
    return block, flat_pose((xy[2], xy[3], cell.table_z_m), yaw_target)


def goal_marker(world: World) -> tuple[np.ndarray, np.ndarray]:
    """Centre and axes (z = its normal) of the marker the EE camera aims at: the block's top
    while the block is not grasped, the target's centre while it is."""
    if world.grasped:
        return world.target_pose[:3, 3], world.target_pose[:3, :3]
    top = world.block_pose[:3, 3] + world.block_pose[:3, 2] * (BLOCK_SIZE_M[2] / 2)
    return top, world.block_pose[:3, :3]


def scene(world: World, seq: int, t: float) -> SceneState:
    """The world as the operator's video would show it (base frame)."""
    return SceneState(
        seq=seq, t=t,
        ee_position_m=tuple(world.tcp_pose[:3, 3].tolist()),
        ee_orientation_wxyz=tuple(quat_from_matrix(world.tcp_pose[:3, :3]).tolist()),
        gripper_closed=world.gripper_closed,
        grasped=world.grasped,
        block_position_m=tuple(world.block_pose[:3, 3].tolist()),
        block_yaw_rad=yaw_of(world.block_pose[:3, :3]),
        block_size_m=BLOCK_SIZE_M,
        target_position_m=tuple(world.target_pose[:3, 3].tolist()),
        target_yaw_rad=yaw_of(world.target_pose[:3, :3]),
        gripper_opening_m=world.gripper_opening_m,
    )


@dataclass(frozen=True)
class PlacementError:
    """Paper §6.1, Fig. 5: 2D translation error per axis (target's edges) and edge angle."""

    x_mm: float
    y_mm: float
    rotation_deg: float


def placement_error(scene: SceneState) -> PlacementError:
    """Distance between block and target centres along the target's long (x) and short (y)
    edges, and the angle between their edges (the rectangle is symmetric under 180°)."""
    d = np.subtract(scene.block_position_m[:2], scene.target_position_m[:2])
    c, s = math.cos(scene.target_yaw_rad), math.sin(scene.target_yaw_rad)
    ex, ey = c * d[0] + s * d[1], -s * d[0] + c * d[1]
    dyaw = (scene.block_yaw_rad - scene.target_yaw_rad + math.pi / 2) % math.pi - math.pi / 2
    return PlacementError(float(abs(ex) * 1e3), float(abs(ey) * 1e3), abs(math.degrees(dyaw)))
