"""Robot drivers and the simulated world (DESIGN.md §4, paper §6.1).

:class:`RobotDriver` is everything the site needs from an arm -- a real arm's driver implements
these four methods over its own interface (position streaming at the control rate):

* ``read_joints() -> (q_rad, dq_rad_s)``
* ``command(q_rad, dq_rad_s, gripper_closed)``: the next joint set-point, once per cycle
* ``fault() -> str | None``: why the arm cannot move (None when it can)
* ``close()``

:class:`SimDriver` is a kinematic arm: it follows each command exactly, and it checks each one
on its own against the model's limits, from the positions alone (finite differences over the
cycle ``Δt``: ``|Δq| ≤ q̇_max Δt``, ``|Δ²q| ≤ q̈_max Δt²``, ``|Δ³q| ≤ j_max Δt³``, which hold
for every sampled trajectory within those limits). A command that breaks one is refused (the
arm stays), counted in ``violations`` and reported by ``fault()``. A driver that counts refused
commands exposes ``violations``; the site reports it in its telemetry. ``fault_after_s`` (a
drill) makes the simulated drive report a fault after that much commanded time, as a real
drive's over-temperature or lost encoder would.

:class:`SimWorld` is the paper's pick-and-place cell (§6.1): a table, a 180 × 90 × 50 mm block
lying flat, an outlined target of the same footprint, and a parallel gripper whose claws close
along the tool y axis. Poses are in the robot base frame; block and target are placed from a
seed inside the robot file's cell region.

Grasp (when the gripper closes, open → closed), all of:

* tool z axis within ``GRASP_TILT_DEG`` = 20° of straight down;
* claw axis (tool y) within ``GRASP_YAW_DEG`` = 15° of the block's short axis, seen from above
  (either way round);
* TCP (between the claw tips) within ±30 mm of the block centre along its length, ±20 mm across
  it (claws open 130 mm around the 90 mm width), and between 20 mm below and 15 mm above the
  block's mid-height (the tips reach at least 10 mm down its sides, and stay above the table).

A grasped block moves rigidly with the TCP. Opening the gripper releases it: it drops onto the
table keeping its x, y and yaw. Collisions are not simulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from robot_site.model import CellSpec, RobotModel
from shared.geometry import quat_from_matrix, rpy_matrix
from shared.messages import SceneState

BLOCK_SIZE_M = (0.18, 0.09, 0.05)
GRASP_TILT_DEG = 20.0
GRASP_YAW_DEG = 15.0
GRASP_ALONG_M = 0.030
GRASP_ACROSS_M = 0.020
GRASP_BELOW_MID_M = 0.020
GRASP_ABOVE_MID_M = 0.015
#: least distance between block and target centres when they are placed (m)
MIN_SEPARATION_M = 0.22


class RobotDriver(Protocol):
    """The few methods a robot driver implements (module docstring)."""

    def read_joints(self) -> tuple[np.ndarray, np.ndarray]: ...

    def command(self, q_rad: np.ndarray, dq_rad_s: np.ndarray, gripper_closed: bool) -> None: ...

    def fault(self) -> str | None: ...

    def close(self) -> None: ...


def _yaw(R: np.ndarray) -> float:
    """Heading (rad) of a frame's x axis projected onto the base xy plane."""
    return math.atan2(R[1, 0], R[0, 0])


def _pose(position, yaw_rad: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(0.0, 0.0, yaw_rad)
    T[:3, 3] = position
    return T


class SimWorld:
    """Table, block, target and gripper (module docstring); ``update`` once per command."""

    def __init__(self, cell: CellSpec | None = None, seed: int = 0):
        self.cell = cell or CellSpec()
        self.block_size_m = BLOCK_SIZE_M
        rng = np.random.default_rng(seed)
        (x0, x1), (y0, y1) = self.cell.region_x_m, self.cell.region_y_m
        if math.hypot(x1 - x0, y1 - y0) < MIN_SEPARATION_M:
            raise ValueError("cell region too small to place block and target apart")
        while True:
            xy = rng.uniform((x0, y0, x0, y0), (x1, y1, x1, y1))
            if math.hypot(*(xy[:2] - xy[2:])) >= MIN_SEPARATION_M:
                break
        yaw_block, yaw_target = rng.uniform(-math.pi / 2, math.pi / 2, 2)
        z_block = self.cell.table_z_m + BLOCK_SIZE_M[2] / 2
        self.block_pose = _pose((xy[0], xy[1], z_block), yaw_block)
        self.target_pose = _pose((xy[2], xy[3], self.cell.table_z_m), yaw_target)
        self.tcp_pose = np.eye(4)
        self.gripper_closed = False
        self.grasped = False
        self._T_tcp_block = np.eye(4)

    # -- physics ------------------------------------------------------------------------
    def update(self, tcp_pose: np.ndarray, gripper_closed: bool) -> None:
        """Move the TCP, open or close the gripper: grasp, carry, release (module docstring)."""
        self.tcp_pose = tcp_pose
        if gripper_closed and not self.gripper_closed and self.can_grasp(tcp_pose):
            self.grasped = True
            self._T_tcp_block = np.linalg.inv(tcp_pose) @ self.block_pose
        elif not gripper_closed and self.grasped:
            self.grasped = False
            held = tcp_pose @ self._T_tcp_block
            z = self.cell.table_z_m + BLOCK_SIZE_M[2] / 2
            self.block_pose = _pose((held[0, 3], held[1, 3], z), _yaw(held[:3, :3]))
        if self.grasped:
            self.block_pose = tcp_pose @ self._T_tcp_block
        self.gripper_closed = gripper_closed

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

    # -- what the cameras see ------------------------------------------------------------
    def goal_marker(self) -> tuple[np.ndarray, np.ndarray]:
        """Centre and axes (z = its normal) of the marker the EE camera aims at: the block's top
        while the block is not grasped, the target's centre while it is."""
        if self.grasped:
            return self.target_pose[:3, 3], self.target_pose[:3, :3]
        top = self.block_pose[:3, 3] + self.block_pose[:3, 2] * (BLOCK_SIZE_M[2] / 2)
        return top, self.block_pose[:3, :3]

    def scene(self, seq: int, t: float) -> SceneState:
        """The world as the operator's video would show it (base frame)."""
        return SceneState(
            seq=seq, t=t,
            ee_position_m=tuple(self.tcp_pose[:3, 3].tolist()),
            ee_orientation_wxyz=tuple(quat_from_matrix(self.tcp_pose[:3, :3]).tolist()),
            gripper_closed=self.gripper_closed,
            grasped=self.grasped,
            block_position_m=tuple(self.block_pose[:3, 3].tolist()),
            block_yaw_rad=_yaw(self.block_pose[:3, :3]),
            block_size_m=BLOCK_SIZE_M,
            target_position_m=tuple(self.target_pose[:3, 3].tolist()),
            target_yaw_rad=_yaw(self.target_pose[:3, :3]),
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


class SimDriver:
    """Kinematic arm that follows each command exactly and refuses any beyond the limits."""

    #: relative tolerance of the finite-difference limit checks (floating-point rounding)
    RTOL = 1e-6

    def __init__(self, model: RobotModel, world: SimWorld | None = None, rate_hz: float = 500.0,
                 q0: np.ndarray | None = None, fault_after_s: float | None = None):
        self.model, self.world = model, world
        self.dt_s = 1.0 / rate_hz
        q0 = np.array(model.q_home if q0 is None else q0, float)
        if not model.within_limits(q0):
            raise ValueError("SimDriver: start position outside the joint limits")
        self.q, self.dq = q0, np.zeros(model.n)
        self._q1, self._q2 = q0.copy(), q0.copy()  # the two set-points before q (at rest before)
        dt = self.dt_s
        tol = 1.0 + self.RTOL
        self._bounds = (model.dq_max * dt * tol + 1e-12, model.ddq_max * dt**2 * tol + 1e-12,
                        model.dddq_max * dt**3 * tol + 1e-12)
        self._dq_lim = model.dq_max * tol
        self.commands = 0
        self.violations = 0
        self._fault: str | None = None
        self._fault_after_commands = None if fault_after_s is None else max(1, round(fault_after_s * rate_hz))
        self._fault_after_s = fault_after_s
        self.gripper_closed = False
        if world is not None:
            world.update(model.fk(q0), False)

    def read_joints(self) -> tuple[np.ndarray, np.ndarray]:
        return self.q.copy(), self.dq.copy()

    def command(self, q_rad: np.ndarray, dq_rad_s: np.ndarray, gripper_closed: bool) -> None:
        q = np.array(q_rad, float)
        problem = self._check(q, np.asarray(dq_rad_s, float))
        if problem is not None:
            self.violations += 1
            self._fault = f"command {self.commands} refused: {problem}"
            return
        self.commands += 1
        self._q2, self._q1 = self._q1, self.q
        self.q, self.dq = q, np.array(dq_rad_s, float)
        self.gripper_closed = bool(gripper_closed)
        if self.world is not None:
            self.world.update(self.model.fk(q), self.gripper_closed)
        if self.commands == self._fault_after_commands and self._fault is None:
            self._fault = f"simulated drive fault (drill) after {self._fault_after_s:g} s of commands"

    def _check(self, q: np.ndarray, dq: np.ndarray) -> str | None:
        """None if the set-point is within the limits (one ``<=`` conjunction: NaN fails it)."""
        m = self.model
        d1 = q - self.q
        d2 = d1 - (self.q - self._q1)
        d3 = d2 - ((self.q - self._q1) - (self._q1 - self._q2))
        v_lim, a_lim, j_lim = self._bounds
        ok = ((q >= m.q_min) & (q <= m.q_max) & (np.abs(dq) <= self._dq_lim)
              & (np.abs(d1) <= v_lim) & (np.abs(d2) <= a_lim) & (np.abs(d3) <= j_lim))
        if ok.all():
            return None
        if not (np.isfinite(q).all() and np.isfinite(dq).all()):
            return "not finite"
        if not m.within_limits(q):
            return f"position {np.round(q, 5).tolist()} outside the limits"
        if (np.abs(dq) > self._dq_lim).any():
            return "velocity beyond the limit"
        name, d = next((n, d) for n, d, b in zip(("velocity", "acceleration", "jerk"), (d1, d2, d3), self._bounds)
                       if (np.abs(d) > b).any())
        return f"{name} beyond the limit (finite difference {np.abs(d).max():.3g} rad)"

    def fault(self) -> str | None:
        return self._fault

    def close(self) -> None:
        pass
