"""The arm's collision model: how far its links, its tool and a held object are from each other,
the table and the cell's obstacles, and how fast each distance changes; one call per cycle.

**Geometry** (metres, robot base frame):

* A URDF arm: its ``<collision>`` elements (:func:`robot_site.kinematics.loader.collision_geometry`), the
  meshes and boxes of each link replaced by one convex hull (Qhull through Coal's
  ``BVHModel.buildConvexHull``; the Panda's fingers are four boxes each). A hull contains its
  meshes, so its distances are never longer (conservative: UR5 0–23 mm shorter, Panda < 1 mm),
  and GJK on hulls is cheap where the meshes' bounding-volume trees are not (the UR5's 17 link
  pairs, random postures: 7.6 ms with the meshes, 40 µs with the hulls).
* A DH arm: a capsule of radius ``link_radius_m`` round each link, from its joint's origin to
  the next joint's (to the flange for the last); a link shorter than ``MIN_LINK_LENGTH_M`` has
  none (the zero-length links of a spherical wrist). A base above the table stands on a
  pedestal: a capsule of that radius from the table top up to the base (a capsule's distances
  are exact, a cylinder's iterative).
* The cell: the table, a ``TABLE_SIZE_M`` box whose top is ``cell.table_z_m``, and the
  ``obstacle`` boxes and cylinders of :class:`~robot_site.config.SafetyConfig`.
* On the TCP frame: the tool, a ``tool_box_m`` box centred at ``tool_box_offset_m`` (the
  simulated gripper's bounding box), and the held object, a ``held_box_m`` box on the TCP where
  the gripper closed on it (:meth:`CollisionModel.attach_held`): against the cell only while the
  gripper is closed, against the arm itself always, so that the arm never folds the space its
  gripper holds an object in into itself and a box closed on there never starts inside the arm.

**Pairs.** Geometry on one Pinocchio joint moves rigidly and is never paired with itself (the
tool and the held object are geometry of the TCP's joint). A body's *parent* is the nearest body
up the chain that has geometry, so links without any are skipped; a body and its parent are
*adjacent* (so the tool never pairs with the last link or two that carry it: those on the TCP's
joint and the next one up that has geometry). Between arm bodies (links, tool, held object),
every pair but, after the MoveIt Setup Assistant's rules, the adjacent ones, those in contact at
home and those in contact in at least ``ALWAYS_FRACTION`` of ``SAMPLES`` random postures
(uniform within the joint limits, seed 0); "in contact" is closer than the stop margin. A URDF
with an SRDF beside it (``<name>.srdf`` in its directory or in ``../srdf``, by file or robot
name) takes the SRDF's ``disable_collisions`` for its link pairs instead
(:func:`pinocchio.removeCollisionPairs`); the rules still decide the tool's and the held
object's pairs. With the cell: a link pairs with the table unless no joint but vertical ones
moves it (its height then never changes: the base, a pedestal, the first link of an arm turning
about the vertical), and with an obstacle unless no joint moves it; the tool pairs with the
table and every obstacle. The held object pairs with the obstacles but not with the table:
setting it down on the table is the task, and a box resting on the table is in contact; how fast
it may meet the table is :mod:`robot_site.safety.set_down`'s rule. Each
pair has a :class:`PairKind` and that kind's stop margin.

**Distance and its rate.** Coal's GJK (Gilbert, Johnson & Keerthi 1988) for separated convex
shapes and EPA (van den Bergen 2001) for penetrating ones give the signed distance ``d`` (m,
negative: the penetration depth), witness points ``p_a``, ``p_b`` and the normal ``n̂`` from a
to b (moving b along ``n̂`` increases ``d``, in either case). The *clearance* is ``d`` minus the
pair's stop margin. For a pair within ``within_m`` of its stop margin, ``update`` gives the rate
row of Faverjon & Tournassoud (1987), ``ḋ = J_d q̇`` with ``J_d = n̂ᵀ (J_b(p_b) − J_a(p_a))``,
``J_x(p)`` the linear Jacobian of the point ``p`` fixed on body ``x`` (zero for the cell). With
``J_x`` the world-frame Jacobian of x's joints (Pinocchio's ``data.J``, the columns of x's chain:
linear velocity of the point at the world origin, then angular velocity),
``v_p = v_0 + ω × p`` gives ``n̂ᵀ J_x(p) = [n̂; p × n̂]ᵀ J_x``.

References: Coal (formerly HPP-FCL), https://github.com/coal-library/coal; Pan, Chitta &
Manocha, "FCL: a general purpose library for collision and proximity queries", ICRA 2012;
MoveIt Setup Assistant, "Self-Collisions" (adjacent, default, always in collision); SRDF,
https://wiki.ros.org/srdf; Faverjon & Tournassoud, "A local based approach for path planning of
manipulators with a high number of degrees of freedom", ICRA 1987.
"""

from __future__ import annotations

import enum
import logging
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from robot_site.config import SafetyConfig
from robot_site.kinematics.loader import collision_geometry
from robot_site.kinematics.model import RobotModel
from shared.geometry import rpy_matrix

log = logging.getLogger(__name__)

#: the table: full edge lengths (m), centred under the base
TABLE_SIZE_M = (4.0, 4.0, 0.05)
#: a DH link shorter than this has no capsule (m)
MIN_LINK_LENGTH_M = 1e-3
#: random postures tried for the "always in contact" rule, and the share that makes a pair so
SAMPLES = 1000
ALWAYS_FRACTION = 0.95
#: names of the objects that are not links
TOOL, HELD, TABLE, PEDESTAL = "tool", "held", "table", "pedestal"


class PairKind(enum.Enum):
    """What a pair is, which sets its stop margin (:class:`~robot_site.config.SafetyConfig`)."""

    #: link–link, tool–link, held object–link: ``self_stop_margin_m``
    SELF = "self"
    #: link, tool or held object against the table or an obstacle: ``scene_stop_margin_m``
    SCENE = "scene"
    #: tool–table: ``tool_table_stop_margin_m``
    TOOL_TABLE = "tool_table"


@dataclass(frozen=True)
class Pair:
    """One checked pair: object names ``a``, ``b`` (the rate rows' order), kind, stop margin (m)."""

    a: str
    b: str
    kind: PairKind
    stop_margin_m: float

    @property
    def name(self) -> str:
        return f"{self.a}–{self.b}"


@dataclass
class Proximity:
    """What :meth:`CollisionModel.update` found, overwritten by the next call.

    Over every active pair: the pair of smallest clearance (``closest_pair``, "a–b"), its
    clearance and distance (m). The clearance ranks pairs by how close each is to its own stop,
    which the distance alone does not (a tool 5 mm above the table is fine, two links 5 mm apart
    are not). The k near pairs, clearance below ``within_m``: ``names``, ``clearance_m``,
    ``distance_m``, ``stop_margin_m`` (each (k,), m) and ``rate_rows`` ((k, n), m/rad: the row
    ``J_d`` of each pair, ``ḋ = J_d q̇``, columns in the robot's joint order)."""

    min_clearance_m: float = np.inf
    min_distance_m: float = np.inf
    closest_pair: str = ""
    names: list[str] = field(default_factory=list)
    clearance_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    distance_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    stop_margin_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rate_rows: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))


def _segment_placement(end: np.ndarray) -> pin.SE3:
    """Placement of a shape along its z axis from the origin to ``end``: centred, z along it."""
    R = pin.Quaternion.FromTwoVectors(np.array([0.0, 0.0, 1.0]), end / np.linalg.norm(end)).matrix()
    return pin.SE3(R, 0.5 * end)


def _dh_geometry(robot: RobotModel, radius_m: float) -> pin.GeometryModel:
    """Capsules round a DH arm's links and its pedestal (module docstring)."""
    model, geometry = robot.model, pin.GeometryModel()
    flange = model.frames[robot.flange_frame_id].placement.translation
    for j in range(1, model.njoints):
        end = model.jointPlacements[j + 1].translation if j + 1 < model.njoints else flange
        length = float(np.linalg.norm(end))
        if length >= MIN_LINK_LENGTH_M:
            geometry.addGeometryObject(pin.GeometryObject(model.names[j], j, 0, _segment_placement(end),
                                                          coal.Capsule(radius_m, length)))
    top = model.jointPlacements[1].translation
    height = top[2] - robot.cell.table_z_m
    if height >= MIN_LINK_LENGTH_M:
        centre = top - [0.0, 0.0, 0.5 * height]
        geometry.addGeometryObject(pin.GeometryObject(PEDESTAL, 0, 0, pin.SE3(np.eye(3), centre),
                                                      coal.Capsule(radius_m, height)))
    return geometry


def _points(obj: pin.GeometryObject) -> np.ndarray | None:
    """The vertices of a mesh or a box in its joint's frame (n × 3, m); None for another shape."""
    shape = obj.geometry
    if isinstance(shape, coal.BVHModelBase):
        points = np.asarray(shape.vertices())
    elif isinstance(shape, coal.Box):
        points = np.array(np.meshgrid(*([-h, h] for h in shape.halfSide))).reshape(3, -1).T
    else:
        return None
    return points @ obj.placement.rotation.T + obj.placement.translation


def _hull(points: np.ndarray) -> coal.ConvexBase:
    mesh = coal.BVHModelOBBRSS()
    mesh.beginModel(0, len(points))
    mesh.addVertices(points)
    mesh.endModel()
    mesh.buildConvexHull(True, "Qt")
    return mesh.convex


def _urdf_geometry(robot: RobotModel) -> pin.GeometryModel:
    """A URDF arm's collision geometry, one convex hull per link of its meshes and boxes (a link
    with one box keeps it; other shapes stay as they are)."""
    source, geometry = collision_geometry(robot), pin.GeometryModel()
    links: dict[int, list[pin.GeometryObject]] = {}
    for obj in source.geometryObjects:
        links.setdefault(obj.parentFrame, []).append(obj)
    for frame, objects in links.items():
        points = [_points(o) for o in objects]
        if any(p is None for p in points) or (len(objects) == 1 and isinstance(objects[0].geometry, coal.Box)):
            for obj in objects:
                geometry.addGeometryObject(obj)
        else:
            geometry.addGeometryObject(pin.GeometryObject(robot.model.frames[frame].name, objects[0].parentJoint,
                                                          frame, pin.SE3.Identity(), _hull(np.vstack(points))))
    return geometry


def arm_geometry(robot: RobotModel, link_radius_m: float) -> tuple[pin.GeometryModel, list[str]]:
    """The arm's own geometry (module docstring): a URDF arm's hulls, or a DH arm's capsules of
    ``link_radius_m`` (m) and its pedestal; each object placed on its Pinocchio joint
    (``parentJoint``, ``placement``: m, the joint's frame). With each object's name in the pairs:
    a DH link's joint name or ``PEDESTAL``, a URDF link's name, or its geometry's when it has several."""
    if robot.urdf_path is None:
        geometry = _dh_geometry(robot, link_radius_m)
        return geometry, [o.name for o in geometry.geometryObjects]
    geometry = _urdf_geometry(robot)
    links = [robot.model.frames[o.parentFrame].name for o in geometry.geometryObjects]
    return geometry, [link if links.count(link) == 1 else o.name for link, o in zip(links, geometry.geometryObjects)]


def find_srdf(urdf: Path) -> Path | None:
    """The SRDF beside a URDF (module docstring), or None."""
    names = [urdf.stem, ET.parse(urdf).getroot().get("name", "")]
    for folder in (urdf.parent, urdf.parent.parent / "srdf"):
        for name in filter(None, names):
            if (folder / f"{name}.srdf").is_file():
                return folder / f"{name}.srdf"
    return None


def _set_pairs(geometry: pin.GeometryModel, pairs: list[tuple[int, int, PairKind]]) -> None:
    geometry.removeAllCollisionPairs()
    for i, j, _ in pairs:
        geometry.addCollisionPair(pin.CollisionPair(i, j))


class CollisionModel:
    """Distances and rate rows of the arm's pairs (module docstring); :meth:`update` once a cycle.

    ``pairs`` lists the checked pairs (the held object's with the cell count only while holding), ``disabled``
    the arm pairs left out and why ("adjacent", "home", "always", "srdf")."""

    def __init__(self, robot: RobotModel, config: SafetyConfig):
        model = self._model = robot.model
        self._data = model.createData()
        self._q = pin.neutral(model)
        joints = [model.getJointId(name) for name in robot.joint_names]
        self._q_index = np.array([model.joints[j].idx_q for j in joints])
        self._v_index = np.array([model.joints[j].idx_v for j in joints])
        self._reorder = not np.array_equal(self._v_index, np.arange(model.nv))
        geometry, names, roles = self._objects(robot, config)
        self._tcp_placement = model.frames[robot.tcp_frame_id].placement
        body = [o.parentJoint for o in geometry.geometryObjects]
        margin = {PairKind.SELF: config.self_stop_margin_m, PairKind.SCENE: config.scene_stop_margin_m,
                  PairKind.TOOL_TABLE: config.tool_table_stop_margin_m}
        candidates = self._candidates(robot, roles, body)
        srdf = None if robot.urdf_path is None else find_srdf(robot.urdf_path)
        by_srdf = set()
        if srdf is not None:
            _set_pairs(geometry, candidates)
            pin.removeCollisionPairs(model, geometry, str(srdf))
            by_srdf = {(i, j) for i, j, _ in candidates if roles[i] == roles[j] == "link"}
            by_srdf -= {(cp.first, cp.second) for cp in geometry.collisionPairs}
        _set_pairs(geometry, candidates)
        contact = self._contacts(geometry, np.array([margin[kind] for _, _, kind in candidates]), robot)
        with_geometry = {b for b, role in zip(body, roles) if role in ("link", "tool", "held")}

        def parent(b: int) -> int | None:
            while b != 0:
                b = model.parents[b]
                if b in with_geometry:
                    return b
            return None

        self.disabled: dict[str, str] = {}
        pairs = []
        for (i, j, kind), (home, share) in zip(candidates, contact):
            why = ""
            if (i, j) in by_srdf:
                why = "srdf"
            elif kind is PairKind.SELF and not (srdf is not None and roles[i] == roles[j] == "link"):
                why = ("adjacent" if body[j] == parent(body[i]) or body[i] == parent(body[j])
                       else "home" if home else "always" if share >= ALWAYS_FRACTION else "")
            if why:
                self.disabled[f"{names[i]}–{names[j]}"] = why
            else:
                pairs.append((i, j, kind))

        _set_pairs(geometry, pairs)
        self._geometry, self._geometry_data = geometry, pin.GeometryData(geometry)
        self._results = list(self._geometry_data.distanceResults)  # views, refilled by each computeDistances
        self.pairs = [Pair(names[i], names[j], kind, margin[kind]) for i, j, kind in pairs]
        self._names = [p.name for p in self.pairs]
        self._margin = np.array([p.stop_margin_m for p in self.pairs])
        self._held = np.array([HELD in (p.a, p.b) for p in self.pairs], bool)
        #: the held object's pairs that count only while holding: those with the cell. Its pairs with
        #: the arm itself count open or closed (the space the gripper holds an object in is kept clear
        #: of the arm, or a box closed on there would start inside it)
        self._held_index = (self._held & np.array([p.kind is not PairKind.SELF for p in self.pairs])).nonzero()[0]
        moved = np.array([[j in model.supports[b][1:] for j in joints] for b in body], float)  # robot's order
        self._moved = np.stack([moved[[j for _, j, _ in pairs]], moved[[i for i, _, _ in pairs]]])  # (b, a)
        self._distance, self._clearance = np.zeros(len(pairs)), np.zeros(len(pairs))
        self._near = np.zeros((3, len(pairs)))  # clearance, distance, stop margin of the near pairs
        self._rows = np.zeros((len(pairs), robot.n))
        self._witness = np.zeros((2 * len(pairs), 6))  # the near pairs' witness rows (update's scratch)
        self._rates = np.zeros((2 * len(pairs), robot.n))
        self._out = Proximity()
        self._holding = True
        self._set_holding(False)
        reasons = list(self.disabled.values())
        log.info("collision model of %s: %d pairs %s (%d with the held object), %s; disabled: %s", robot.name,
                 len(self.pairs), {k.value: sum(p.kind is k for p in self.pairs) for k in PairKind},
                 int(self._held.sum()), f"SRDF {srdf}" if srdf else "no SRDF",
                 {why: reasons.count(why) for why in sorted(set(reasons))})

    @staticmethod
    def _objects(robot: RobotModel, config: SafetyConfig) -> tuple[pin.GeometryModel, list[str], list[str]]:
        """The geometry (module docstring), each object's name and role: link, tool, held, table
        or obstacle."""
        model = robot.model
        geometry, names = arm_geometry(robot, config.link_radius_m)
        roles = ["link"] * len(names)

        def add(name: str, role: str, joint: int, frame: int, placement: pin.SE3, shape) -> None:
            geometry.addGeometryObject(pin.GeometryObject(name, joint, frame, placement, shape))
            names.append(name)
            roles.append(role)

        tcp = model.frames[robot.tcp_frame_id]
        offset = pin.SE3(np.eye(3), np.asarray(config.tool_box_offset_m, float))
        add(TOOL, "tool", tcp.parentJoint, robot.tcp_frame_id, tcp.placement * offset, coal.Box(*config.tool_box_m))
        add(HELD, "held", tcp.parentJoint, robot.tcp_frame_id, tcp.placement, coal.Box(*config.held_box_m))
        table_centre = np.array([0.0, 0.0, robot.cell.table_z_m - 0.5 * TABLE_SIZE_M[2]])
        add(TABLE, "table", 0, 0, pin.SE3(np.eye(3), table_centre), coal.Box(*TABLE_SIZE_M))
        for o in config.obstacle:
            shape = coal.Box(*o.size_m) if o.shape == "box" else coal.Cylinder(o.radius_m, o.length_m)
            placement = pin.SE3(rpy_matrix(*np.radians(o.rpy_deg)), np.asarray(o.xyz_m, float))
            add(o.name, "obstacle", 0, 0, placement, shape)
        return geometry, names, roles

    def _candidates(self, robot: RobotModel, roles: list[str], body: list[int]) -> list[tuple[int, int, PairKind]]:
        """Object pairs (i < j) and their kinds before the disable rules: the cell's rules
        (module docstring), arm pairs on different joints."""
        model = self._model
        self._q[self._q_index] = robot.q_home
        J = pin.computeJointJacobians(model, self._data, self._q)
        vertical = {j: abs(J[5, model.joints[j].idx_v]) > 1.0 - 1e-9 for j in range(1, model.njoints)}
        out = []
        for i in range(len(roles)):
            for j in range(i + 1, len(roles)):
                cell = [r for r in (roles[i], roles[j]) if r in ("table", "obstacle")]
                if len(cell) == 2 or body[i] == body[j]:
                    continue
                if not cell:
                    out.append((i, j, PairKind.SELF))
                    continue
                arm, table = (i if roles[j] == cell[0] else j), cell[0] == "table"
                if roles[arm] == "tool":
                    out.append((i, j, PairKind.TOOL_TABLE if table else PairKind.SCENE))
                elif roles[arm] == "held" and not table:
                    out.append((i, j, PairKind.SCENE))
                elif roles[arm] == "link" and body[arm] != 0 and not (
                        table and all(vertical[k] for k in model.supports[body[arm]][1:])):
                    out.append((i, j, PairKind.SCENE))
        return out

    def _contacts(self, geometry: pin.GeometryModel, margins: np.ndarray, robot: RobotModel):
        """Per pair of ``geometry``: (closer than its margin at home, share of the ``SAMPLES``
        random postures in which it is)."""
        data = pin.GeometryData(geometry)
        results = list(data.distanceResults)
        rng = np.random.default_rng(0)
        postures = [robot.q_home, *rng.uniform(robot.q_min, robot.q_max, (SAMPLES, robot.n))]
        inside = np.zeros((len(postures), len(results)), bool)
        for s, q in enumerate(postures):
            self._q[self._q_index] = q
            pin.computeDistances(self._model, self._data, geometry, data, self._q)
            inside[s] = np.array([r.min_distance for r in results]) < margins
        return list(zip(inside[0], inside[1:].mean(axis=0)))

    def attach_held(self, offset_m: np.ndarray) -> None:
        """Place the held object's box with its centre at ``offset_m`` (m) in the TCP frame
        (:meth:`robot_site.safety.set_down.SetDown.attach`: where the gripper closed on it)."""
        held = self._geometry.geometryObjects[self._geometry.getGeometryId(HELD)]
        held.placement = self._tcp_placement * pin.SE3(np.eye(3), np.asarray(offset_m, float))

    def _set_holding(self, holding: bool) -> None:
        for k in self._held_index.tolist():
            (self._geometry_data.activateCollisionPair if holding else
             self._geometry_data.deactivateCollisionPair)(int(k))
        self._holding = holding

    def update(self, q: np.ndarray, holding: bool, within_m: float) -> Proximity:
        """Every active pair's distance at joint positions ``q`` (rad, the robot's order), the held
        object's pairs only while ``holding``; the rate rows of the pairs whose clearance is below
        ``within_m`` (m). Returns the :class:`Proximity`, overwritten by the next call."""
        if holding != self._holding:
            self._set_holding(holding)
        self._q[self._q_index] = q
        pin.computeDistances(self._model, self._data, self._geometry, self._geometry_data, self._q)
        d, c, out = self._distance, self._clearance, self._out
        d[:] = [r.min_distance for r in self._results]
        np.subtract(d, self._margin, out=c)
        if not holding:
            c[self._held_index] = np.inf
        closest = c.argmin()
        out.min_clearance_m, out.min_distance_m = c[closest].item(), d[closest].item()
        out.closest_pair = self._names[closest]
        near = (c < within_m).nonzero()[0]
        k = len(near)
        out.rate_rows = self._rows[:k]
        if not k:  # nothing near: empty views, no gathering
            out.names.clear()
            out.clearance_m, out.distance_m, out.stop_margin_m = self._near[:, :0]
            return out
        near_list = near.tolist()
        out.names[:] = [self._names[i] for i in near_list]
        out.clearance_m = c.take(near, out=self._near[0, :k])
        out.distance_m = d.take(near, out=self._near[1, :k])
        out.stop_margin_m = self._margin.take(near, out=self._near[2, :k])
        J = pin.computeJointJacobians(self._model, self._data)  # world frame, at computeDistances' q
        if self._reorder:
            J = J[:, self._v_index]
        results, w = self._results, self._witness  # [n̂; p × n̂] of each witness point: b's rows, then a's
        for row, i in enumerate(near_list):
            r = results[i]
            nx, ny, nz = r.normal.tolist()
            x, y, z = r.getNearestPoint2().tolist()
            w[row] = (nx, ny, nz, y * nz - z * ny, z * nx - x * nz, x * ny - y * nx)
            x, y, z = r.getNearestPoint1().tolist()
            w[k + row] = (nx, ny, nz, y * nz - z * ny, z * nx - x * nz, x * ny - y * nx)
        rates = np.matmul(w[:2 * k], J, out=self._rates[:2 * k]).reshape(2, k, -1)
        rates *= self._moved[:, near]
        np.subtract(rates[0], rates[1], out=out.rate_rows)
        return out
