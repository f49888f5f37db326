"""Wire messages and their msgpack codec (docs/design.md; the field tables are ``docs/protocol.md``).

Every message is a msgpack map with an envelope and a body:

=========  ==============================================================
``v``      schema version ``[major, minor]``; a different major is refused,
           a newer minor is accepted (unknown keys are ignored)
``type``   ``"hand"``, ``"state"``, ``"scene"``, ``"estop"`` or ``"camera"``
``seq``    sender's sequence number, integer in ``[0, 2**63)``
``t``      sender's wall-clock time when the message was stamped, UNIX s
=========  ==============================================================

The messages are `msgspec <https://jcristharif.com/msgspec/>`_ structs: each field's type carries
its wire rule (``Annotated[float, Meta(ge=…, le=…)]`` for a bounded finite number, fixed-length
tuples for vectors, string enums (``Mode``) for enumerations, ``max_length`` for strings and joint arrays), and
msgspec's compiled validator checks them all in one pass. Decoding is two compiled steps:
``msgpack.unpackb`` with the protocol's size limits (no ``bin``/``ext``, ≤ 64 array elements and map
keys, short strings), then ``msgspec.convert`` into the struct of the message's ``type``; unit
quaternions are checked (and renormalised) in ``__post_init__``. Encoding packs with msgspec and
validates what it wrote with the same schema, so a sender can never put a message that a receiver
refuses.

:func:`decode` raises :class:`ProtocolError` -- and nothing else -- for any payload that is not a
valid message, with the offending field named. A receiver drops and counts such payloads.
"""

from __future__ import annotations

import enum
import math
import re
from typing import Annotated, Any, ClassVar

import msgpack
import msgspec
from msgspec import Meta

SCHEMA_VERSION: tuple[int, int] = (1, 0)
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_POSITION_M = 100.0
MAX_JOINTS = 16
MAX_TEXT = 256
UNIT_QUATERNION_TOLERANCE = 1e-3


class Mode(enum.StrEnum):
    """The site's control mode (``docs/design.md``, "Modes"); on the wire, the member's name.

    A ``StrEnum``: ``Mode.TRACK == "TRACK"``, so a decoded message, a JSON telemetry line and the
    code compare alike.
    """

    TRACK = "TRACK"  #: following the hand
    HOLD = "HOLD"  #: no fresh hand sample (or not tracked): jerk-limited stop, desired pose frozen
    ESTOP = "ESTOP"  #: latched by an e-stop until a release
    FAULT = "FAULT"  #: latched by a limit violation, a Ruckig error or a driver fault until restart


MODES = tuple(m.value for m in Mode)


class Rejection(enum.StrEnum):
    """Why the site's intake refused a payload (``RobotState.rejected``, ``rejected_by_reason``)."""

    INVALID = "invalid"  #: does not decode or validate (``ProtocolError``)
    STALE = "stale"  #: older than ``link.max_age_s``
    FUTURE = "future"  #: stamped more than ``link.max_future_s`` ahead of the site's clock
    REPLAYED = "replayed or out of order"  #: ``seq`` not rising within ``link.restart_after_s``


class SlowDown(enum.StrEnum):
    """Why the site slowed the arm below what the operator asked (``RobotState.slowed``;
    :mod:`robot_site.safety.motion_safety`)."""

    COLLISION = "collision"  #: a pair within its slow-down margin: the closing speed is limited
    SINGULARITY = "singularity"  #: moving toward a singularity: the Jacobian's condition number is high
    JOINT_LIMIT = "joint_limit"  #: a joint inside its limit margin moves toward the limit
    WORKSPACE = "workspace"  #: the desired TCP is held on the face of the workspace box


class ProtocolError(ValueError):
    """A payload that does not decode or validate as a message."""


# ---------------------------------------------------------------------------
# Field types: the wire rules of docs/protocol.md. A bounded float is finite (NaN and ±inf fail
# the bounds); ints are accepted where floats are expected, bools are not numbers.
# ---------------------------------------------------------------------------
def Real(lo: float, hi: float) -> Any:  # noqa: N802 (a type constructor)
    return Annotated[float, Meta(ge=lo, le=hi)]


Seq = Annotated[int, Meta(ge=0, le=2**63 - 1)]
TimeS = Real(0.0, 1e11)
Coordinate = Real(-MAX_POSITION_M, MAX_POSITION_M)
Vector3 = tuple[Coordinate, Coordinate, Coordinate]
_QC = Real(-1.0 - UNIT_QUATERNION_TOLERANCE, 1.0 + UNIT_QUATERNION_TOLERANCE)
Quaternion = tuple[_QC, _QC, _QC, _QC]
Joints = Annotated[tuple[Real(-1e6, 1e6), ...], Meta(max_length=MAX_JOINTS)]
Text = Annotated[str, Meta(max_length=MAX_TEXT)]
Count = Annotated[int, Meta(ge=0, le=2**63 - 1)]


def normalise_unit_quaternions(struct: msgspec.Struct, names: tuple[str, ...]) -> None:
    """Check that the fields ``names`` of ``struct`` (in its ``__post_init__``) hold unit
    quaternions within the tolerance, and renormalise them; raises ProtocolError."""
    for name in names:
        q = getattr(struct, name)
        norm = math.hypot(*q)
        if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
            raise ProtocolError(f"{name}: not a unit quaternion (norm {norm:.6f})")
        if abs(norm - 1.0) > 1e-12:  # already unit: kept as it is (renormalising is not idempotent)
            msgspec.structs.force_setattr(struct, name, tuple(float(c) / norm for c in q))


class Message(msgspec.Struct, frozen=True, kw_only=True, tag_field="type"):
    """Envelope shared by all messages: schema version, sequence number, stamp time (UNIX s)."""

    TYPE: ClassVar[str] = ""
    #: fields that hold a unit quaternion (w, x, y, z): checked and renormalised
    QUATERNIONS: ClassVar[tuple[str, ...]] = ()
    seq: Seq
    t: TimeS
    v: tuple[int, int] = SCHEMA_VERSION

    def __post_init__(self) -> None:
        if self.v[0] != SCHEMA_VERSION[0]:
            raise ProtocolError(f"unsupported schema major version {self.v[0]} (speak {SCHEMA_VERSION[0]})")
        normalise_unit_quaternions(self, self.QUATERNIONS)

    def encode(self) -> bytes:
        return encode(self)


class HandSample(Message, tag="hand"):
    """One hand estimate per camera frame, station → site, in the console (camera) frame.

    Console frame: OpenCV camera axes of the station's RGB-D camera (x right, y down,
    z forward), metres. ``orientation_wxyz`` rotates hand-frame vectors into it
    (paper §4.3). ``markers_m`` holds palm, thumb tip and index tip.
    """

    QUATERNIONS: ClassVar[tuple[str, ...]] = ("orientation_wxyz",)
    t_capture: TimeS
    frame: Seq
    tracking: bool
    position_m: Vector3
    orientation_wxyz: Quaternion
    grip_closed: bool
    aperture_m: Real(0.0, 1.0)
    markers_m: tuple[Vector3, Vector3, Vector3]


class RobotState(Message, tag="state"):
    """Robot-site telemetry, site → any (default 50 Hz), in the robot base frame."""

    QUATERNIONS: ClassVar[tuple[str, ...]] = ("ee_orientation_wxyz",)
    mode: Mode
    reason: Text
    q_rad: Joints
    dq_rad_s: Joints
    ee_position_m: Vector3
    ee_orientation_wxyz: Quaternion
    distance_m: Real(0.0, 1e3) | None
    amt_scale: Real(0.0, 1e3)
    gripper_closed: bool
    hand_age_s: Real(0.0, 1e9) | None
    overruns: Count
    rejected: Count
    hand_seq: Seq | None = None
    hand_latency_s: Real(0.0, 1e9) | None = None
    violations: Count | None = None
    #: the distance (m; negative: in contact) of the collision model's pair nearest its stop margin,
    #: and that pair ("link_a–link_b"); None and "": collision checking off
    min_distance_m: Real(-1e3, 1e3) | None = None
    closest_pair: Text = ""
    #: why the arm is slowed this cycle (:class:`SlowDown` values), empty when it is not
    slowed: Annotated[tuple[SlowDown, ...], Meta(max_length=len(SlowDown))] = ()


class SceneState(Message, tag="scene"):
    """What the operator's video would show, simulated world → simulated operator.

    Robot base frame, metres; yaw about the base z axis in radians.
    """

    QUATERNIONS: ClassVar[tuple[str, ...]] = ("ee_orientation_wxyz",)
    ee_position_m: Vector3
    ee_orientation_wxyz: Quaternion
    gripper_closed: bool
    grasped: bool
    block_position_m: Vector3
    block_yaw_rad: Real(-100.0, 100.0)
    block_size_m: tuple[Real(-10.0, 10.0), Real(-10.0, 10.0), Real(-10.0, 10.0)]
    target_position_m: Vector3
    target_yaw_rad: Real(-100.0, 100.0)
    #: how far apart the claws are (m); the operator watches them close and open
    gripper_opening_m: Real(0.0, 1.0) = 0.0


class EStop(Message, tag="estop"):
    """Emergency stop (``engage``) or release (``not engage``), any authorised → site."""

    engage: bool
    source: Text
    reason: Text = ""


class CameraFrame(Message, tag="camera"):
    """Metadata of one site camera frame, site → any: the Zenoh *attachment* of a put on
    ``hmi/<robot>/camera/<name>`` whose payload is the JPEG itself (no decoder has to parse a
    large msgpack binary). ``seq`` counts the frames of that camera, ``t`` is when it was sent."""

    t_capture: TimeS
    width_px: Annotated[int, Meta(ge=1, le=8192)]
    height_px: Annotated[int, Meta(ge=1, le=8192)]
    quality: Annotated[int, Meta(ge=1, le=100)]


MESSAGE_TYPES: dict[str, type[Message]] = {}
for _cls in (HandSample, RobotState, SceneState, EStop, CameraFrame):
    _cls.TYPE = _cls.__struct_config__.tag
    MESSAGE_TYPES[_cls.TYPE] = _cls


def to_dict(message: msgspec.Struct) -> dict[str, Any]:
    """A message's (or any wire struct's) fields as plain dicts and sequences, e.g. for JSON."""
    return msgspec.to_builtins(message)


def replace(message: Message, **changes: Any) -> Message:
    """A copy of ``message`` with ``changes`` (not validated until encoded)."""
    return msgspec.structs.replace(message, **changes)


# ---------------------------------------------------------------------------
# Codec
# ---------------------------------------------------------------------------
#: msgpack limits: no binary or extension types, short strings, arrays and maps.
_UNPACK_LIMITS = dict(
    raw=False, strict_map_key=True, max_str_len=4 * MAX_TEXT, max_bin_len=0, max_ext_len=0,
    max_array_len=4 * MAX_JOINTS, max_map_len=64,
)
_PATH = re.compile(r"^(?P<what>.*?)(?: - at `\$(?P<path>[^`]*)`)?$", re.S)
_STEP = re.compile(r"\.(\w+)|\[(\d+)\]")


def numpy_to_builtin(obj: Any) -> Any:
    """msgspec encoder hook: numpy arrays and scalars go on the wire as arrays and numbers."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=numpy_to_builtin)
#: our own payloads hold no unknown keys, bin or ext: the typed decoder alone checks them
_OWN_DECODERS = {cls: msgspec.msgpack.Decoder(cls) for cls in MESSAGE_TYPES.values()}


def explain(what: str, body: Any, exc: msgspec.ValidationError) -> ProtocolError:
    """msgspec's ``exc`` about ``body`` as a ProtocolError naming the field of ``what``
    (``hand.position_m[2]: not finite (nan)``)."""
    m = _PATH.match(str(exc))
    message, path = m["what"], m["path"] or ""
    value: Any = body
    for key, index in _STEP.findall(path):
        try:
            value = value[key] if key else value[int(index)]
        except (KeyError, IndexError, TypeError):
            value = None
            break
    if isinstance(value, float) and not math.isfinite(value):
        message = f"not finite ({value})"
    return ProtocolError(f"{what}{path}: {message}")


def _unpack(payload: bytes | bytearray | memoryview) -> Any:
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"payload of {len(payload)} B exceeds {MAX_PAYLOAD_BYTES} B")
    try:
        return msgpack.unpackb(payload, **_UNPACK_LIMITS)
    except Exception as exc:  # msgpack raises many types (ExtraData, ValueError, ...)
        raise ProtocolError(f"not a msgpack message: {type(exc).__name__}: {exc}") from None


def decode(payload: bytes | bytearray | memoryview, expect: type[Message] | None = None) -> Message:
    """Unpack and validate one message; raise ProtocolError for anything else.

    ``expect`` restricts the accepted type (a hand sample on the state key is refused).
    """
    body = _unpack(payload)
    if not isinstance(body, dict):
        raise ProtocolError(f"expected a msgpack map, got {type(body).__name__}")
    version = body.get("v")
    if (
        type(version) is not list
        or len(version) != 2
        or not all(type(x) is int for x in version)
    ):
        raise ProtocolError(f"bad schema version {version!r}; expected [major, minor]")
    if version[0] != SCHEMA_VERSION[0]:
        raise ProtocolError(f"unsupported schema major version {version[0]} (speak {SCHEMA_VERSION[0]})")
    kind = body.get("type")
    cls = MESSAGE_TYPES.get(kind) if type(kind) is str else None
    if cls is None:
        raise ProtocolError(f"unknown message type {kind!r}")
    if expect is not None and cls is not expect:
        raise ProtocolError(f"expected a {expect.TYPE} message, got {cls.TYPE}")
    try:
        return msgspec.convert(body, cls)
    except msgspec.ValidationError as exc:
        raise explain(cls.TYPE, body, exc) from None


def pack(struct: msgspec.Struct, what: str, max_bytes: int) -> bytes:
    """msgpack of a wire struct (numpy values as arrays and numbers), at most ``max_bytes``; not
    validated yet. Raises ProtocolError."""
    try:
        payload = _ENCODER.encode(struct)
    except (TypeError, ValueError, OverflowError, NotImplementedError) as exc:
        raise ProtocolError(f"{what}: cannot encode: {exc}") from None
    if len(payload) > max_bytes:
        raise ProtocolError(f"encoded {what} is {len(payload)} B > {max_bytes} B")
    return payload


def encode(message: Message) -> bytes:
    """Pack ``message`` and validate what was written; raises ProtocolError for an invalid one.

    Fields may hold numpy arrays and scalars; they go on the wire as msgpack arrays and numbers.
    """
    cls = type(message)
    payload = pack(message, cls.TYPE, MAX_PAYLOAD_BYTES)
    try:
        _OWN_DECODERS[cls].decode(payload)
    except msgspec.ValidationError as exc:
        raise explain(cls.TYPE, msgpack.unpackb(payload), exc) from None
    return payload

