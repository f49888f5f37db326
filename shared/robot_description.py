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
else, like the message codec: the same msgspec field types (``shared.messages``) on msgpack's
size limits, and the tree's consistency checked after.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgpack
import msgspec
from msgspec import Meta

from shared.messages import (
    MAX_JOINTS, ProtocolError, Quaternion, Real, Text, Vector3, explain, normalise_unit_quaternions, pack,
)

SCHEMA_VERSION: tuple[int, int] = (1, 0)
TYPE = "model"
MAX_DESCRIPTION_BYTES = 4 * 1024 * 1024
MAX_URDF_CHARS = 2_000_000
JOINT_TYPES = ("revolute", "prismatic")
KINEMATICS = ("dh", "urdf")
_LIMIT = 1e6
_UNIT_AXIS_TOLERANCE = 1e-6

JointIndex = Annotated[int, Meta(ge=-1, le=MAX_JOINTS - 1)]
StateIndex = Annotated[int, Meta(ge=0, le=MAX_JOINTS - 1)]
Bounded = Real(-_LIMIT, _LIMIT)
Positive = Real(0.0, _LIMIT)
Pixels = Annotated[int, Meta(ge=1, le=8192)]
Interval = tuple[Real(-100.0, 100.0), Real(-100.0, 100.0)]


class _Struct(msgspec.Struct, frozen=True, kw_only=True):
    pass


class Placement(_Struct):
    """A rigid transform parent → child: translation (m) then rotation (unit quaternion w, x, y, z)."""

    xyz_m: Vector3
    wxyz: Quaternion

    def __post_init__(self) -> None:
        normalise_unit_quaternions(self, ("wxyz",))


class Joint(_Struct):
    """One joint of the tree (module docstring); limits in rad (or m for a prismatic joint) and s."""

    name: Text
    type: Literal["revolute", "prismatic"]
    parent: JointIndex
    placement: Placement
    axis: tuple[Real(-1.1, 1.1), Real(-1.1, 1.1), Real(-1.1, 1.1)]
    state_index: StateIndex
    q_min: Bounded
    q_max: Bounded
    dq_max: Positive
    ddq_max: Positive
    dddq_max: Positive

    def __post_init__(self) -> None:
        if abs(math.hypot(*self.axis) - 1.0) > _UNIT_AXIS_TOLERANCE:
            raise ProtocolError("axis: not a unit vector")
        if not self.q_min < self.q_max:
            raise ProtocolError("q_min must be < q_max")


class FixedFrame(_Struct):
    """A frame fixed on joint ``parent``'s frame (the flange, the TCP)."""

    parent: JointIndex
    placement: Placement


class LinkFrame(_Struct):
    """Where a URDF link's frame sits: on joint ``parent``'s frame at ``placement`` (a viewer
    draws the link's ``<visual>`` geometry there)."""

    name: Text
    parent: JointIndex
    placement: Placement


class DHRow(msgspec.Struct, frozen=True):
    """One standard-DH row, ``A_i = Rz(q_i + θ_offset) · Tz(d) · Tx(a) · Rx(α)``."""

    a_m: Real(-100.0, 100.0)
    alpha_rad: Real(-10.0, 10.0)
    d_m: Real(-100.0, 100.0)
    theta_offset_rad: Real(-10.0, 10.0)


class Cell(_Struct):
    """The work cell in the base frame: table top height, the region block and target are placed
    in, and the block's size (l, w, h)."""

    table_z_m: Real(-100.0, 100.0)
    region_x_m: Interval
    region_y_m: Interval
    block_size_m: tuple[Real(-10.0, 10.0), Real(-10.0, 10.0), Real(-10.0, 10.0)]

    def __post_init__(self) -> None:
        for name in ("region_x_m", "region_y_m"):
            lo, hi = getattr(self, name)
            if not lo < hi:
                raise ProtocolError(f"{name}: expected [low, high] with low < high")


class CameraView(_Struct):
    """A camera's pinhole view: its pose on its carrier (for the EE camera: TCP → camera, OpenCV
    axes: z the optical axis, x right, y down), image size and focal lengths in pixels."""

    mount: Placement
    width_px: Pixels
    height_px: Pixels
    fx_px: Real(1e-3, 1e6)
    fy_px: Real(1e-3, 1e6)


class RobotDescription(_Struct, tag_field="type", tag=TYPE):
    """The reply of ``hmi/<robot>/model`` (module docstring)."""

    robot: Text
    name: Text
    description: Text
    nominal_estimate: bool
    kinematics: Literal["dh", "urdf"]
    joints: Annotated[tuple[Joint, ...], Meta(min_length=1, max_length=MAX_JOINTS)]
    flange: FixedFrame
    tcp: FixedFrame
    home_q_rad: Annotated[tuple[Bounded, ...], Meta(max_length=MAX_JOINTS)]
    cell: Cell
    ee_camera: CameraView | None
    dh: Annotated[tuple[DHRow, ...], Meta(max_length=MAX_JOINTS)] | None
    urdf: Annotated[str, Meta(max_length=MAX_URDF_CHARS)] | None
    links: Annotated[tuple[LinkFrame, ...], Meta(max_length=4 * MAX_JOINTS)] = ()
    v: tuple[int, int] = SCHEMA_VERSION

    def encode(self) -> bytes:
        return encode(self)


def _check_tree(d: RobotDescription) -> None:
    n = len(d.joints)
    for i, joint in enumerate(d.joints):
        if joint.parent >= i:
            raise ProtocolError(f"model.joints[{i}].parent: {joint.parent} must name an earlier joint (or -1)")
        if joint.state_index >= n:
            raise ProtocolError(f"model.joints[{i}].state_index: {joint.state_index} ≥ {n} joints")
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


def _packed(description: RobotDescription) -> tuple[bytes, RobotDescription]:
    """The payload of ``description`` and the description decoded (checked) from it."""
    payload = pack(description, TYPE, MAX_DESCRIPTION_BYTES)
    return payload, decode(payload)


def validate(description: RobotDescription) -> RobotDescription:
    """``description`` with every field checked, or raise ProtocolError."""
    return _packed(description)[1]


def encode(description: RobotDescription) -> bytes:
    """Pack and validate what was written; raises ProtocolError for an invalid description."""
    return _packed(description)[0]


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
    try:
        d = msgspec.convert(body, RobotDescription)
    except msgspec.ValidationError as exc:
        raise explain(TYPE, body, exc) from None
    _check_tree(d)
    return d
