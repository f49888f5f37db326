"""Loading an arm: a shipped robot, a DH robot file, or a URDF as it comes.

:func:`load_robot` takes a shipped robot's name (``robot_site/robots/<name>.toml``), a DH robot
file (``.toml``, :mod:`robot_site.kinematics.model`) or a URDF (``.urdf``). A URDF needs nothing else:

* **TCP frame**: ``tcp_frame`` (``--tcp-frame``), else the robot file's ``flange_frame``, else
  the last link of the chain: the deepest link reached from the root through revolute and fixed
  joints only (a gripper's prismatic fingers are not the arm), the last in the file on a tie
  (the UR5's ``tool0``, the Panda's ``panda_hand_tcp``). ``tcp_offset_m`` (``--tcp-offset``)
  or the robot file's ``[tool]`` moves the TCP from that frame (default: none).
* **Arm joints**: the revolute joints from the root to the TCP frame, in chain order; every
  other joint (the Panda's fingers) is locked at its neutral position clipped to its limits
  (``pinocchio.buildReducedModel``). A continuous (unlimited) joint on the chain is refused.
* **Limits**: position and velocity from the URDF. Acceleration and jerk from the velocity
  limit: ``q̈_max = q̇_max / DEFAULT_ACCEL_TIME_S`` (full speed in 0.4 s) and
  ``j_max = q̈_max / DEFAULT_JERK_TIME_S`` (full acceleration in 0.1 s) -- the ratios of the
  shipped robot files (PUMA 560: 120 °/s, 300 °/s², 3000 °/s³), and for the Panda below its
  datasheet's acceleration (7.5–20 rad/s²) and jerk (3750–10000 rad/s³) limits.
* **Home and cell**: :func:`robot_site.kinematics.workspace.place_cell` (the tool pointing down above the
  middle of a cell placed within reach), once per process for the same URDF and robot-file data.
* **Collision geometry** (:func:`collision_geometry`, for :mod:`robot_site.safety.collision`): the
  URDF's ``<collision>`` elements, reduced with the same locked joints; ``package://`` meshes are
  looked up in the URDF's parent directories.

A robot file without DH columns (``limits``, ``--limits``) overrides any of it: top-level keys
(``home_q_deg``, ``flange_frame``, ``[tool]``, ``[cell]``, ``name``, ...) replace the
URDF's values, and each ``[[joint]]`` (by ``name``, an arm joint) replaces the keys it gives.
With a ``[cell]`` but no ``home_q_deg``, home is solved above that cell's middle.
"""

from __future__ import annotations

import copy
import hashlib
import json
import logging
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pinocchio as pin

from robot_site.kinematics import workspace
from robot_site.kinematics.model import RobotFile, RobotModel
from shared import config as cfg

log = logging.getLogger(__name__)

ROBOTS_DIR = Path(__file__).resolve().parent.parent / "robots"
DEFAULT_ACCEL_TIME_S = 0.4
DEFAULT_JERK_TIME_S = 0.1
#: the cells this process has placed, by the URDF's content and the robot file's data: placing
#: one solves a few thousand IK problems (a second or more), and a process that builds the same
#: arm again (the tests, the benchmarks' in-process sites) gets the same placement
_PLACED: dict[tuple[str, str], workspace.Placement] = {}


def available_robots() -> list[str]:
    """Names of the robot files shipped in ``robot_site/robots``."""
    return sorted(p.stem for p in ROBOTS_DIR.glob("*.toml"))


def load_robot(name_or_path: str | Path, limits_toml: str | Path | None = None, tcp_frame: str = "",
               tcp_offset_m: tuple[float, ...] = ()) -> RobotModel:
    """A shipped robot by name (``puma560``, ``grb3016``), a DH robot file (``.toml``) or a URDF
    (module docstring). Raises ``ConfigError`` naming what is wrong."""
    text = str(name_or_path)
    path = ROBOTS_DIR / f"{text}.toml" if text in available_robots() else Path(text)
    if path.suffix == ".urdf":
        if not path.is_file():
            raise cfg.ConfigError(f"{path}: no such URDF file")
        return load_urdf(path, limits_toml, tcp_frame, tcp_offset_m)
    if path.suffix != ".toml" or not path.is_file():
        raise cfg.ConfigError(
            f"unknown robot {text!r}: expected one of {', '.join(available_robots())}, "
            "a robot .toml file or a .urdf file"
        )
    if tcp_frame or limits_toml:
        raise cfg.ConfigError(f"{path}: a TCP frame and a limits file apply to a .urdf model only")
    overrides = {"tool.xyz_m": list(tcp_offset_m)} if tcp_offset_m else None
    spec = cfg.load(RobotFile, path, overrides)
    try:
        return RobotModel.from_dh(spec)
    except ValueError as exc:
        raise cfg.ConfigError(f"{path}: {exc}") from None


def load_urdf(path: Path, limits_toml: str | Path | None = None, tcp_frame: str = "",
              tcp_offset_m: tuple[float, ...] = ()) -> RobotModel:
    """A URDF arm with its limits, TCP, home and cell (module docstring)."""
    user = cfg.read_toml(limits_toml) if limits_toml else {}
    origin = str(limits_toml or path)
    tree = _read_urdf(path)
    tcp_link = tcp_frame or user.get("flange_frame") or _last_link(tree)
    if tcp_link not in tree["links"]:
        raise cfg.ConfigError(f"{path}: no link '{tcp_link}' for the TCP (links: {', '.join(tree['links'])})")
    arm = _chain(tree, tcp_link, path)
    try:
        full = pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError) as exc:
        raise cfg.ConfigError(f"{path}: not a usable URDF: {exc}") from None
    model = _lock_all_but(full, arm)
    data = _merge(_defaults(path, model, arm, tcp_link), user, origin)
    if tcp_frame:
        data["flange_frame"] = tcp_frame
    if tcp_offset_m:
        data.setdefault("tool", {})["xyz_m"] = list(tcp_offset_m)
    place_home, place_cell = "home_q_deg" not in data, "cell" not in data
    if place_home:  # a placeholder inside the limits until home is solved
        data["home_q_deg"] = [0.5 * (j["q_min_deg"] + j["q_max_deg"]) for j in data["joint"]]
    spec = cfg.from_dict(RobotFile, data, origin)
    try:
        robot = RobotModel.from_urdf(spec, model)
        robot.urdf_path = path
        if place_cell:
            placed = _place_cell(robot, path, data)
            robot.place(robot.q_home if not place_home else placed.q_home, placed.cell)
        elif place_home:
            c = robot.cell
            middle = (np.mean(c.region_x_m), np.mean(c.region_y_m), c.table_z_m + workspace.HOME_HEIGHT_M)
            q_home = workspace.home_posture(robot, middle)
            if q_home is None:
                raise ValueError(f"no IK solution with the tool down {workspace.HOME_HEIGHT_M} m above the "
                                 "cell's middle: give home_q_deg")
            robot.place(q_home, robot.cell)
    except ValueError as exc:
        raise cfg.ConfigError(f"{origin}: {exc}") from None
    c = robot.cell
    log.info("URDF %s: arm joints %s, TCP frame %s + %s m; limits %s; home %s deg%s; cell: table z %.3f m, "
             "x %s m, y %s m%s", path.name, ", ".join(robot.joint_names), spec.flange_frame, list(spec.tool.xyz_m),
             f"from the URDF, overridden by {limits_toml}" if limits_toml else "from the URDF",
             np.round(np.degrees(robot.q_home), 2).tolist(), " (solved)" if place_home else "",
             c.table_z_m, list(c.region_x_m), list(c.region_y_m), " (placed)" if place_cell else "")
    return robot


def _place_cell(robot: RobotModel, path: Path, data: dict) -> workspace.Placement:
    """:func:`workspace.place_cell` of ``robot``, built from the URDF at ``path`` and ``data``;
    once per process for the same URDF and data (a copy each time)."""
    key = (hashlib.sha256(path.read_bytes()).hexdigest(), json.dumps(data, sort_keys=True, default=str))
    if key not in _PLACED:
        _PLACED[key] = workspace.place_cell(robot)
    return copy.deepcopy(_PLACED[key])


def _read_urdf(path: Path) -> dict:
    """Links (in file order) and joints (by child link: name, type, parent) of a URDF."""
    try:
        root = ET.parse(path).getroot()
    except (ET.ParseError, OSError) as exc:
        raise cfg.ConfigError(f"{path}: not a usable URDF: {exc}") from None
    links = [link.get("name") for link in root.iter("link")]
    joints = {}
    for joint in root.iter("joint"):
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            continue  # e.g. a <transmission>'s joint reference
        joints[child.get("link")] = (joint.get("name"), joint.get("type"), parent.get("link"))
    if not links:
        raise cfg.ConfigError(f"{path}: not a usable URDF: no <link>")
    return {"links": links, "joints": joints}


def _last_link(tree: dict) -> str:
    """The deepest link reached through revolute and fixed joints; the last in the file on a tie."""
    depth: dict[str, int | None] = {}

    def depth_of(link: str) -> int | None:
        if link not in depth:
            joint = tree["joints"].get(link)
            if joint is None:
                depth[link] = 0
            else:
                up = depth_of(joint[2]) if joint[1] in ("revolute", "fixed") else None
                depth[link] = None if up is None else up + 1
        return depth[link]

    reached = [(depth_of(link), i, link) for i, link in enumerate(tree["links"]) if depth_of(link) is not None]
    return max(reached)[2]


def _chain(tree: dict, tcp_link: str, path: Path) -> list[str]:
    """The movable joints from the root to ``tcp_link``, in chain order; revolute only."""
    arm, link = [], tcp_link
    while link in tree["joints"]:
        name, kind, parent = tree["joints"][link]
        if kind == "continuous":
            raise cfg.ConfigError(f"{path}: joint '{name}' is continuous (no limits): make it revolute with "
                                  "<limit lower upper>")
        if kind not in ("revolute", "fixed"):
            raise cfg.ConfigError(f"{path}: joint '{name}' ({kind}) on the chain to '{tcp_link}': only revolute "
                                  "arm joints are supported")
        if kind == "revolute":
            arm.append(name)
        link = parent
    if not arm:
        raise cfg.ConfigError(f"{path}: no revolute joint between the root and '{tcp_link}'")
    return arm[::-1]


def collision_geometry(robot: RobotModel) -> pin.GeometryModel:
    """The ``<collision>`` geometry of a URDF arm on ``robot.model`` (meshes as loaded, locked
    joints removed as in :func:`load_urdf`). Raises ``ConfigError`` when a mesh is missing."""
    path = robot.urdf_path
    full = pin.buildModelFromUrdf(str(path))
    try:
        geometry = pin.buildGeomFromUrdf(full, str(path), pin.COLLISION,
                                         package_dirs=[str(p) for p in path.resolve().parents])
    except (RuntimeError, ValueError) as exc:
        raise cfg.ConfigError(f"{path}: collision geometry not loaded: {exc}") from None
    model, geometry = _lock_all_but(full, robot.joint_names, geometry)
    assert list(model.names) == list(robot.model.names), "the reduced models differ"
    return geometry


def _lock_all_but(model: pin.Model, arm: list[str], geometry: pin.GeometryModel | None = None):
    """``model`` with every joint not in ``arm`` locked at its neutral position, clipped to its
    limits; with ``geometry``, the pair (model, geometry) reduced alike."""
    lock = [i for i in range(1, model.njoints) if model.names[i] not in arm]
    if not lock:
        return model if geometry is None else (model, geometry)
    q_ref = np.clip(pin.neutral(model), model.lowerPositionLimit, model.upperPositionLimit)
    if geometry is None:
        return pin.buildReducedModel(model, lock, q_ref)
    return pin.buildReducedModel(model, geometry, lock, q_ref)


def _defaults(path: Path, model: pin.Model, arm: list[str], tcp_link: str) -> dict:
    """The robot file a URDF implies (module docstring), without home and cell."""
    joints = []
    for name in arm:
        jm = model.joints[model.getJointId(name)]
        lo, hi = np.degrees(model.lowerPositionLimit[jm.idx_q]), np.degrees(model.upperPositionLimit[jm.idx_q])
        dq = float(np.degrees(model.velocityLimit[jm.idx_v]))
        ddq = dq / DEFAULT_ACCEL_TIME_S
        joints.append({"name": name, "q_min_deg": float(lo), "q_max_deg": float(hi), "dq_max_deg_s": dq,
                       "ddq_max_deg_s2": ddq, "dddq_max_deg_s3": ddq / DEFAULT_JERK_TIME_S})
    return {"name": model.name or path.stem, "description": f"{path.name} (URDF)", "flange_frame": tcp_link,
            "joint": joints}


def _merge(defaults: dict, user: dict, origin: str) -> dict:
    """``defaults`` with the robot file ``user`` on top (module docstring)."""
    data = {**defaults, **{k: v for k, v in user.items() if k != "joint"}}
    by_name = {j["name"]: dict(j) for j in defaults["joint"]}
    for entry in user.get("joint", []):
        if not isinstance(entry, dict) or entry.get("name") not in by_name:
            raise cfg.ConfigError(f"{origin}: [[joint]] {entry.get('name') if isinstance(entry, dict) else entry!r}"
                                  f" is not an arm joint of the URDF (arm joints: {', '.join(by_name)})")
        by_name[entry["name"]].update(entry)
    data["joint"] = list(by_name.values())
    return data

