"""The simulated cell of an arm that comes without one (a URDF): home posture and cell region.

The shipped robot files give their home posture and cell (``[cell]``, ``home_q_deg``). For any
other arm, :func:`place_cell` puts the paper's table-top cell (§6.1) where the arm reaches it:

* **Tool down** is ``R_DOWN`` = Rx(π): tool z along −base z, tool x along base x, claws (tool y)
  along −base y -- the home orientation of the shipped GRB3016.
* **Home** is the TCP ``HOME_HEIGHT_M`` = 0.25 m above the middle of the cell, tool down (the
  shipped arms' home height). It is solved by damped Gauss-Newton IK from ``HOME_STARTS``
  fixed starts (the middle of the joint ranges, then seeded random postures within the
  limits), each joint taken the whole turns nearer the middle of its range that its limits
  allow; of the solutions at least ``HOME_MARGIN_DEG`` = 10° inside every joint limit, home
  is the one of largest manipulability w = √det(J Jᵀ) (Yoshikawa 1985): the furthest from a
  singularity, where the site's damped IK is exact and fastest.
* **Cell**: a ``REGION_SIZE_M`` = 0.20 × 0.40 m region (the PUMA 560's cell) in front of the arm
  (+x), centred on y = 0, the table top on the base plane (z = 0: an arm standing on its base
  link). Candidate centres ``x_c`` go from 0.2 m out to the farthest TCP distance seen in 400
  seeded postures, in 0.05 m steps. A candidate fits when its home exists and each corner of
  the region is reachable from home with the tool down at the block's mid-height (25 mm above
  the table), turned ±90° about the vertical (the block's yaw range), along a straight line
  (``PATH_STEPS`` = 10 steps, each a converged IK solution inside the limits at most
  ``PATH_STEP_MAX_RAD`` = 0.3 rad from the previous one: no jump, no flip). The cell is the
  middle of the longest run of fitting candidates. If none fits, the table is lowered by 0.1 m
  at a time down to 0.5 m below the base (a pedestal); then no cell is found, and the error
  says to give ``[cell]`` and ``home_q_deg`` in a robot file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from robot_site.kinematics.ik import pose_error
from robot_site.kinematics.model import CellSpec, RobotModel
from shared.geometry import rpy_matrix

R_DOWN = rpy_matrix(math.pi, 0.0, 0.0)
HOME_HEIGHT_M = 0.25
HOME_STARTS = 12
HOME_MARGIN_DEG = 10.0
REGION_SIZE_M = (0.20, 0.40)
BLOCK_MID_HEIGHT_M = 0.025
PATH_STEPS = 10
PATH_STEP_MAX_RAD = 0.3
TABLE_DROPS_M = (0.0, -0.1, -0.2, -0.3, -0.4, -0.5)
CANDIDATE_STEP_M = 0.05
REACH_SAMPLES = 400
#: IK: damping λ² (LM), largest joint step per iteration (rad), convergence tolerance (m, rad)
_LAMBDA2 = 1e-6
_MAX_STEP_RAD = 0.5
_TOL = 1e-7


@dataclass(frozen=True)
class Placement:
    """What :func:`place_cell` found: home posture (rad) and the cell."""

    q_home: np.ndarray
    cell: CellSpec


def tool_down(position, yaw_rad: float = 0.0) -> np.ndarray:
    """TCP pose (4×4) at ``position`` with the tool down, turned ``yaw_rad`` about base z."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(0.0, 0.0, yaw_rad) @ R_DOWN
    T[:3, 3] = position
    return T


def solve_pose(model: RobotModel, q0: np.ndarray, T_goal: np.ndarray, iterations: int = 100) -> np.ndarray | None:
    """Damped Gauss-Newton IK within the joint limits: the posture at ``T_goal`` reached from
    ``q0``, or None if it does not converge to ``_TOL``."""
    q = np.clip(q0, model.q_min, model.q_max)
    eye = np.eye(6)
    for _ in range(iterations):
        e = pose_error(model.fk(q), T_goal)
        if np.linalg.norm(e) < _TOL:
            return q
        J = model.jacobian(q)
        dq = J.T @ np.linalg.solve(J @ J.T + _LAMBDA2 * eye, e)
        biggest = float(np.max(np.abs(dq)))
        if biggest > _MAX_STEP_RAD:
            dq *= _MAX_STEP_RAD / biggest
        q = np.clip(q + dq, model.q_min, model.q_max)
    return None


def manipulability(model: RobotModel, q: np.ndarray) -> float:
    J = model.jacobian(q)
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))


def _nearest_turn(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """The same posture with each joint a whole number of turns nearer the middle of its range
    (where the range allows: a revolute joint at q and q ± 2π is in the same place)."""
    middle = 0.5 * (model.q_min + model.q_max)
    turned = q - 2 * math.pi * np.round((q - middle) / (2 * math.pi))
    return np.where((turned >= model.q_min) & (turned <= model.q_max), turned, q)


def home_posture(model: RobotModel, position) -> np.ndarray | None:
    """The home IK solution at ``position`` with the tool down (module docstring), or None."""
    rng = np.random.default_rng(0)
    starts = [0.5 * (model.q_min + model.q_max)]
    starts += [rng.uniform(model.q_min, model.q_max) for _ in range(HOME_STARTS - 1)]
    margin = math.radians(HOME_MARGIN_DEG)
    T = tool_down(position)
    best, best_w = None, -1.0
    for q0 in starts:
        q = solve_pose(model, q0, T)
        if q is None:
            continue
        q = _nearest_turn(model, q)
        if np.any(q < model.q_min + margin) or np.any(q > model.q_max - margin):
            continue
        w = manipulability(model, q)
        if w > best_w:
            best, best_w = q, w
    return best


def reachable_from(model: RobotModel, q_start: np.ndarray, T_goal: np.ndarray) -> bool:
    """Whether the straight line from the TCP pose at ``q_start`` to ``T_goal`` (position, and
    the yaw about base z) is followed without a jump (module docstring)."""
    T_start = model.fk(q_start).copy()
    R_rel = T_goal[:3, :3] @ T_start[:3, :3].T
    yaw = math.atan2(R_rel[1, 0], R_rel[0, 0])
    q = q_start
    for k in range(1, PATH_STEPS + 1):
        s = k / PATH_STEPS
        T = T_start.copy()
        T[:3, 3] = (1 - s) * T_start[:3, 3] + s * T_goal[:3, 3]
        T[:3, :3] = rpy_matrix(0.0, 0.0, s * yaw) @ T_start[:3, :3]
        q_next = solve_pose(model, q, T, iterations=40)
        if q_next is None or np.max(np.abs(q_next - q)) > PATH_STEP_MAX_RAD:
            return False
        q = q_next
    return True


def _fit(model: RobotModel, table_z_m: float, x_c: float) -> np.ndarray | None:
    """The home posture of the candidate cell centred on ``x_c`` if the cell fits, else None."""
    q_home = home_posture(model, (x_c, 0.0, table_z_m + HOME_HEIGHT_M))
    if q_home is None:
        return None
    hx, hy = REGION_SIZE_M[0] / 2, REGION_SIZE_M[1] / 2
    z = table_z_m + BLOCK_MID_HEIGHT_M
    for x in (x_c - hx, x_c + hx):
        for y in (-hy, hy):
            for yaw in (-math.pi / 2, math.pi / 2):
                if not reachable_from(model, q_home, tool_down((x, y, z), yaw)):
                    return None
    return q_home


def reach_m(model: RobotModel) -> float:
    """Farthest horizontal TCP distance from the base axis over ``REACH_SAMPLES`` seeded postures."""
    rng = np.random.default_rng(0)
    return max(float(np.hypot(*model.fk(rng.uniform(model.q_min, model.q_max))[:2, 3]))
               for _ in range(REACH_SAMPLES))


def place_cell(model: RobotModel) -> Placement:
    """Home posture and cell of ``model`` (module docstring); ValueError if no cell fits."""
    centres = np.round(np.arange(0.2, reach_m(model) + 1e-9, CANDIDATE_STEP_M), 4)
    for table_z in TABLE_DROPS_M:
        fits = [(x_c, _fit(model, table_z, x_c)) for x_c in centres]
        runs, run = [], []
        for x_c, q_home in fits:
            if q_home is not None:
                run.append((x_c, q_home))
            elif run:
                runs.append(run)
                run = []
        if run:
            runs.append(run)
        if runs:
            longest = max(runs, key=len)
            x_c, q_home = longest[(len(longest) - 1) // 2]
            hx, hy = REGION_SIZE_M[0] / 2, REGION_SIZE_M[1] / 2
            cell = CellSpec(table_z_m=table_z, region_x_m=(float(x_c - hx), float(x_c + hx)),
                            region_y_m=(-hy, hy))
            return Placement(q_home, cell)
    raise ValueError(f"{model.name}: no {REGION_SIZE_M[0]:g} x {REGION_SIZE_M[1]:g} m cell in front of the "
                     "arm is reachable with the tool down; give [cell] and home_q_deg in a robot file")
