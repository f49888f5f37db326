"""An independent check of :mod:`robot_site.safety.collision`: each pair's distance from plain
``coal.distance`` calls on geometry rebuilt here, placed by forward kinematics.

* A URDF arm: the URDF's ``<collision>`` geometry on the *full* model (no joint locked: the
  locked ones at their neutral position, clipped), placed by ``pinocchio.updateGeometryPlacements``;
  a link's distance is its nearest geometry's. Each mesh is replaced by its own convex hull
  (``scipy.spatial.ConvexHull`` of its vertices, a ``coal.Convex``; boxes stay boxes), unless
  ``hulls=False`` asks for the raw meshes. A hull contains its mesh, so its distances are never
  longer than the mesh's: a margin asserted on the hulls holds on the meshes too, and GJK on a
  hull is far cheaper than the mesh's bounding-volume tree. The hulls are per geometry, not the
  site's one per link. The model, its geometry and the hulls are built once per URDF.
* A DH arm: capsules between successive joint origins as FK puts them (``data.oMi``, the flange
  frame for the last link), the pedestal from the table top to the base.
* Tool and held object: boxes on ``robot.fk(q)``; the table and obstacles from the config.
"""

from __future__ import annotations

import functools
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
from scipy.spatial import ConvexHull

from robot_site.config import SafetyConfig
from robot_site.kinematics.model import RobotModel
from robot_site.safety.collision import HELD, PEDESTAL, TABLE, TOOL, TABLE_SIZE_M, Pair, PairKind
from shared.geometry import rpy_matrix

#: every distance query: GJK to 1e-8 m, not Coal's default 1e-6 m (the site's), which lets a
#: hull's distance come out up to 1e-6 m longer than its mesh's
_REQUEST = coal.DistanceRequest()
_REQUEST.gjk_tolerance = 1e-8


def _transform(T: np.ndarray) -> coal.Transform3s:
    return coal.Transform3s(np.asarray(T[:3, :3], float), np.asarray(T[:3, 3], float))


def _pose(R: np.ndarray, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _capsule(p0: np.ndarray, p1: np.ndarray, radius: float) -> tuple[coal.Capsule, np.ndarray]:
    """A capsule from ``p0`` to ``p1`` (its axis z; x by Gram–Schmidt on a base axis, y = z × x)."""
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    z = axis / length
    x = np.array([1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x -= (x @ z) * z
    x /= np.linalg.norm(x)
    y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]])
    return coal.Capsule(radius, length), _pose(np.column_stack((x, y, z)), 0.5 * (p0 + p1))


def _hull(shape):
    """A mesh's convex hull (``coal.Convex``); another shape as it is."""
    if not isinstance(shape, coal.BVHModelBase):
        return shape
    vertices = np.asarray(shape.vertices())
    hull = ConvexHull(vertices)
    index = np.full(len(vertices), -1)
    index[hull.vertices] = np.arange(len(hull.vertices))
    points, triangles = coal.StdVec_Vec3s(), coal.StdVec_Triangle()
    points.extend(list(vertices[hull.vertices]))
    triangles.extend([coal.Triangle(*map(int, index[simplex])) for simplex in hull.simplices])
    return coal.Convex(points, triangles)


@functools.cache
def _urdf_arm(urdf: Path) -> tuple[pin.Model, pin.GeometryModel, list, list]:
    """A URDF's full model, its collision geometry, each geometry's raw shape and its hull."""
    full = pin.buildModelFromUrdf(str(urdf))
    geometry = pin.buildGeomFromUrdf(full, str(urdf), pin.COLLISION,
                                     package_dirs=[str(p) for p in urdf.resolve().parents])
    raw = [obj.geometry for obj in geometry.geometryObjects]
    return full, geometry, raw, [_hull(shape) for shape in raw]


def _arm_shapes(robot: RobotModel, q: np.ndarray, radius: float, hulls: bool) -> dict[str, list]:
    """Name → [(shape, 4×4 pose)] of the arm's links at ``q``."""
    shapes: dict[str, list] = {}
    if robot.urdf_path is not None:
        full, geometry, raw, hull = _urdf_arm(robot.urdf_path)
        q_full = np.clip(pin.neutral(full), full.lowerPositionLimit, full.upperPositionLimit)
        for name, value in zip(robot.joint_names, q):
            q_full[full.joints[full.getJointId(name)].idx_q] = value
        data, geometry_data = full.createData(), pin.GeometryData(geometry)
        pin.updateGeometryPlacements(full, data, geometry, geometry_data, q_full)
        for obj, shape, placement in zip(geometry.geometryObjects, hull if hulls else raw, geometry_data.oMg):
            shapes.setdefault(full.frames[obj.parentFrame].name, []).append((shape, placement.homogeneous))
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


def shapes_at(robot: RobotModel, config: SafetyConfig, q: np.ndarray, hulls: bool = True) -> dict[str, list]:
    """Name → [(shape, ``coal.Transform3s``)] of every object at ``q``: the arm's links (a URDF's
    meshes as hulls unless not ``hulls``), tool, held object, table, obstacles."""
    shapes = _arm_shapes(robot, q, config.link_radius_m, hulls)
    T_tcp = robot.fk(q)
    shapes[TOOL] = [(coal.Box(*config.tool_box_m), T_tcp @ _pose(np.eye(3), config.tool_box_offset_m))]
    shapes[HELD] = [(coal.Box(*config.held_box_m), T_tcp.copy())]
    z = robot.cell.table_z_m - 0.5 * TABLE_SIZE_M[2]
    shapes[TABLE] = [(coal.Box(*TABLE_SIZE_M), _pose(np.eye(3), (0.0, 0.0, z)))]
    for o in config.obstacle:
        shape = coal.Box(*o.size_m) if o.shape == "box" else coal.Cylinder(o.radius_m, o.length_m)
        shapes[o.name] = [(shape, _pose(rpy_matrix(*np.radians(o.rpy_deg)), o.xyz_m))]
    return {name: [(shape, _transform(T)) for shape, T in placed] for name, placed in shapes.items()}


def distance(shapes_a: list, shapes_b: list) -> float:
    """The smallest ``coal.distance`` between two objects' shapes (m)."""
    best = np.inf
    for sa, Ta in shapes_a:
        for sb, Tb in shapes_b:
            best = min(best, coal.distance(sa, Ta, sb, Tb, _REQUEST, coal.DistanceResult()))
    return best


def _shapes_of(shapes: dict[str, list], name: str) -> list:
    """A pair's object: a link by name, or one of its geometries (``<link>_<k>``)."""
    if name in shapes:
        return shapes[name]
    link, k = name.rsplit("_", 1)
    return [shapes[link][int(k)]]


def pair_distances(robot: RobotModel, config: SafetyConfig, pairs: list[Pair], q: np.ndarray,
                   hulls: bool = True) -> dict[str, float]:
    """Pair name → distance (m) at ``q``, for the given pairs (on a URDF's raw meshes unless ``hulls``)."""
    shapes = shapes_at(robot, config, q, hulls)
    return {p.name: distance(_shapes_of(shapes, p.a), _shapes_of(shapes, p.b)) for p in pairs}


def smallest_per_kind(robot: RobotModel, config: SafetyConfig, pairs: list[Pair], q: np.ndarray,
                      holding: bool) -> dict[PairKind, float]:
    """The smallest distance (m) of each kind over ``pairs`` at ``q`` (the held object's pairs
    with the cell only when ``holding``, with the arm itself always)."""
    pairs = [p for p in pairs if holding or HELD not in (p.a, p.b) or p.kind is PairKind.SELF]
    distances = pair_distances(robot, config, pairs, q)
    return {kind: min((distances[p.name] for p in pairs if p.kind is kind), default=np.inf) for kind in PairKind}
