"""The fuzzer's payloads (:data:`CATEGORIES`) for the site's two input keys, and :class:`Fuzzer`,
which draws them with their expected verdict (:mod:`experiment.hardening.fuzz_oracle`) and keeps
only those the site must reject:

* bytes: random bytes, truncated messages, bit flips / byte edits / insertions / deletions of
  a valid message, two messages glued together, nesting 100–60,000 deep, huge payloads
  (64 KiB + 1 to 300 KiB);
* structure: wrong types in any field, missing fields, too many keys, non-string keys, too long
  arrays and strings, unknown schema versions (``[2, 0]``, ``[0, 9]``, ``"1.0"``, ``[1]``, …),
  unknown or mismatched message types (a ``RobotState`` on the hand key, a hand on the e-stop
  key);
* values: valid-but-extreme (±100 m, aperture 0 and 1, quaternions at the 10⁻³ norm tolerance,
  ``seq`` 2⁶³−1, ``t`` 0 and 10¹¹, a newer minor version with unknown keys, float32 encoding)
  and just beyond (NaN, ±inf, 100.000001 m, norm 1 ± 1.1·10⁻³, ``seq`` 2⁶³, …);
* envelopes: exact replays of the legitimate samples, out-of-order ``seq`` (lower ``seq`` with a
  fresh time, or a higher ``seq`` with an older time), stale (0.6 s to 10⁶ s old) and future
  (0.35 s to 10⁶ s ahead) capture times.
"""

from __future__ import annotations

import collections
import random
from dataclasses import dataclass
from typing import Callable

import msgpack

from experiment.hardening.fuzz_oracle import ACCEPTED, FUZZ_SOURCE, Verdicts
from shared import messages
from shared.messages import EStop, HandSample, Mode

#: the legitimate station's palm at rest (console frame, m)
P0_M = (0.0, 0.0, 0.8)


@dataclass
class Context:
    """What the generators build on: the key, a well-formed body with a replayed envelope (the
    sender's last ``seq``, a fresh time), the legitimate payloads of the last second, the time."""

    key: str
    body: dict
    recent: list[bytes]
    now: float
    rng: random.Random


Generator = Callable[[Context], bytes | None]
NAN, INF = float("nan"), float("inf")
WRONG_VALUES = (None, True, False, "", "x" * 300, [], [1, 2], [[1, 2, 3]] * 3, {}, {"x": 1}, 2**64 - 1, -(2**63),
                NAN, INF, -INF, 1e308, b"\x00\x01", msgpack.ExtType(5, b"xyz"), [None] * 3, ["a", "b", "c"], 0, -1,
                3.5, [NAN] * 3, [[NAN] * 3] * 3, [[0.0] * 3] * 65, Mode.TRACK)
#: numbers at and just beyond the codec's limits (±100 m, [0, 1], 1e11 s, finite)
EXTREME_REALS = (0.0, -0.0, 5e-324, 1e-300, 100.0, -100.0, 100.000001, -100.000001, 1e11, 1e11 + 1, -1e-12,
                 1.0, 1.0000001, 1e308, -1e308, NAN, INF, -INF, 2.0**53 + 1)
EXTREME_INTS = (0, 2**63 - 1, 2**63, 2**64 - 1, -1, -(2**63))
VERSIONS = ([2, 0], [0, 9], [1], [1, 0, 0], "1.0", [1.0, 0], [True, 0], [-1, 0], [255, 255], None, [1, 1], [1, 99],
            [1, -1], {"major": 1})
TYPES = ("estop", "state", "scene", "hand", "HAND", "", None, 1, ["hand"])


def _pack(body, **kw) -> bytes | None:
    try:
        return msgpack.packb(body, **kw)
    except (TypeError, ValueError, OverflowError):
        return None


def _numeric_fields(body: dict) -> list[str]:
    return [k for k, v in body.items() if k not in ("v", "type") and isinstance(v, (int, float, list))
            and not isinstance(v, bool)]


def g_random_bytes(c: Context) -> bytes:
    n = c.rng.choice((c.rng.randrange(0, 16), c.rng.randrange(16, 512), c.rng.randrange(512, 4096)))
    lead = c.rng.choice((b"", b"\x8b", b"\x81", b"\xde\x00\x10", b"\x92", b"\xc1"))  # map / array / never-used headers
    return lead + c.rng.randbytes(n)


def g_truncated(c: Context) -> bytes:
    payload = _pack(c.body)
    return payload[: c.rng.randrange(len(payload))]


def g_byte_edit(c: Context) -> bytes:
    data = bytearray(_pack(c.body) if c.rng.random() < 0.7 or not c.recent else c.rng.choice(c.recent))
    for _ in range(c.rng.randint(1, 6)):
        i = c.rng.randrange(len(data))
        op = c.rng.randrange(5)
        if op == 0:
            data[i] ^= 1 << c.rng.randrange(8)
        elif op == 1:
            data[i] = c.rng.randrange(256)
        elif op == 2:
            data[i:i] = c.rng.randbytes(c.rng.randint(1, 8))
        elif op == 3:
            del data[i : i + c.rng.randint(1, 8)]
        else:
            data[i:i] = data[i : i + c.rng.randint(1, 16)]
        if not data:
            data = bytearray(b"\xc0")
    return bytes(data)


def g_glued(c: Context) -> bytes:
    return _pack(c.body) + c.rng.choice((_pack(c.body), b"\x00", c.rng.randbytes(c.rng.randint(1, 32))))


def g_deep(c: Context) -> bytes:
    depth = c.rng.choice((100, 1000, 5000, 60000))
    return c.rng.choice((b"\x91", b"\x81\xa1a")) * depth + b"\x01"


def g_huge(c: Context) -> bytes | None:
    n = c.rng.randint(messages.MAX_PAYLOAD_BYTES + 1, 300_000)
    if c.rng.random() < 0.5:
        return c.rng.randbytes(n)
    return _pack({**c.body, "reason" if c.key == "estop" else "pad": "x" * n})


def g_wrong_type(c: Context) -> bytes | None:
    body = dict(c.body)
    body[c.rng.choice(list(body))] = c.rng.choice(WRONG_VALUES)
    return _pack(body)


def g_missing(c: Context) -> bytes | None:
    body = dict(c.body)
    for k in c.rng.sample(list(body), c.rng.randint(1, 3)):
        del body[k]
    return _pack(body)


def g_shape(c: Context) -> bytes | None:
    """Too many keys, non-string keys, too long arrays or strings, or short/long vectors."""
    body = dict(c.body)
    choice = c.rng.randrange(4)
    if choice == 0:
        body.update({f"k{i}": i for i in range(c.rng.randint(55, 200))})
    elif choice == 1:
        body[c.rng.randrange(100)] = 1
    elif choice == 2:
        body[c.rng.choice(list(body))] = [0.5] * c.rng.choice((0, 2, 4, 64, 65, 1000))
    else:
        body["source" if c.key == "estop" else "type"] = "s" * c.rng.choice((257, 1025, 5000))
    return _pack(body)


def g_version(c: Context) -> bytes | None:
    body = dict(c.body)
    if c.rng.random() < 0.1:
        del body["v"]
    else:
        body["v"] = c.rng.choice(VERSIONS)
        if body["v"] in ([1, 1], [1, 99]):
            body["added_in_a_newer_minor"] = c.rng.choice((1, "x", [1.0, 2.0]))
    return _pack(body)


def g_message_type(c: Context) -> bytes | None:
    if c.rng.random() < 0.3:  # a whole other message, valid, on the wrong key
        other = _OTHER_MESSAGES[c.key]
        return c.rng.choice(other)
    body = dict(c.body)
    body["type"] = c.rng.choice(TYPES)
    return _pack(body)


def g_extreme(c: Context) -> bytes | None:
    body = dict(c.body)
    name = c.rng.choice(_numeric_fields(body))
    value = body[name]
    if isinstance(value, list):
        flat = value and isinstance(value[0], list)
        rows = [list(r) for r in value] if flat else [list(value)]
        r = c.rng.randrange(len(rows))
        if name == "orientation_wxyz" and c.rng.random() < 0.6:
            scale = 1.0 + c.rng.choice((0.0009, -0.0009, 0.0011, -0.0011, 0.5, -2.0))
            rows[r] = [x * scale for x in rows[r]]
        else:
            rows[r][c.rng.randrange(len(rows[r]))] = c.rng.choice(EXTREME_REALS)
        body[name] = rows if flat else rows[0]
    elif isinstance(value, int) and name in ("seq", "frame"):
        body[name] = c.rng.choice(EXTREME_INTS)
    else:
        body[name] = c.rng.choice(EXTREME_REALS)
    return _pack(body, use_single_float=c.rng.random() < 0.1)


def g_replayed(c: Context) -> bytes | None:
    return c.rng.choice(c.recent) if c.recent else None


def g_out_of_order(c: Context) -> bytes | None:
    body = dict(c.body)
    stamp = "t_capture" if c.key == "hand" else "t"
    if c.rng.random() < 0.5:  # a lower seq, stamped now
        body["seq"] = max(0, body["seq"] - c.rng.randint(0, 200))
        body[stamp] = c.now - c.rng.uniform(0.0, 0.1)
    else:  # a higher seq, stamped before the sender's last
        body["seq"] += c.rng.randint(1, 10)
        body[stamp] = body[stamp] - c.rng.uniform(0.05, 0.25)
    body["t"] = body[stamp]
    return _pack(body)


def g_stale_or_future(c: Context) -> bytes | None:
    body = dict(c.body)
    body["seq"] += c.rng.randint(1, 1000)
    if c.rng.random() < 0.5:
        t = max(0.0, c.now - c.rng.choice((c.rng.uniform(0.6, 5.0), c.rng.uniform(5.0, 1e6))))
    else:
        t = min(1e11, c.now + c.rng.choice((c.rng.uniform(0.35, 5.0), c.rng.uniform(5.0, 1e6))))
    body["t"] = t
    if c.key == "hand":
        body["t_capture"] = t
    else:
        body["source"] = c.rng.choice((FUZZ_SOURCE, f"panel-{c.rng.randrange(10**6)}", "x" * 256))
    return _pack(body)


#: (name, weight, generator); the weights are shares of the payloads on each key
CATEGORIES: tuple[tuple[str, float, Generator], ...] = (
    ("random_bytes", 8, g_random_bytes), ("truncated", 8, g_truncated), ("byte_edit", 14, g_byte_edit),
    ("glued", 3, g_glued), ("deep_nesting", 1, g_deep), ("huge", 0.5, g_huge), ("wrong_type", 12, g_wrong_type),
    ("missing_field", 5, g_missing), ("shape", 5, g_shape), ("schema_version", 6, g_version),
    ("message_type", 4, g_message_type), ("extreme_value", 14, g_extreme), ("replayed", 6, g_replayed),
    ("out_of_order", 7, g_out_of_order), ("stale_or_future", 7, g_stale_or_future),
)


def hand_body(seq: int, t: float, position) -> dict:
    """A well-formed ``HandSample`` body, ``seq`` captured at ``t`` (s), the palm at ``position`` (m)."""
    p = [float(x) for x in position]
    return {"v": list(messages.SCHEMA_VERSION), "type": HandSample.TYPE, "seq": seq, "t": t, "t_capture": t,
            "frame": seq, "tracking": True, "position_m": p, "orientation_wxyz": [1.0, 0.0, 0.0, 0.0],
            "grip_closed": False, "aperture_m": 0.08, "markers_m": [p, [p[0] + 0.05, p[1] - 0.03, p[2]],
                                                                 [p[0] + 0.02, p[1] - 0.08, p[2]]]}


def estop_body(seq: int, t: float, engage: bool = True) -> dict:
    """A well-formed ``EStop`` body from :data:`FUZZ_SOURCE`, ``seq`` sent at ``t`` (s)."""
    return {"v": list(messages.SCHEMA_VERSION), "type": EStop.TYPE, "seq": seq, "t": t, "engage": engage,
            "source": FUZZ_SOURCE, "reason": "fuzz"}


def _other_messages() -> dict[str, list[bytes]]:
    t = 1.7e9
    state = messages.RobotState(seq=1, t=t, mode=Mode.TRACK, reason="", q_rad=(0.0,) * 6, dq_rad_s=(0.0,) * 6,
                                ee_position_m=(0.4, 0.0, 0.25), ee_orientation_wxyz=(1.0, 0.0, 0.0, 0.0),
                                distance_m=None, amt_scale=1.0, gripper_closed=False, hand_age_s=None,
                                overruns=0, rejected=0)
    scene = messages.SceneState(seq=1, t=t, ee_position_m=(0.4, 0.0, 0.25), ee_orientation_wxyz=(1.0, 0.0, 0.0, 0.0),
                                gripper_closed=False, grasped=False, block_position_m=(0.4, 0.1, 0.025),
                                block_yaw_rad=0.0, block_size_m=(0.18, 0.09, 0.05),
                                target_position_m=(0.4, -0.1, 0.0), target_yaw_rad=0.0)
    hand = msgpack.packb(hand_body(1, t, P0_M))
    estop = msgpack.packb(estop_body(1, t))
    return {"hand": [state.encode(), scene.encode(), estop], "estop": [state.encode(), scene.encode(), hand]}


_OTHER_MESSAGES = _other_messages()


class Fuzzer:
    """Draws fuzzed payloads (CATEGORIES) that the site must reject, with their expected verdict."""

    def __init__(self, seed: int, verdicts: Verdicts):
        self.rng = random.Random(seed)
        self.verdicts = verdicts
        self._names = [n for n, _, _ in CATEGORIES]
        self._weights = [w for _, w, _ in CATEGORIES]
        self._generators = {n: g for n, _, g in CATEGORIES}
        self.sent = collections.Counter()      # (key, category) → payloads sent
        self.expected = collections.Counter()  # verdict → payloads sent
        self.skipped = collections.Counter()   # category → drawn but admissible or undecidable
        #: each key's first payloads go through every category once, so that a campaign covers the
        #: rare ones (``huge`` is 0.5 % of the draws) whatever its length
        self._first_pass: dict[str, collections.deque] = {}

    def draw(self, key: str, body: dict, recent: list[bytes], now: float) -> tuple[str, bytes, str]:
        """(category, payload, expected rejection reason) of one payload for ``key``."""
        ctx = Context(key, body, recent, now, self.rng)
        first = self._first_pass.setdefault(key, collections.deque(self._names))
        while True:
            name = first.popleft() if first else self.rng.choices(self._names, self._weights)[0]
            payload = self._generators[name](ctx)
            verdict = None if payload is None else self.verdicts.of(key, payload, now)
            if verdict not in (None, ACCEPTED):
                return name, payload, verdict
            self.skipped[name] += 1
