"""Wire messages and their msgpack codec (DESIGN.md §2).

Every message is a msgpack map with an envelope and a body:

=========  ==============================================================
``v``      schema version ``[major, minor]``; a different major is refused,
           a newer minor is accepted (unknown keys are ignored)
``type``   ``"hand"``, ``"state"``, ``"scene"``, ``"estop"`` or ``"camera"``
``seq``    sender's sequence number, integer in ``[0, 2**63)``
``t``      sender's wall-clock time when the message was stamped, UNIX s
=========  ==============================================================

The body fields of each message type are the dataclass fields below; their
wire names, types, units and ranges are listed in ``docs/protocol.md``.

:func:`decode` validates everything (types, finite numbers, unit quaternions,
ranges, sizes) and raises :class:`ProtocolError` -- and nothing else -- for any
payload that is not a valid message. A receiver drops and counts such payloads.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar

import msgpack
import numpy as np

SCHEMA_VERSION: tuple[int, int] = (1, 0)
MAX_PAYLOAD_BYTES = 64 * 1024
MAX_POSITION_M = 100.0
MAX_JOINTS = 16
MAX_TEXT = 256
UNIT_QUATERNION_TOLERANCE = 1e-3
MODES = ("TRACK", "HOLD", "ESTOP", "FAULT")


class ProtocolError(ValueError):
    """A payload that does not decode or validate as a message."""


# ---------------------------------------------------------------------------
# Field validators: each takes the wire value and returns the Python value, or
# raises ProtocolError. The same validators check values before encoding.
# ---------------------------------------------------------------------------
Validator = Callable[[str, Any], Any]
_NUMBER_TYPES = frozenset((float, int))
_SEQUENCE_TYPES = frozenset((list, tuple))


def _real(name: str, value: Any, lo: float = -math.inf, hi: float = math.inf) -> float:
    if type(value) not in _NUMBER_TYPES and (isinstance(value, bool) or not isinstance(value, numbers.Real)):
        raise ProtocolError(f"{name}: expected a number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value):
        raise ProtocolError(f"{name}: not finite ({value})")
    if not lo <= value <= hi:
        raise ProtocolError(f"{name}: {value} outside [{lo}, {hi}]")
    return value


def real(lo: float = -math.inf, hi: float = math.inf) -> Validator:
    return lambda name, value: _real(name, value, lo, hi)


def integer(lo: int, hi: int) -> Validator:
    def check(name: str, value: Any) -> int:
        if type(value) is not int and (isinstance(value, bool) or not isinstance(value, numbers.Integral)):
            raise ProtocolError(f"{name}: expected an integer, got {type(value).__name__}")
        if not lo <= value <= hi:
            raise ProtocolError(f"{name}: {value} outside [{lo}, {hi}]")
        return int(value)

    return check


def boolean(name: str, value: Any) -> bool:
    if not isinstance(value, (bool, np.bool_)):
        raise ProtocolError(f"{name}: expected a boolean, got {type(value).__name__}")
    return bool(value)


def text(name: str, value: Any) -> str:
    if not isinstance(value, str):
        raise ProtocolError(f"{name}: expected a string, got {type(value).__name__}")
    if len(value) > MAX_TEXT:
        raise ProtocolError(f"{name}: longer than {MAX_TEXT} characters")
    return value


def one_of(*choices: str) -> Validator:
    def check(name: str, value: Any) -> str:
        if value not in choices:
            raise ProtocolError(f"{name}: expected one of {choices}, got {value!r}")
        return value

    return check


def _sequence(name: str, value: Any, min_len: int, max_len: int) -> list | tuple:
    if type(value) not in _SEQUENCE_TYPES and hasattr(value, "tolist"):  # numpy, when encoding
        value = value.tolist()
    if not isinstance(value, (list, tuple)):
        raise ProtocolError(f"{name}: expected an array, got {type(value).__name__}")
    if not min_len <= len(value) <= max_len:
        want = str(min_len) if min_len == max_len else f"{min_len}..{max_len}"
        raise ProtocolError(f"{name}: expected {want} elements, got {len(value)}")
    return value


def _reals(name: str, items: list, bound: float) -> tuple[float, ...]:
    """Finite numbers within ±bound. Fast path for well-formed input; the slow path names the culprit."""
    if (
        set(map(type, items)) <= _NUMBER_TYPES
        and math.isfinite(math.fsum(items))
        and (not items or -bound <= min(items) and max(items) <= bound)
    ):
        return tuple(map(float, items))
    return tuple(_real(f"{name}[{i}]", x, -bound, bound) for i, x in enumerate(items))


def vector(n: int, bound: float = MAX_POSITION_M) -> Validator:
    return lambda name, value: _reals(name, _sequence(name, value, n, n), bound)


def reals(max_len: int = MAX_JOINTS, bound: float = 1e6) -> Validator:
    return lambda name, value: _reals(name, _sequence(name, value, 0, max_len), bound)


def points(n: int, bound: float = MAX_POSITION_M) -> Validator:
    """``n`` points of 3 coordinates each, checked as one flat array."""

    def check(name: str, value: Any) -> tuple[tuple[float, float, float], ...]:
        items = [_sequence(f"{name}[{i}]", p, 3, 3) for i, p in enumerate(_sequence(name, value, n, n))]
        flat = _reals(name, [x for p in items for x in p], bound)
        return tuple(flat[i : i + 3] for i in range(0, 3 * n, 3))  # type: ignore[misc]

    return check


def quaternion(name: str, value: Any) -> tuple[float, float, float, float]:
    """Unit quaternion ``(w, x, y, z)``; renormalised after the unit check."""
    q = vector(4, 1.0 + UNIT_QUATERNION_TOLERANCE)(name, value)
    norm = math.hypot(*q)
    if abs(norm - 1.0) > UNIT_QUATERNION_TOLERANCE:
        raise ProtocolError(f"{name}: not a unit quaternion (norm {norm:.6f})")
    if abs(norm - 1.0) <= 1e-12:  # already unit: keep it (renormalising is not idempotent in floats)
        return q  # type: ignore[return-value]
    return tuple(c / norm for c in q)  # type: ignore[return-value]


def optional(inner: Validator) -> Validator:
    def check(name: str, value: Any) -> Any:
        return None if value is None else inner(name, value)

    return check


def wire(validator: Validator, default: Any = dataclasses.MISSING) -> Any:
    """A dataclass field carrying its wire validator in the metadata."""
    if default is dataclasses.MISSING:
        return field(metadata={"validate": validator})
    return field(default=default, metadata={"validate": validator})


# ---------------------------------------------------------------------------
# Messages
# ---------------------------------------------------------------------------
_SEQ = integer(0, 2**63 - 1)
_TIME = real(0.0, 1e11)


@dataclass(frozen=True)
class Message:
    """Envelope shared by all messages: sequence number and stamp time (UNIX s)."""

    TYPE: ClassVar[str] = ""
    seq: int = wire(_SEQ)
    t: float = wire(_TIME)

    def encode(self) -> bytes:
        return encode(self)


@dataclass(frozen=True)
class HandSample(Message):
    """One hand estimate per camera frame, station → site, in the console (camera) frame.

    Console frame: OpenCV camera axes of the station's RGB-D camera (x right, y down,
    z forward), metres. ``orientation_wxyz`` rotates hand-frame vectors into it
    (paper §4.3). ``markers_m`` holds palm, thumb tip and index tip.
    """

    TYPE: ClassVar[str] = "hand"
    t_capture: float = wire(_TIME)
    frame: int = wire(integer(0, 2**63 - 1))
    tracking: bool = wire(boolean)
    position_m: tuple[float, float, float] = wire(vector(3))
    orientation_wxyz: tuple[float, float, float, float] = wire(quaternion)
    grip_closed: bool = wire(boolean)
    aperture_m: float = wire(real(0.0, 1.0))
    markers_m: tuple[tuple[float, float, float], ...] = wire(points(3))


@dataclass(frozen=True)
class RobotState(Message):
    """Robot-site telemetry, site → any (default 50 Hz), in the robot base frame."""

    TYPE: ClassVar[str] = "state"
    mode: str = wire(one_of(*MODES))
    reason: str = wire(text)
    q_rad: tuple[float, ...] = wire(reals())
    dq_rad_s: tuple[float, ...] = wire(reals())
    ee_position_m: tuple[float, float, float] = wire(vector(3))
    ee_orientation_wxyz: tuple[float, float, float, float] = wire(quaternion)
    distance_m: float | None = wire(optional(real(0.0, 1e3)))
    amt_scale: float = wire(real(0.0, 1e3))
    gripper_closed: bool = wire(boolean)
    hand_age_s: float | None = wire(optional(real(0.0, 1e9)))
    overruns: int = wire(integer(0, 2**63 - 1))
    rejected: int = wire(integer(0, 2**63 - 1))
    hand_seq: int | None = wire(optional(_SEQ), None)
    hand_latency_s: float | None = wire(optional(real(0.0, 1e9)), None)
    violations: int | None = wire(optional(integer(0, 2**63 - 1)), None)


@dataclass(frozen=True)
class SceneState(Message):
    """What the operator's video would show, simulated world → simulated operator.

    Robot base frame, metres; yaw about the base z axis in radians.
    """

    TYPE: ClassVar[str] = "scene"
    ee_position_m: tuple[float, float, float] = wire(vector(3))
    ee_orientation_wxyz: tuple[float, float, float, float] = wire(quaternion)
    gripper_closed: bool = wire(boolean)
    grasped: bool = wire(boolean)
    block_position_m: tuple[float, float, float] = wire(vector(3))
    block_yaw_rad: float = wire(real(-100.0, 100.0))
    block_size_m: tuple[float, float, float] = wire(vector(3, 10.0))
    target_position_m: tuple[float, float, float] = wire(vector(3))
    target_yaw_rad: float = wire(real(-100.0, 100.0))


@dataclass(frozen=True)
class EStop(Message):
    """Emergency stop (``engage``) or release (``not engage``), any authorised → site."""

    TYPE: ClassVar[str] = "estop"
    engage: bool = wire(boolean)
    source: str = wire(text)
    reason: str = wire(text, "")


@dataclass(frozen=True)
class CameraFrame(Message):
    """Metadata of one site camera frame, site → any: the Zenoh *attachment* of a put on
    ``hmi/<robot>/camera/<name>`` whose payload is the JPEG itself (no decoder has to parse a
    large msgpack binary). ``seq`` counts the frames of that camera, ``t`` is when it was sent."""

    TYPE: ClassVar[str] = "camera"
    t_capture: float = wire(_TIME)
    width_px: int = wire(integer(1, 8192))
    height_px: int = wire(integer(1, 8192))
    quality: int = wire(integer(1, 100))


MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls for cls in (HandSample, RobotState, SceneState, EStop, CameraFrame)
}


# ---------------------------------------------------------------------------
# Codec
# ---------------------------------------------------------------------------
_NO_DEFAULT = dataclasses.MISSING
_FIELDS: dict[type, tuple[tuple[str, Validator, Any], ...]] = {
    cls: tuple((f.name, f.metadata["validate"], f.default) for f in dataclasses.fields(cls))
    for cls in MESSAGE_TYPES.values()
}


def _validated_fields(cls: type[Message], values: dict[str, Any], prefix: str) -> dict[str, Any]:
    out = {}
    for name, check, default in _FIELDS[cls]:
        if name in values:
            out[name] = check(prefix + name, values[name])
        elif default is not _NO_DEFAULT:
            out[name] = default
        else:
            raise ProtocolError(f"{prefix}missing field '{name}'")
    return out


def validate(message: Message) -> Message:
    """Return ``message`` with every field checked (and normalised), or raise ProtocolError."""
    cls = type(message)
    return cls(**_validated_fields(cls, message.__dict__, f"{cls.TYPE}."))


def encode(message: Message) -> bytes:
    """Validate and pack ``message``; raises ProtocolError for an invalid one.

    Fields may hold numpy arrays and scalars; they go on the wire as msgpack arrays and numbers.
    """
    cls = type(message)
    body = _validated_fields(cls, message.__dict__, f"{cls.TYPE}.")
    body["v"] = SCHEMA_VERSION
    body["type"] = cls.TYPE
    payload = msgpack.packb(body)
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"encoded {cls.TYPE} is {len(payload)} B > {MAX_PAYLOAD_BYTES} B")
    return payload


#: msgpack limits: no binary or extension types, short strings, arrays and maps.
_UNPACK_LIMITS = dict(
    raw=False, strict_map_key=True, max_str_len=4 * MAX_TEXT, max_bin_len=0, max_ext_len=0,
    max_array_len=4 * MAX_JOINTS, max_map_len=64,
)


def decode(payload: bytes | bytearray | memoryview, expect: type[Message] | None = None) -> Message:
    """Unpack and validate one message; raise ProtocolError for anything else.

    ``expect`` restricts the accepted type (a hand sample on the state key is refused).
    """
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise ProtocolError(f"payload of {len(payload)} B exceeds {MAX_PAYLOAD_BYTES} B")
    try:
        body = msgpack.unpackb(payload, **_UNPACK_LIMITS)
    except Exception as exc:  # msgpack raises many types (ExtraData, ValueError, ...)
        raise ProtocolError(f"not a msgpack message: {type(exc).__name__}: {exc}") from None
    if not isinstance(body, dict):
        raise ProtocolError(f"expected a msgpack map, got {type(body).__name__}")
    version = body.get("v")
    if (
        not isinstance(version, list)
        or len(version) != 2
        or not all(isinstance(x, int) and not isinstance(x, bool) for x in version)
    ):
        raise ProtocolError(f"bad schema version {version!r}; expected [major, minor]")
    if version[0] != SCHEMA_VERSION[0]:
        raise ProtocolError(f"unsupported schema major version {version[0]} (speak {SCHEMA_VERSION[0]})")
    kind = body.get("type")
    cls = MESSAGE_TYPES.get(kind) if isinstance(kind, str) else None
    if cls is None:
        raise ProtocolError(f"unknown message type {kind!r}")
    if expect is not None and cls is not expect:
        raise ProtocolError(f"expected a {expect.TYPE} message, got {cls.TYPE}")
    return cls(**_validated_fields(cls, body, f"{cls.TYPE}."))
