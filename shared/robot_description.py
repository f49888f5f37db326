"""The robot's description on the wire: the reply of the queryable ``hmi/<robot>/model``.

The site answers a Zenoh ``get`` on ``hmi/<robot>/model`` with one msgpack map (schema version
:data:`SCHEMA_VERSION`, documented in ``docs/protocol.md``) so that a viewer anywhere can draw
the arm at the joint positions of each ``RobotState``: its kinematic tree, its limits, the tool
(TCP) offset, the EE camera's mount and field of view, and the simulated cell (table, block).

The kinematic tree is given in one form for every robot, the one Pinocchio builds from a DH
table (paper §5.2) or a URDF: joint ``i`` sits on its parent joint's frame (``parent`` = -1: the
robot base) at ``placement`` (for q = 0) and moves about (revolute) or along (prismatic) its
unit ``axis`` in its own frame, so

    T_i(q) = T_parent(q) · placement_i · motion(axis_i, q[state_index_i])

where ``state_index`` indexes ``RobotState.q_rad``. The flange and the TCP are fixed frames on a
joint. The source table is sent as well: ``dh`` (standard DH rows) for a DH robot, ``urdf`` (the
URDF text) for a URDF one, with ``links``: where each URDF link's frame sits on the tree (for its
``<visual>`` geometry).

:func:`decode` validates everything (types, finite numbers, unit quaternions and axes, a tree
whose parents come first, sizes) and raises :class:`~shared.messages.ProtocolError` for anything
else, like the message codec.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import msgpack

from shared.messages import (
    MAX_JOINTS, ProtocolError, boolean, integer, one_of, optional, quaternion, real, text, vector, wire,
)

SCHEMA_VERSION: tuple[int, int] = (1, 0)
TYPE = "model"
MAX_DESCRIPTION_BYTES = 4 * 1024 * 1024
MAX_URDF_CHARS = 2_000_000
JOINT_TYPES = ("revolute", "prismatic")
KINEMATICS = ("dh", "urdf")
_LIMIT = 1e6
_UNIT_AXIS_TOLERANCE = 1e-6


def _nested(cls):
    return lambda name, value: _parse(cls, value, name)


def _many(cls, max_len: int):
    def check(name: str, value: Any) -> tuple:
        if not isinstance(value, (list, tuple)):
            raise ProtocolError(f"{name}: expected an array, got {type(value).__name__}")
        if len(value) > max_len:
            raise ProtocolError(f"{name}: more than {max_len} elements")
        return tuple(cls(f"{name}[{i}]", v) for i, v in enumerate(value))

    return check


def _unit_axis(name: str, value: Any) -> tuple[float, float, float]:
    axis = vector(3, 1.0 + _UNIT_AXIS_TOLERANCE)(name, value)
    if abs(math.hypot(*axis) - 1.0) > _UNIT_AXIS_TOLERANCE:
        raise ProtocolError(f"{name}: not a unit vector")
    return axis


def _long_text(name: str, value: Any) -> str:
    if not isinstance(value, str):
        return text(name, value)  # raises: not a string
    if len(value) > MAX_URDF_CHARS:
        raise ProtocolError(f"{name}: longer than {MAX_URDF_CHARS} characters")
    return value


def _interval(name: str, value: Any) -> tuple[float, float]:
    lo, hi = vector(2)(name, value)
    if not lo < hi:
        raise ProtocolError(f"{name}: expected [low, high] with low < high")
    return lo, hi


@dataclass(frozen=True)
class Placement:
    """A rigid transform parent → child: translation (m) then rotation (unit quaternion w, x, y, z)."""

    xyz_m: tuple[float, float, float] = wire(vector(3))
    wxyz: tuple[float, float, float, float] = wire(quaternion)


@dataclass(frozen=True)
class Joint:
    """One joint of the tree (module docstring); limits in rad (or m for a prismatic joint) and s."""

    name: str = wire(text)
    type: str = wire(one_of(*JOINT_TYPES))
    parent: int = wire(integer(-1, MAX_JOINTS - 1))
    placement: Placement = wire(_nested(Placement))
    axis: tuple[float, float, float] = wire(_unit_axis)
    state_index: int = wire(integer(0, MAX_JOINTS - 1))
    q_min: float = wire(real(-_LIMIT, _LIMIT))
    q_max: float = wire(real(-_LIMIT, _LIMIT))
    dq_max: float = wire(real(0.0, _LIMIT))
    ddq_max: float = wire(real(0.0, _LIMIT))
    dddq_max: float = wire(real(0.0, _LIMIT))


@dataclass(frozen=True)
class FixedFrame:
    """A frame fixed on joint ``parent``'s frame (the flange, the TCP)."""

    parent: int = wire(integer(-1, MAX_JOINTS - 1))
    placement: Placement = wire(_nested(Placement))


@dataclass(frozen=True)
class LinkFrame:
    """Where a URDF link's frame sits: on joint ``parent``'s frame at ``placement`` (a viewer
    draws the link's ``<visual>`` geometry there)."""

    name: str = wire(text)
    parent: int = wire(integer(-1, MAX_JOINTS - 1))
    placement: Placement = wire(_nested(Placement))


@dataclass(frozen=True)
class DHRow:
    """One standard-DH row, ``A_i = Rz(q_i + θ_offset) · Tz(d) · Tx(a) · Rx(α)``."""

    a_m: float = wire(real(-100.0, 100.0))
    alpha_rad: float = wire(real(-10.0, 10.0))
    d_m: float = wire(real(-100.0, 100.0))
    theta_offset_rad: float = wire(real(-10.0, 10.0))


@dataclass(frozen=True)
class Cell:
    """The work cell in the base frame: table top height, the region block and target are placed
    in, and the block's size (l, w, h)."""

    table_z_m: float = wire(real(-100.0, 100.0))
    region_x_m: tuple[float, float] = wire(_interval)
    region_y_m: tuple[float, float] = wire(_interval)
    block_size_m: tuple[float, float, float] = wire(vector(3, 10.0))


@dataclass(frozen=True)
class CameraView:
    """A camera's pinhole view: its pose on its carrier (for the EE camera: TCP → camera, OpenCV
    axes: z the optical axis, x right, y down), image size and focal lengths in pixels."""

    mount: Placement = wire(_nested(Placement))
    width_px: int = wire(integer(1, 8192))
    height_px: int = wire(integer(1, 8192))
    fx_px: float = wire(real(1e-3, 1e6))
    fy_px: float = wire(real(1e-3, 1e6))


@dataclass(frozen=True)
class RobotDescription:
    """The reply of ``hmi/<robot>/model`` (module docstring)."""

    TYPE: ClassVar[str] = TYPE
    robot: str = wire(text)
    name: str = wire(text)
    description: str = wire(text)
    nominal_estimate: bool = wire(boolean)
    kinematics: str = wire(one_of(*KINEMATICS))
    joints: tuple[Joint, ...] = wire(_many(_nested(Joint), MAX_JOINTS))
    flange: FixedFrame = wire(_nested(FixedFrame))
    tcp: FixedFrame = wire(_nested(FixedFrame))
    home_q_rad: tuple[float, ...] = wire(_many(real(-_LIMIT, _LIMIT), MAX_JOINTS))
    cell: Cell = wire(_nested(Cell))
    ee_camera: CameraView | None = wire(optional(_nested(CameraView)))
    dh: tuple[DHRow, ...] | None = wire(optional(_many(_nested(DHRow), MAX_JOINTS)))
    urdf: str | None = wire(optional(_long_text))
    links: tuple[LinkFrame, ...] = wire(_many(_nested(LinkFrame), 4 * MAX_JOINTS), ())

    def encode(self) -> bytes:
        return encode(self)


def _parse(cls, value: Any, prefix: str):
    if not isinstance(value, dict):
        raise ProtocolError(f"{prefix}: expected a map, got {type(value).__name__}")
    out = {}
    for f in dataclasses.fields(cls):
        if f.name not in value:
            if f.default is not dataclasses.MISSING:
                out[f.name] = f.default
                continue
            raise ProtocolError(f"{prefix}: missing field '{f.name}'")
        out[f.name] = f.metadata["validate"](f"{prefix}.{f.name}", value[f.name])
    return cls(**out)


def _check_tree(d: RobotDescription) -> None:
    n = len(d.joints)
    if n == 0:
        raise ProtocolError("model.joints: at least one joint")
    for i, joint in enumerate(d.joints):
        if joint.parent >= i:
            raise ProtocolError(f"model.joints[{i}].parent: {joint.parent} must name an earlier joint (or -1)")
        if joint.state_index >= n:
            raise ProtocolError(f"model.joints[{i}].state_index: {joint.state_index} ≥ {n} joints")
        if not joint.q_min < joint.q_max:
            raise ProtocolError(f"model.joints[{i}]: q_min must be < q_max")
    if sorted(j.state_index for j in d.joints) != list(range(n)):
        raise ProtocolError("model.joints: state_index must number the joints 0..n-1 once each")
    for name in ("flange", "tcp"):
        if getattr(d, name).parent >= n:
            raise ProtocolError(f"model.{name}.parent: no joint {getattr(d, name).parent}")
    if len(d.home_q_rad) != n:
        raise ProtocolError(f"model.home_q_rad: expected {n} values, got {len(d.home_q_rad)}")
    if (d.kinematics == "dh") != (d.dh is not None) or (d.kinematics == "urdf") != (d.urdf is not None):
        raise ProtocolError(f"model: kinematics '{d.kinematics}' needs its table ('dh' rows or 'urdf' text), only")
    if d.dh is not None and len(d.dh) != n:
        raise ProtocolError(f"model.dh: expected {n} rows, got {len(d.dh)}")
    for i, frame in enumerate(d.links):
        if frame.parent >= n:
            raise ProtocolError(f"model.links[{i}].parent: no joint {frame.parent}")


def validate(description: RobotDescription) -> RobotDescription:
    """``description`` with every field checked, or raise ProtocolError."""
    d = _parse(RobotDescription, dataclasses.asdict(description), "model")
    _check_tree(d)
    return d


def encode(description: RobotDescription) -> bytes:
    """Validate and pack; raises ProtocolError for an invalid description."""
    body = dataclasses.asdict(validate(description))
    body["v"], body["type"] = SCHEMA_VERSION, TYPE
    payload = msgpack.packb(body)
    if len(payload) > MAX_DESCRIPTION_BYTES:
        raise ProtocolError(f"encoded model is {len(payload)} B > {MAX_DESCRIPTION_BYTES} B")
    return payload


def decode(payload: bytes | bytearray | memoryview) -> RobotDescription:
    """Unpack and validate a description; raise ProtocolError for anything else."""
    if len(payload) > MAX_DESCRIPTION_BYTES:
        raise ProtocolError(f"model payload of {len(payload)} B exceeds {MAX_DESCRIPTION_BYTES} B")
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True, max_bin_len=0, max_ext_len=0,
                               max_str_len=MAX_URDF_CHARS * 4)
    except Exception as exc:  # msgpack raises many types
        raise ProtocolError(f"not a msgpack map: {type(exc).__name__}: {exc}") from None
    if not isinstance(body, dict):
        raise ProtocolError(f"expected a msgpack map, got {type(body).__name__}")
    version = body.get("v")
    if not (isinstance(version, list) and len(version) == 2 and all(type(x) is int for x in version)):
        raise ProtocolError(f"bad schema version {version!r}; expected [major, minor]")
    if version[0] != SCHEMA_VERSION[0]:
        raise ProtocolError(f"unsupported model schema major version {version[0]} (speak {SCHEMA_VERSION[0]})")
    if body.get("type") != TYPE:
        raise ProtocolError(f"expected a {TYPE!r} reply, got type {body.get('type')!r}")
    d = _parse(RobotDescription, body, "model")
    _check_tree(d)
    return d
