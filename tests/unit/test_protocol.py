"""The wire protocol: every valid message round-trips; anything else raises ProtocolError only."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared import keys
from shared.messages import (
    MAX_PAYLOAD_BYTES, SCHEMA_VERSION, EStop, HandSample, ProtocolError, RobotState, SceneState, decode, replace,
)

finite = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)
stamp = st.floats(min_value=0.0, max_value=4e9, allow_nan=False)
seq = st.integers(min_value=0, max_value=2**63 - 1)
vec3 = st.tuples(finite, finite, finite)


@st.composite
def unit_quaternions(draw):
    q = np.array(draw(st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4)))
    if np.linalg.norm(q) < 1e-3:
        q = np.array([1.0, 0, 0, 0])
    return tuple(float(c) for c in q / np.linalg.norm(q))


hand_samples = st.builds(
    HandSample, seq=seq, t=stamp, t_capture=stamp, frame=st.integers(0, 2**40), tracking=st.booleans(),
    position_m=vec3, orientation_wxyz=unit_quaternions(), grip_closed=st.booleans(),
    aperture_m=st.floats(0, 1), markers_m=st.tuples(vec3, vec3, vec3),
)
joints = st.lists(st.floats(-10, 10, allow_nan=False), max_size=16).map(tuple)
robot_states = st.builds(
    RobotState, seq=seq, t=stamp, mode=st.sampled_from(["TRACK", "HOLD", "ESTOP", "FAULT"]),
    reason=st.text(max_size=100), q_rad=joints, dq_rad_s=joints, ee_position_m=vec3,
    ee_orientation_wxyz=unit_quaternions(), distance_m=st.none() | st.floats(0, 10),
    amt_scale=st.floats(0, 10), gripper_closed=st.booleans(), hand_age_s=st.none() | st.floats(0, 100),
    overruns=st.integers(0, 2**40), rejected=st.integers(0, 2**40),
    hand_seq=st.none() | seq, hand_latency_s=st.none() | st.floats(0, 10),
)
scene_states = st.builds(
    SceneState, seq=seq, t=stamp, ee_position_m=vec3, ee_orientation_wxyz=unit_quaternions(),
    gripper_closed=st.booleans(), grasped=st.booleans(), block_position_m=vec3,
    block_yaw_rad=st.floats(-7, 7), block_size_m=st.tuples(*[st.floats(0, 1)] * 3),
    target_position_m=vec3, target_yaw_rad=st.floats(-7, 7),
)
estops = st.builds(EStop, seq=seq, t=stamp, engage=st.booleans(), source=st.text(max_size=50),
                   reason=st.text(max_size=50))
any_message = st.one_of(hand_samples, robot_states, scene_states, estops)


def _close(a, b) -> bool:
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_close(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return math.isclose(a, b, rel_tol=1e-12, abs_tol=1e-12)
    return a == b


@given(any_message)
def test_every_valid_message_round_trips(msg):
    out = decode(msg.encode())
    assert type(out) is type(msg)
    for name in msg.__struct_fields__:
        assert _close(getattr(out, name), getattr(msg, name)), name


@given(any_message)
def test_expect_refuses_other_types(msg):
    other = HandSample if not isinstance(msg, HandSample) else RobotState
    with pytest.raises(ProtocolError, match="expected a"):
        decode(msg.encode(), expect=other)


@settings(suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=2048))
def test_arbitrary_bytes_raise_protocol_error_only(data):
    try:
        decode(data)
    except ProtocolError:
        pass


def _mutations():
    """Strategies that take a valid message's map and break it in one way."""
    junk = st.one_of(st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(), st.text(max_size=5),
                     st.binary(max_size=5), st.lists(st.floats(), max_size=5),
                     st.dictionaries(st.text(max_size=3), st.integers(-2**63, 2**63 - 1), max_size=3))
    return junk


@settings(suppress_health_check=[HealthCheck.too_slow], max_examples=300)
@given(any_message, st.data())
def test_mutated_payloads_raise_protocol_error_only(msg, data):
    body = msgpack.unpackb(msg.encode())
    key = data.draw(st.sampled_from(sorted(body)))
    action = data.draw(st.sampled_from(["replace", "delete", "truncate", "flip"]))
    if action == "replace":
        body[key] = data.draw(_mutations())
        payload = msgpack.packb(body)
    elif action == "delete":
        del body[key]
        payload = msgpack.packb(body)
    else:
        payload = bytearray(msg.encode())
        i = data.draw(st.integers(0, len(payload) - 1))
        if action == "truncate":
            payload = payload[:i]
        else:
            payload[i] ^= data.draw(st.integers(1, 255))
    try:
        out = decode(bytes(payload))
    except ProtocolError:
        return
    # A mutation that still decodes must still be a fully valid message.
    assert decode(out.encode()) == out


def _valid_hand(**changes) -> dict:
    h = HandSample(seq=1, t=1.0, t_capture=1.0, frame=0, tracking=True, position_m=(0, 0, 1),
                   orientation_wxyz=(1, 0, 0, 0), grip_closed=False, aperture_m=0.08,
                   markers_m=((0, 0, 1), (0.05, 0, 1), (0, 0.05, 1)))
    body = msgpack.unpackb(h.encode())
    body.update(changes)
    return body


@pytest.mark.parametrize("changes, reason", [
    ({"position_m": [float("nan"), 0, 0]}, "not finite"),
    ({"position_m": [float("inf"), 0, 0]}, "not finite"),
    ({"orientation_wxyz": [1, 1, 0, 0]}, "unit quaternion"),
    ({"aperture_m": -0.1}, r"aperture_m: Expected `float` >= 0.0"),
    ({"seq": -1}, r"seq: Expected `int` >= 0"),
    ({"tracking": 1}, r"tracking: Expected `bool`, got `int`"),
    ({"frame": 1.5}, r"frame: Expected `int`, got `float`"),
    ({"v": [2, 0]}, "major version"),
    ({"v": "1.0"}, "schema version"),
    ({"type": "nope"}, "unknown message type"),
    ({"type": ["hand"]}, "unknown message type"),
    ({"markers_m": [[0, 0, 1], [0, 0, 1]]}, r"markers_m: Expected `array` of length 3, got 2"),
])
def test_invalid_fields_are_named(changes, reason):
    with pytest.raises(ProtocolError, match=reason):
        decode(msgpack.packb(_valid_hand(**changes)))


def test_newer_minor_version_with_extra_keys_is_accepted():
    body = _valid_hand(v=[SCHEMA_VERSION[0], SCHEMA_VERSION[1] + 3], future_field=[1, 2, 3])
    assert decode(msgpack.packb(body)).frame == 0


def test_missing_field_and_oversized_payload():
    body = _valid_hand()
    del body["position_m"]
    with pytest.raises(ProtocolError, match="missing required field `position_m`"):
        decode(msgpack.packb(body))
    with pytest.raises(ProtocolError, match="exceeds"):
        decode(b"\x00" * (MAX_PAYLOAD_BYTES + 1))
    with pytest.raises(ProtocolError):
        decode(msgpack.packb(_valid_hand(reason="x" * 100_000)))


def test_encode_refuses_invalid_and_accepts_numpy():
    good = decode(msgpack.packb(_valid_hand()))
    with pytest.raises(ProtocolError, match="not finite"):
        replace(good, position_m=(0, float("nan"), 0)).encode()
    numpy_sample = replace(good, position_m=np.array([0.1, 0.2, 1.0], np.float32),
                                       frame=np.int64(7), tracking=np.bool_(False))
    out = decode(numpy_sample.encode())
    assert out.frame == 7 and out.tracking is False and out.position_m[2] == 1.0


def test_keys_are_per_robot_and_refuse_wildcards():
    assert keys.hand("arm0") == "hmi/arm0/hand"
    assert keys.state("arm1") == "hmi/arm1/state"
    assert keys.alive("arm0", "site") == "hmi/arm0/alive/site"
    for bad in ["", "a/b", "*", "arm$", "x" * 65]:
        with pytest.raises(ValueError, match="invalid robot id"):
            keys.hand(bad)
    with pytest.raises(ValueError, match="unknown role"):
        keys.alive("arm0", "router")
