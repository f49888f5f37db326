"""What a recorded Zenoh sample becomes in an MCAP file, and back (docs/protocol.md, "Logs").

One MCAP channel per Zenoh key, message encoding ``json``, schema encoding ``jsonschema``:

* a wire message (``hand``, ``state``, ``scene``, ``estop``: msgpack) is decoded and validated by
  :func:`shared.messages.decode` and written as its JSON object, envelope included; its schema
  (``hmi.<type>``) is msgspec's JSON Schema of the message struct, so it cannot drift from the codec;
* a camera frame (``hmi/<robot>/camera/<name>``: plain JPEG bytes) is a ``foxglove.CompressedImage``
  (``timestamp``, ``frame_id``, ``data`` in base64, ``format``), which Foxglove shows as an image;
  the sample's Zenoh attachment, if any, is kept base64-encoded in ``attachment`` so a replay
  sends the frame as it came;
* a liveliness token (``hmi/<robot>/alive/<role>``) appearing or going is an ``hmi.liveliness``
  object ``{"alive": bool}``.

:func:`to_wire` is the inverse used by ``hmi-replay``: it rebuilds the exact payload (and for a
message, re-validates it through the codec) and raises :class:`RecordingError` for anything else.
"""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass

import msgpack
import msgspec

from shared import messages

CAMERA_SCHEMA = "foxglove.CompressedImage"
LIVELINESS_SCHEMA = "hmi.liveliness"


class RecordingError(ValueError):
    """A recording (or one record in it) that is not what ``hmi-record`` writes; the message says why."""


def message_schema(cls: type[messages.Message]) -> dict:
    """JSON Schema of a wire message's JSON object (envelope and every field, with their ranges),
    as msgspec derives it from the message struct."""
    schema = msgspec.json.schema(cls)
    defs = schema.pop("$defs")
    body = defs.pop(schema.pop("$ref").rsplit("/", 1)[1])
    return {**body, "title": f"hmi.{cls.TYPE}", **({"$defs": defs} if defs else {})}


#: foxglove.CompressedImage (https://docs.foxglove.dev/docs/visualization/message-schemas/compressed-image),
#: JSON encoding: bytes as base64; ``attachment`` is this project's addition (the Zenoh attachment).
COMPRESSED_IMAGE = {
    "title": CAMERA_SCHEMA, "description": "A compressed image", "type": "object",
    "properties": {
        "timestamp": {"type": "object", "title": "time", "properties": {
            "sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999}}},
        "frame_id": {"type": "string"},
        "data": {"type": "string", "contentEncoding": "base64"},
        "format": {"type": "string"},
        "attachment": {"type": "string", "contentEncoding": "base64",
                       "description": "the Zenoh attachment of the sample (hmi-teleop), if any"},
    },
}

LIVELINESS = {"title": LIVELINESS_SCHEMA, "description": "a liveliness token appeared (true) or went (false)",
              "type": "object", "properties": {"alive": {"type": "boolean"}}, "required": ["alive"]}


@dataclass(frozen=True)
class Channel:
    """Kind of a Zenoh key in a recording: ``message`` (msgpack), ``camera`` (JPEG) or ``liveliness``."""

    kind: str
    schema_name: str
    schema: dict


def channel_for(key: str, payload: bytes | None = None) -> Channel | None:
    """The channel of Zenoh ``key`` (``hmi/<robot>/...``), or None for a key that is not recorded."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != "hmi":
        return None
    if parts[2] == "alive":
        return Channel("liveliness", LIVELINESS_SCHEMA, LIVELINESS)
    if parts[2] == "camera" and len(parts) == 4:
        return Channel("camera", CAMERA_SCHEMA, COMPRESSED_IMAGE)
    cls = messages.MESSAGE_TYPES.get(parts[2]) if len(parts) == 3 else None
    return None if cls is None else Channel("message", f"hmi.{cls.TYPE}", message_schema(cls))


def _stamp(t_s: float) -> dict:
    sec = int(t_s)
    nsec = min(int(round((t_s - sec) * 1e9)), 999_999_999)
    return {"sec": sec, "nsec": nsec}


def message_record(payload: bytes) -> tuple[dict, float]:
    """JSON object of a msgpack wire message and its sender stamp ``t`` (UNIX s); raises ProtocolError."""
    msg = messages.decode(payload)
    return messages.to_dict(msg), msg.t


def camera_record(key: str, jpeg: bytes, attachment: bytes | None, t_s: float) -> dict:
    """The ``foxglove.CompressedImage`` of a camera sample received at ``t_s`` (UNIX s)."""
    record = {"timestamp": _stamp(t_s), "frame_id": key.rsplit("/", 1)[1],
              "data": base64.b64encode(jpeg).decode("ascii"), "format": "jpeg"}
    if attachment:
        record["attachment"] = base64.b64encode(attachment).decode("ascii")
    return record


@dataclass(frozen=True)
class WireSample:
    """What ``hmi-replay`` sends for one record: a put (payload, attachment) or a token change."""

    key: str
    kind: str
    payload: bytes = b""
    attachment: bytes | None = None
    alive: bool = False
    message: messages.Message | None = None


def to_wire(key: str, schema_name: str, data: bytes) -> WireSample:
    """Rebuild the Zenoh sample of one MCAP record (inverse of the ``*_record`` functions)."""
    channel = channel_for(key)
    if channel is None or channel.schema_name != schema_name:
        raise RecordingError(f"channel {key!r} with schema {schema_name!r} is not one hmi-record writes")
    try:
        obj = json.loads(data)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise RecordingError(f"{key}: record is not JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise RecordingError(f"{key}: record is not a JSON object")
    if channel.kind == "liveliness":
        if not isinstance(obj.get("alive"), bool):
            raise RecordingError(f"{key}: liveliness record without a boolean 'alive'")
        return WireSample(key, "liveliness", alive=obj["alive"])
    if channel.kind == "camera":
        try:
            jpeg = base64.b64decode(obj["data"], validate=True)
            attachment = base64.b64decode(obj["attachment"], validate=True) if "attachment" in obj else None
        except (KeyError, TypeError, ValueError) as exc:
            raise RecordingError(f"{key}: bad camera record ({exc})") from None
        return WireSample(key, "camera", jpeg, attachment)
    cls = messages.MESSAGE_TYPES[schema_name.removeprefix("hmi.")]
    try:  # back to msgpack, and through the codec's own validation as if it came off the wire
        message = messages.decode(msgpack.packb(obj), expect=cls)
    except (TypeError, ValueError) as exc:  # ProtocolError is a ValueError; msgpack: unpackable values
        raise RecordingError(f"{key}: invalid {cls.TYPE} message: {exc}") from None
    return WireSample(key, "message", message.encode(), message=message)
