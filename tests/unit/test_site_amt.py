"""AMT (paper §5.1): K(d) shape, dead band, saturation, console → base frames, re-referencing."""

from __future__ import annotations

import numpy as np
import pytest

from robot_site.config import AMTConfig
from robot_site.mapping.amt import AdaptiveMultispaceTransform, amt_rotation_scale, amt_scale
from shared.config import ConfigError, from_dict
from shared.geometry import (matrix_from_quat, matrix_from_rotation_vector, quat_from_matrix, rotation_vector,
                             rpy_matrix)
from tests.support.site import hand_sample

DT = 1.0 / 30.0


def test_scale_is_monotonic_bounded_and_smooth():
    c = AMTConfig()
    d = np.linspace(0.0, 1.0, 2001)
    K = np.array([amt_scale(x, c) for x in d])
    assert np.all(np.diff(K) >= 0)
    assert K.min() == pytest.approx(c.scale_fine) and K.max() == pytest.approx(c.scale_coarse)
    assert amt_scale(c.distance_near_m, c) == pytest.approx(c.scale_fine)
    assert amt_scale(c.distance_far_m, c) == pytest.approx(c.scale_coarse)
    # smooth: no step anywhere; the largest change per 0.5 mm is the quintic smoothstep's peak
    # slope, 15/8 of the fine/coarse span per (far − near)
    span = c.scale_coarse - c.scale_fine
    assert np.max(np.diff(K)) <= 1.01 * 15 / 8 * span * 0.0005 / (c.distance_far_m - c.distance_near_m)
    assert amt_scale(None, c) == c.scale_neutral
    R = np.array([amt_rotation_scale(x, c) for x in d])
    assert np.all(np.diff(R) >= 0) and R.min() == pytest.approx(c.rot_scale_fine)
    assert amt_rotation_scale(None, c) == c.rot_scale_neutral


def test_direct_mapping_is_scale_one_everywhere():
    c = AMTConfig(mapping="direct")
    assert {amt_scale(d, c) for d in (None, 0.0, 0.1, 0.3, 2.0)} == {1.0}
    assert {amt_rotation_scale(d, c) for d in (None, 0.0, 2.0)} == {1.0}


def _twist(config, p0, p1, q0=(1, 0, 0, 0), q1=(1, 0, 0, 0), distance=None, dt=DT):
    """The twist of a steady hand motion by ``p1 − p0`` and ``q1 q0⁻¹`` every ``dt``, once it
    has lasted a velocity window (the filtered hand pose then moves as the hand does)."""
    amt = AdaptiveMultispaceTransform(config)
    first = amt.update(hand_sample(0, 100.0, p0, q0), distance)
    assert np.all(first.linear_m_s == 0) and np.all(first.angular_rad_s == 0)
    R0 = matrix_from_quat(q0)
    step_p, step_R = np.subtract(p1, p0), matrix_from_quat(q1) @ R0.T
    for k in range(1, config.velocity_window + 1):
        q = quat_from_matrix(np.linalg.matrix_power(step_R, k) @ R0)
        twist = amt.update(hand_sample(k, 100.0 + k * dt, np.asarray(p0) + k * step_p, q), distance)
    return twist


@pytest.mark.parametrize("console_delta, base_direction", [
    ((0, -1, 0), (1, 0, 0)),   # up in the image (image y is down) → robot forward
    ((-1, 0, 0), (0, 1, 0)),   # left in the image → robot left
    ((0, 0, -1), (0, 0, 1)),   # toward the Kinect (it faces the operator) → robot up
])
def test_default_console_to_base_mapping(console_delta, base_direction):
    c = AMTConfig(mapping="direct")
    step = 0.05 * DT * np.array(console_delta)  # 5 cm/s
    tw = _twist(c, (0, 0, 0.8), np.array([0, 0, 0.8]) + step)
    np.testing.assert_allclose(tw.linear_m_s, 0.05 * np.array(base_direction), atol=1e-12)


def test_configured_frame_rotation_is_applied():
    R = rpy_matrix(0.3, -0.5, 1.2)
    c = AMTConfig(mapping="direct", console_to_base=R.tolist())
    v_c = np.array([0.02, -0.03, 0.05])
    tw = _twist(c, (0, 0, 1), np.array([0, 0, 1]) + v_c * DT)
    np.testing.assert_allclose(tw.linear_m_s, R @ v_c, atol=1e-12)
    # angular velocity: a rotation about the console z axis becomes one about R z
    q1 = quat_from_matrix(rpy_matrix(0, 0, 0.5 * DT))  # 0.5 rad/s about console z
    tw = _twist(c, (0, 0, 1), (0, 0, 1), q1=q1)
    np.testing.assert_allclose(tw.angular_rad_s, R @ [0, 0, 0.5], atol=1e-9)


def test_dead_band_and_saturation():
    c = AMTConfig(mapping="direct")
    slow = _twist(c, (0, 0, 1), (0.9 * c.v_min_m_s * DT, 0, 1))
    assert np.all(slow.linear_m_s == 0)  # tremor-slow motion is ignored
    ok = _twist(c, (0, 0, 1), (1.5 * c.v_min_m_s * DT, 0, 1))
    assert np.linalg.norm(ok.linear_m_s) == pytest.approx(1.5 * c.v_min_m_s)
    jump = _twist(c, (0, 0, 1), (0.3, 0.2, 1))  # 36 cm a frame (marker swaps), far beyond a hand
    assert np.linalg.norm(jump.linear_m_s) == pytest.approx(c.v_max_m_s)
    # the direction is kept: console (0.3, 0.2, 0) is base (-0.2, -0.3, 0)
    np.testing.assert_allclose(jump.linear_m_s / c.v_max_m_s, np.array([-0.2, -0.3, 0]) / np.hypot(0.3, 0.2),
                               atol=1e-12)
    spin = _twist(c, (0, 0, 1), (0, 0, 1), q1=quat_from_matrix(rpy_matrix(0, 0, 0.5)))  # 15 rad/s
    assert np.linalg.norm(spin.angular_rad_s) == pytest.approx(c.w_max_rad_s)
    drift = _twist(c, (0, 0, 1), (0, 0, 1), q1=quat_from_matrix(rpy_matrix(0, 0, 0.5 * c.w_min_rad_s * DT)))
    assert np.all(drift.angular_rad_s == 0)


@pytest.mark.parametrize("mapping, scale, peak_m_s", [("direct", 1.0, 0.45), ("direct", 1.0, 1.0), ("amt", 2.0, 1.0)])
@pytest.mark.parametrize("dead_band", [False, True])
def test_the_steps_add_up_to_k_times_the_hand_motion_whatever_the_sample_timing(mapping, scale, peak_m_s, dead_band):
    """A minimum-jerk reach of 0.2 m with a 0.5 rad turn, samples jittered by up to ±12 ms: the
    twists, each held for its interval, integrate to K times the hand's displacement and turn --
    exactly without dead bands, within 1 mm and 1° with them (they drop the reach's two ends, where
    the hand is slower than v_min, 0.2 mm, and the turn's, slower than ω_min = 0.15 rad/s, 0.8°)."""
    c = AMTConfig(mapping=mapping, scale_fine=scale, scale_coarse=scale, scale_neutral=scale, rot_scale_fine=scale,
                  rot_scale_coarse=scale, rot_scale_neutral=scale)
    if not dead_band:
        c.v_min_m_s = c.v_min_depth_m_s = c.w_min_rad_s = c.w_min_tilt_rad_s = 0.0
    amt = AdaptiveMultispaceTransform(c)
    duration = 1.875 * 0.2 / peak_m_s
    rng = np.random.default_rng(7)
    nominal = np.arange(0.0, duration + 1.5, DT)
    times = np.sort(nominal + rng.uniform(-0.012, 0.012, len(nominal)))
    moved, turned = np.zeros(3), np.eye(3)
    for k, t in enumerate(times):  # still for 0.25 s, the reach, still
        s = min(max((t - 0.25) / duration, 0.0), 1.0)
        s = s ** 3 * (10 - 15 * s + 6 * s * s)
        q = quat_from_matrix(rpy_matrix(0, 0, 0.5 * s))  # about the optical axis (console z)
        tw = amt.update(hand_sample(k, 100.0 + t, (0.0, -0.2 * s, 0.8), q), None)
        moved += tw.linear_m_s * tw.duration_s
        turned = matrix_from_rotation_vector(tw.angular_rad_s * tw.duration_s) @ turned
    expected_move = scale * (amt.R_bc @ [0.0, -0.2, 0.0])
    expected_turn = scale * (amt.R_bc @ [0.0, 0.0, 0.5])
    tolerance_m, tolerance_rad = (1e-3, np.radians(1.0)) if dead_band else (1e-9, 1e-9)
    assert np.linalg.norm(moved - expected_move) <= tolerance_m
    assert np.linalg.norm(rotation_vector(turned) - expected_turn) <= tolerance_rad


def test_scale_follows_distance():
    c = AMTConfig()
    p1 = (0.05 * DT, 0, 1)
    near = _twist(c, (0, 0, 1), p1, distance=0.1)
    far = _twist(c, (0, 0, 1), p1, distance=1.0)
    unknown = _twist(c, (0, 0, 1), p1, distance=None)
    assert np.linalg.norm(near.linear_m_s) == pytest.approx(0.05 * c.scale_fine)
    assert np.linalg.norm(far.linear_m_s) == pytest.approx(0.05 * c.scale_coarse)
    assert np.linalg.norm(unknown.linear_m_s) == pytest.approx(0.05 * c.scale_neutral)
    assert near.scale == c.scale_fine and near.rot_scale == c.rot_scale_fine


def test_reset_gap_and_out_of_order_give_zero_twist():
    c = AMTConfig(mapping="direct")
    amt = AdaptiveMultispaceTransform(c)
    amt.update(hand_sample(0, 10.0, (0, 0, 1)), None)
    amt.reset()
    assert np.all(amt.update(hand_sample(1, 10.0 + DT, (0.01, 0, 1)), None).linear_m_s == 0)
    # a gap longer than max_sample_gap_s re-references: no twist from the jump across it
    gap = amt.update(hand_sample(2, 10.0 + DT + 0.5, (0.3, 0, 1)), None)
    assert np.all(gap.linear_m_s == 0)
    # duplicate / older capture time: ignored, reference kept
    assert amt.update(hand_sample(3, 10.0 + DT + 0.5, (0.9, 0, 1)), None).duration_s == 0.0
    for k in range(1, c.velocity_window + 1):  # then 2 mm a frame: the motion after the gap only
        after = amt.update(hand_sample(3 + k, 10.0 + (1 + k) * DT + 0.5, (0.3 + 0.002 * k, 0, 1)), None)
    np.testing.assert_allclose(after.linear_m_s, [0, -0.002 / DT, 0], atol=1e-9)  # console +x → base −y
    assert after.duration_s == pytest.approx(DT)


def test_bad_amt_config_is_refused():
    with pytest.raises(ConfigError, match="mapping"):
        from_dict(AMTConfig, {"mapping": "mirror"})
    with pytest.raises(ConfigError, match="console_to_base"):
        from_dict(AMTConfig, {"console_to_base": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]})  # a reflection
    with pytest.raises(ConfigError, match="scale_fine must be <= scale_coarse"):
        from_dict(AMTConfig, {"scale_fine": 3.0, "scale_coarse": 1.0})
