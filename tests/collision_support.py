"""An independent check of :mod:`robot_site.collision`: each pair's distance from plain
``coal.distance`` calls on geometry rebuilt here, placed by forward kinematics.

* A URDF arm: the URDF's raw ``<collision>`` meshes and boxes (not hulls) on the *full* model
  (no joint locked: the locked ones at their neutral position, clipped), placed by
  ``pinocchio.updateGeometryPlacements``; a link's distance is its nearest geometry's.
* A DH arm: capsules between successive joint origins as FK puts them (``data.oMi``, the flange
  frame for the last link), the pedestal from the table top to the base.
* Tool and held object: boxes on ``robot.fk(q)``; the table and obstacles from the config.
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from robot_site.collision import HELD, PEDESTAL, TABLE, TOOL, TABLE_SIZE_M, Pair, PairKind
from robot_site.config import SafetyConfig
from robot_site.model import RobotModel
from shared.geometry import rpy_matrix


def _transform(T: np.ndarray) -> coal.Transform3s:
    return coal.Transform3s(np.asarray(T[:3, :3], float), np.asarray(T[:3, 3], float))


def _pose(R: np.ndarray, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _capsule(p0: np.ndarray, p1: np.ndarray, radius: float) -> tuple[coal.Capsule, np.ndarray]:
    axis = p1 - p0
    z = axis / np.linalg.norm(axis)
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    return coal.Capsule(radius, float(np.linalg.norm(axis))), _pose(np.column_stack((x, np.cross(z, x), z)),
                                                                    0.5 * (p0 + p1))


def _arm_shapes(robot: RobotModel, q: np.ndarray, radius: float) -> dict[str, list]:
    """Name → [(shape, 4×4 pose)] of the arm's links at ``q``."""
    shapes: dict[str, list] = {}
    if robot.urdf_path is not None:
        full = pin.buildModelFromUrdf(str(robot.urdf_path))
        geometry = pin.buildGeomFromUrdf(full, str(robot.urdf_path), pin.COLLISION,
                                         package_dirs=[str(p) for p in robot.urdf_path.resolve().parents])
        q_full = np.clip(pin.neutral(full), full.lowerPositionLimit, full.upperPositionLimit)
        for name, value in zip(robot.joint_names, q):
            q_full[full.joints[full.getJointId(name)].idx_q] = value
        data, geometry_data = full.createData(), pin.GeometryData(geometry)
        pin.updateGeometryPlacements(full, data, geometry, geometry_data, q_full)
        for obj, placement in zip(geometry.geometryObjects, geometry_data.oMg):
            shapes.setdefault(full.frames[obj.parentFrame].name, []).append((obj.geometry, placement.homogeneous))
        return shapes
    model, data = robot.model, robot.model.createData()
    q_pin = pin.neutral(model)
    q_pin[:] = q  # a DH model's q is in the robot's order
    pin.framesForwardKinematics(model, data, q_pin)
    origins = [data.oMi[j].translation.copy() for j in range(1, model.njoints)]
    origins.append(data.oMf[robot.flange_frame_id].translation.copy())
    for j in range(1, model.njoints):
        p0, p1 = origins[j - 1], origins[j]
        if np.linalg.norm(p1 - p0) >= 1e-3:
            shapes[model.names[j]] = [_capsule(p0, p1, radius)]
    base = data.oMi[1].translation
    if base[2] - robot.cell.table_z_m >= 1e-3:
        shapes[PEDESTAL] = [_capsule(np.array([base[0], base[1], robot.cell.table_z_m]), base.copy(), radius)]
    return shapes


def shapes_at(robot: RobotModel, config: SafetyConfig, q: np.ndarray) -> dict[str, list]:
    """Every object's shapes at ``q``: the arm's links, tool, held object, table, obstacles."""
    shapes = _arm_shapes(robot, q, config.link_radius_m)
    T_tcp = robot.fk(q)
    shapes[TOOL] = [(coal.Box(*config.tool_box_m), T_tcp @ _pose(np.eye(3), config.tool_box_offset_m))]
    shapes[HELD] = [(coal.Box(*config.held_box_m), T_tcp.copy())]
    z = robot.cell.table_z_m - 0.5 * TABLE_SIZE_M[2]
    shapes[TABLE] = [(coal.Box(*TABLE_SIZE_M), _pose(np.eye(3), (0.0, 0.0, z)))]
    for o in config.obstacle:
        shape = coal.Box(*o.size_m) if o.shape == "box" else coal.Cylinder(o.radius_m, o.length_m)
        shapes[o.name] = [(shape, _pose(rpy_matrix(*np.radians(o.rpy_deg)), o.xyz_m))]
    return shapes


def distance(shapes_a: list, shapes_b: list) -> float:
    """The smallest ``coal.distance`` between two objects' shapes (m)."""
    best = np.inf
    for sa, Ta in shapes_a:
        for sb, Tb in shapes_b:
            best = min(best, coal.distance(sa, _transform(Ta), sb, _transform(Tb), coal.DistanceRequest(),
                                           coal.DistanceResult()))
    return best


def _shapes_of(shapes: dict[str, list], name: str) -> list:
    """A pair's object: a link by name, or one of its geometries (``<link>_<k>``)."""
    if name in shapes:
        return shapes[name]
    link, k = name.rsplit("_", 1)
    return [shapes[link][int(k)]]


def pair_distances(robot: RobotModel, config: SafetyConfig, pairs: list[Pair], q: np.ndarray) -> dict[str, float]:
    """Pair name → distance (m) at ``q``, for the given pairs."""
    shapes = shapes_at(robot, config, q)
    return {p.name: distance(_shapes_of(shapes, p.a), _shapes_of(shapes, p.b)) for p in pairs}


def smallest_per_kind(robot: RobotModel, config: SafetyConfig, pairs: list[Pair], q: np.ndarray,
                      holding: bool) -> dict[PairKind, float]:
    """The smallest distance (m) of each kind over ``pairs`` at ``q`` (the held object's pairs
    only when ``holding``)."""
    pairs = [p for p in pairs if holding or HELD not in (p.a, p.b)]
    distances = pair_distances(robot, config, pairs, q)
    return {kind: min((distances[p.name] for p in pairs if p.kind is kind), default=np.inf) for kind in PairKind}
