"""The control cycle in simulated time: following the hand (direct and AMT), hold on dropout,
E-stop, limits under any hand-sample stream (property test), telemetry."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robot_site.mapping.amt import amt_scale
from shared.geometry import matrix_from_quat, matrix_from_rotation_vector, quat_from_matrix
from shared.messages import EStop, Mode, RobotState, decode
from tests.support.site import T0, Rig, hand_sample

P0 = np.array([0.0, 0.0, 0.8])  # hand at rest, console frame


def _ramp(delta, t_start, t_move):
    """Hand path: still until ``t_start``, then a straight move of ``delta`` over ``t_move``."""
    delta = np.asarray(delta, float)
    return lambda t: P0 + delta * min(max((t - t_start) / t_move, 0.0), 1.0)


def test_direct_mapping_moves_the_tcp_by_the_rotated_hand_displacement():
    rig = Rig(mapping="direct", camera=False)
    rig.run(0.3, lambda t: P0)
    assert rig.controller.mode == Mode.TRACK
    start = rig.ee()
    delta = np.array([0.04, -0.03, -0.06])  # console; 0.08 m in 1.2 s
    rig.run(3.0, _ramp(delta, 0.0, 1.2))
    end = rig.ee()
    moved, expected = end[:3, 3] - start[:3, 3], rig.R_bc @ delta
    # the direction exactly; the length but for what the dead band drops at the ramp's two ends,
    # where the windowed hand velocity is still (or again) inside it: about 1 % here
    assert moved @ expected / (np.linalg.norm(moved) * np.linalg.norm(expected)) > 1 - 1e-6
    assert np.linalg.norm(moved) == pytest.approx(np.linalg.norm(expected), rel=0.02)
    np.testing.assert_allclose(end[:3, :3], start[:3, :3], atol=1e-5)
    assert rig.driver.violations == 0


def test_amt_scales_each_sample_by_k_of_the_measured_distance():
    """Hand moves down toward the block: every sample moves the virtual pose by K(d)·Δp, with d
    from the simulated EE camera, and K falls as the TCP nears the block."""
    rig = Rig(mapping="amt", seed=2)
    # a K(d) that spans this descent (the defaults vary only below d = 0.20 m)
    a = rig.config.amt
    a.scale_fine, a.scale_coarse, a.distance_near_m, a.distance_far_m = 0.3, 2.5, 0.15, 0.45
    block = rig.world.block_pose[:3, 3]
    # bring the TCP above the block first (direct moves, then switch to amt): hand path in console
    rig.config.amt.mapping = "direct"
    rig.run(0.3, lambda t: P0)
    over = rig.R_bc.T @ (np.array([block[0], block[1], 0.30]) - rig.ee()[:3, 3])
    rig.run(3.0, _ramp(over, 0.0, 2.0))
    rig.config.amt.mapping = "amt"
    hand = P0 + over
    ratios, distances = [], []
    for k in range(45):  # hand down at 4 cm/s, 1.5 s
        before = rig.controller.virtual_pose[:3, 3]
        step = np.array([0.0, 0.0, 0.04 / 30])  # console +z (away from the Kinect) is down
        hand = hand + step
        out = rig.step(rig.sample(hand))
        d = out.distance_m
        for _ in range(round(500 / 30) - 1):
            rig.step()
        moved = np.linalg.norm(rig.controller.virtual_pose[:3, 3] - before)
        assert d is not None, "the EE camera must see the block's marker"
        ratios.append(moved / np.linalg.norm(step))
        distances.append(d)
    # once the velocity window is full, each sample's displacement is K(d) of its distance
    # (the last sample's twist is still running)
    w = rig.config.amt.velocity_window
    np.testing.assert_allclose(ratios[w:-1], [amt_scale(d, rig.config.amt) for d in distances[w - 1:-2]], rtol=0.05)
    assert ratios[-2] < 0.6 * ratios[w]
    assert distances[-1] < distances[0] - 0.1


def _speed(positions, dt):
    return np.linalg.norm(np.diff(positions, axis=0), axis=1) / dt


def test_hold_stops_without_drift_and_resumes_without_a_jump():
    rig = Rig(mapping="direct", camera=False)
    m, cfg = rig.model, rig.config
    rig.run(0.3, lambda t: P0)
    v = np.array([0.25, 0.0, 0.0])  # 25 cm/s to the operator's left
    rig.run(0.4, lambda t: P0 + v * t)
    last_hand = rig.controller.last_sample.position_m
    t_last = rig.controller.last_sample.t_capture
    # stopping time from full joint speed: v/a + a/j (jerk-limited), the slowest joint
    t_stop = np.max(m.dq_max / m.ddq_max + m.ddq_max / m.dddq_max)
    positions = rig.run(cfg.link.timeout_s + t_stop + 0.1, record=True)
    times = rig.now - rig.dt * np.arange(len(positions))[::-1]
    assert rig.controller.mode == Mode.HOLD
    speed = _speed(positions, rig.dt)
    settle = times[1:] > t_last + cfg.link.timeout_s + t_stop
    assert speed[~settle].max() > 0.1  # it was moving
    assert speed[settle].max() < 1e-9, "EE speed must reach zero within timeout + stopping time"
    # drift during 5 s of HOLD
    held = rig.ee()[:3, 3]
    drift = rig.run(5.0, record=True)
    assert np.max(np.linalg.norm(drift - held, axis=1)) <= 1e-4
    # resume: the hand moved 0.3 m during the dropout; the arm must not jump toward it
    jumped = np.asarray(last_hand) + [0.3, -0.1, 0.2]
    trace = rig.run(0.8, lambda t: jumped, record=True)
    assert rig.controller.mode == Mode.TRACK
    steps = np.linalg.norm(np.diff(np.vstack([held, trace]), axis=0), axis=1)
    assert steps.max() <= cfg.amt.v_max_m_s * rig.dt  # within one cycle's step, always
    assert np.max(np.linalg.norm(trace - held, axis=1)) <= 1e-4  # and the still hand moves nothing
    # and it follows again from there
    rig.run(2.5, lambda t: jumped + [0.0, 0.0, -0.05 * min(t, 1.0)])
    # the hand's 5 cm, but for the ramp ends inside the dead band (module test above)
    np.testing.assert_allclose(rig.ee()[:3, 3] - held, rig.R_bc @ [0, 0, -0.05], rtol=0.05, atol=1e-4)
    assert rig.driver.violations == 0


def test_estop_latches_stops_the_arm_and_releases_to_hold():
    rig = Rig(mapping="direct", camera=False)
    rig.run(0.3, lambda t: P0)
    moving = lambda t: P0 + [0.1 * t, 0.0, 0.0]  # noqa: E731
    rig.run(0.3, moving)
    engage = EStop(seq=1, t=rig.now, engage=True, source="test", reason="operator")
    assert rig.step(rig.sample(P0), estop=engage).mode == Mode.ESTOP
    m = rig.model
    t_stop = np.max(m.dq_max / m.ddq_max + m.ddq_max / m.dddq_max)
    rig.run(t_stop, moving)
    stopped = rig.ee()[:3, 3]
    after = rig.run(1.0, moving, record=True)  # samples keep coming: the arm stays
    assert rig.controller.mode == Mode.ESTOP
    assert np.max(np.linalg.norm(after - stopped, axis=1)) < 1e-9
    release = EStop(seq=2, t=rig.now, engage=False, source="test")
    assert rig.step(estop=release).mode == Mode.HOLD
    rig.run(0.3, lambda t: P0 + [0.1, 0, 0])
    assert rig.controller.mode == Mode.TRACK
    assert np.linalg.norm(rig.ee()[:3, 3] - stopped) < 1e-6  # no jump on resume
    assert rig.driver.violations == 0


def test_gripper_follows_the_hand_while_tracking_and_keeps_its_state_in_hold():
    rig = Rig(mapping="direct", camera=False)
    rig.run(0.3, lambda t: P0)
    rig.step(rig.sample(P0, grip_closed=True))
    assert rig.driver.gripper_closed
    rig.run(0.5)  # dropout → HOLD
    assert rig.controller.mode == Mode.HOLD and rig.driver.gripper_closed
    rig.step(rig.sample(P0, grip_closed=False))  # first sample after the gap: still HOLD
    assert rig.driver.gripper_closed


def test_state_message_is_valid_telemetry():
    rig = Rig(mapping="amt")
    rig.run(0.5, lambda t: P0)
    state = rig.controller.state_message(7, rig.now)
    assert isinstance(decode(state.encode(), RobotState), RobotState)
    assert state.mode == Mode.TRACK and state.hand_seq == rig.seq
    assert 0.0 <= state.hand_latency_s < 0.01 and 0.0 <= state.hand_age_s < 0.05
    np.testing.assert_allclose(state.ee_position_m, rig.ee()[:3, 3])


def test_sim_driver_refuses_a_command_beyond_the_limits():
    """The checker the property test relies on does catch violations."""
    rig = Rig(camera=False)
    q, _ = rig.driver.read_joints()
    jump = q.copy()
    jump[0] += 10 * rig.model.dq_max[0] * rig.dt  # 10× the velocity limit over one cycle
    rig.driver.command(jump, np.zeros(rig.model.n), False)
    assert rig.driver.violations == 1 and "velocity" in rig.driver.fault()
    np.testing.assert_allclose(rig.driver.read_joints()[0], q)  # refused: the arm stays
    rig.step()
    assert rig.controller.mode == Mode.FAULT  # the controller stops on a driver fault


# -- property: no stream of hand samples makes the arm exceed a limit --------------------------
_position = st.tuples(*[st.floats(-100.0, 100.0, allow_nan=False)] * 3)
_small = st.tuples(*[st.floats(-0.3, 0.3, allow_nan=False)] * 3)
_quat = st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False)] * 4).filter(lambda q: np.linalg.norm(q) > 0.1)
_KINDS = ["frame", "frame", "burst", "gap", "jump", "extreme", "untracked", "late", "push"]
_event = st.tuples(st.sampled_from(_KINDS), _small, _position, _quat, st.booleans())
_GAP_S = {"burst": 0.0, "gap": 0.4}


def _samples(event, hand, orientation):
    """The (position, orientation, capture offset, tracking) samples of one event, one per frame."""
    kind, small, extreme, quat, _ = event
    q = np.asarray(quat) / np.linalg.norm(quat)
    if kind == "push":  # 1.5 s of fast, steady motion and rotation: drives joints to their limits
        axis = np.asarray(small) + [1e-3, 0, 0]
        turn = quat_from_matrix(matrix_from_rotation_vector(0.1 * axis / np.linalg.norm(axis)))
        out = []
        for _ in range(45):
            hand = hand + np.asarray(small) / 3
            orientation = quat_from_matrix(matrix_from_quat(turn) @ matrix_from_quat(orientation))
            out.append((hand, orientation, 0.0, True))
        return out
    if kind == "extreme":
        return [(np.asarray(extreme), q, 0.0, True)]
    hand = hand + (5 if kind == "jump" else 1) * np.asarray(small)
    offset = {"late": -0.2, "burst": -1e-4}.get(kind, 0.0)  # late: out-of-order capture time
    return [(hand, q, offset, kind != "untracked")]


@pytest.mark.slow
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(events=st.lists(_event, min_size=5, max_size=30), robot=st.sampled_from(["grb3016", "puma560"]),
       mapping=st.sampled_from(["amt", "direct", "position"]))
def test_any_hand_stream_keeps_every_command_within_the_limits(events, robot, mapping):
    """Jumps, ±100 m extremes, bursts, gaps, untracked and out-of-order samples, long fast pushes
    into the joint limits: the SimDriver checks every command (position, velocity, acceleration,
    jerk from the positions alone) and must never see a violation. 20 streams a run (each a few
    seconds of control cycles): random hand streams are also judged against the limits in
    test_site_avoidance.py (four arms), test_site_fr3_limits.py and test_franka.py."""
    rig = Rig(robot=robot, mapping=mapping, camera=mapping == "amt")
    rig.run(0.3, lambda t: P0)
    hand, orientation = P0.copy(), np.array([1.0, 0.0, 0.0, 0.0])
    for event in events:
        for position, orientation, offset, tracking in _samples(event, hand, orientation):
            hand = np.clip(position, -100, 100)
            for _ in range(max(1, round(_GAP_S.get(event[0], 1 / 30) / rig.dt)) - 1):
                rig.step()
            rig.seq += 1
            sample = hand_sample(rig.seq, max(rig.now + rig.dt + offset, T0), hand, orientation,
                                 tracking=tracking, grip_closed=event[4])
            rig.step(sample)
    rig.run(0.6)
    d = rig.driver
    assert d.violations == 0, d.fault()
    assert rig.controller.mode != Mode.FAULT, rig.controller.reason
    assert d.commands == rig.cycles, "the controller must command every cycle"
