"""The bare hand's pose maths (``operator_station.trackers.hands.palm``) on landmark sets made from a
known hand pose: the depth path within 1 mm and 0.5°, through holes and edges; the PnP path exact on
exact landmarks, its distance off by exactly the hand-size error, and within the bound its
size-based range gives under pixel noise."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from operator_station.camera import project
from operator_station.config import CameraIntrinsics
from operator_station.trackers.hands.palm import (INDEX_TIP, PALM_POINTS, THUMB_TIP, hand_frame, pinch,
                                                  pose_from_depth, pose_from_pnp)

INTR = CameraIntrinsics()
#: a right hand's 21 landmarks (metres, MediaPipe's numbering), relaxed and a little cupped
HAND_M = np.array([
    [0.000, 0.000, 0.000],                                                                  # wrist
    [-0.025, 0.020, 0.006], [-0.045, 0.045, 0.012], [-0.060, 0.065, 0.016], [-0.070, 0.085, 0.018],  # thumb
    [-0.025, 0.090, 0.000], [-0.028, 0.130, -0.004], [-0.030, 0.155, -0.008], [-0.031, 0.175, -0.012],  # index
    [0.000, 0.095, 0.000], [0.000, 0.138, -0.005], [0.000, 0.165, -0.010], [0.000, 0.187, -0.014],  # middle
    [0.020, 0.090, 0.003], [0.022, 0.128, -0.002], [0.024, 0.152, -0.006], [0.025, 0.172, -0.010],  # ring
    [0.038, 0.080, 0.006], [0.042, 0.108, 0.003], [0.045, 0.126, 0.000], [0.047, 0.142, -0.003],  # little
]) - np.array([0.005, 0.09, 0.0])  # about the hand's centre, as MediaPipe's world landmarks are


def placed(rotvec, t_m, scale=1.0):
    """The hand (× ``scale``) rotated by ``rotvec`` and put at ``t_m``: console-frame points and pixels."""
    points = (scale * HAND_M) @ Rotation.from_rotvec(rotvec).as_matrix().T + np.asarray(t_m)
    return points, project(points, INTR)


def depth_image(points_m, pixels, window=7, skip=(), background=()):
    """NaN everywhere but a square of the true depth around each palm landmark (``skip``: a hole;
    ``background``: 0.6 m behind, an edge)."""
    depth = np.full((INTR.height, INTR.width), np.nan, np.float32)
    for k in PALM_POINTS:
        if k in skip:
            continue
        u, v = np.round(pixels[k]).astype(int)
        z = points_m[k, 2] + (0.6 if k in background else 0.0)
        depth[v - window // 2:v + window // 2 + 1, u - window // 2:u + window // 2 + 1] = z
    return depth


def angle_deg(Ra, Rb):
    return np.degrees(Rotation.from_matrix(Ra.T @ Rb).magnitude())


POSES = [((0.0, 0.0, 0.0), (0.0, 0.0, 0.6)), ((0.3, -0.2, 0.4), (0.12, -0.05, 0.7)),
         ((np.pi, 0.1, 0.0), (-0.1, 0.08, 0.9)), ((0.0, 0.5, 1.2), (0.05, 0.1, 1.2))]


@pytest.mark.parametrize("rotvec, t_m", POSES)
@pytest.mark.parametrize("skip, background", [((), ()), ((9,), ()), ((), (17,)), ((5,), (13,))])
def test_the_depth_path_finds_the_pose_within_1_mm_and_half_a_degree(rotvec, t_m, skip, background):
    points, pixels = placed(rotvec, t_m)
    pose = pose_from_depth(pixels, HAND_M, depth_image(points, pixels, skip=skip, background=background), INTR,
                           window_px=5, max_gap_m=0.05, min_points=3)
    assert pose is not None and pose.depth_points == 5 - len(skip) - len(background)
    origin, R = hand_frame(points)
    assert np.linalg.norm(pose.markers_m[0] - origin) < 1e-3
    assert np.linalg.norm(pose.markers_m[1] - points[THUMB_TIP]) < 1e-3
    assert np.linalg.norm(pose.markers_m[2] - points[INDEX_TIP]) < 1e-3
    assert angle_deg(pose.R, R) < 0.5


def test_the_depth_path_needs_three_palm_depths():
    points, pixels = placed((0.2, 0.1, 0.0), (0.0, 0.0, 0.6))
    depth = depth_image(points, pixels, skip=(0, 5), background=(9,))
    assert pose_from_depth(pixels, HAND_M, depth, INTR, 5, 0.05, 3) is None
    assert pose_from_depth(pixels, HAND_M, np.full_like(depth, np.nan), INTR, 5, 0.05, 3) is None


@pytest.mark.parametrize("rotvec, t_m", POSES)
def test_the_pnp_path_is_exact_on_exact_landmarks(rotvec, t_m):
    points, pixels = placed(rotvec, t_m)
    pose = pose_from_pnp(pixels, HAND_M, INTR)
    origin, R = hand_frame(points)
    assert pose is not None and pose.depth_points == 0
    assert np.linalg.norm(pose.markers_m[0] - origin) < 1e-3
    assert angle_deg(pose.R, R) < 0.5


@pytest.mark.parametrize("size", [0.85, 1.15])
def test_the_pnp_distance_is_off_by_the_hand_size_error_and_hand_scale_corrects_it(size):
    """A hand ``size`` times MediaPipe's average seen with hand_scale 1 is placed at 1/size of its
    distance along the same rays (z = f·S/s); with hand_scale = size, where it is."""
    points, pixels = placed((0.2, -0.3, 0.1), (0.08, -0.04, 0.8), scale=size)
    origin, R = hand_frame(points)
    unscaled = pose_from_pnp(pixels, HAND_M, INTR, hand_scale=1.0)
    assert np.linalg.norm(unscaled.markers_m[0] - origin / size) < 1e-3
    assert angle_deg(unscaled.R, R) < 0.5
    scaled = pose_from_pnp(pixels, HAND_M, INTR, hand_scale=size)
    assert np.linalg.norm(scaled.markers_m[0] - origin) < 1e-3


def test_the_pnp_range_under_pixel_noise_stays_within_its_size_bound():
    """Bound: the range is z = f·S/s (s the hand's size in pixels), so a size error δs gives
    δz/z = δs/s. Each landmark has σ of noise, and a size is a difference of two of them (√2·σ);
    the bound taken is 3·√2·σ / s, three standard deviations of one such difference (the fit over
    21 landmarks does better). Lateral: the rays move by σ/f, 3·σ·z/f."""
    rng = np.random.default_rng(7)
    sigma_px = 0.5
    for z in (0.5, 0.8, 1.2):
        points, pixels = placed((0.3, 0.2, -0.2), (0.05, 0.02, z))
        origin, _ = hand_frame(points)
        size_px = np.ptp(pixels, axis=0).max()
        for _ in range(50):
            pose = pose_from_pnp(pixels + rng.normal(0.0, sigma_px, pixels.shape), HAND_M, INTR)
            error = pose.markers_m[0] - origin
            assert abs(error[2]) <= z * 3 * np.sqrt(2) * sigma_px / size_px
            # across the ray (the range error taken out along it): 3σ/f · z
            ray = origin[:2] / origin[2]
            assert np.linalg.norm(error[:2] - ray * error[2]) <= 3 * sigma_px * z / INTR.fx


def test_the_pinch_is_the_tip_distance_over_the_palm_size():
    aperture, ratio = pinch(HAND_M)
    assert aperture == pytest.approx(np.linalg.norm(HAND_M[4] - HAND_M[8]))
    assert ratio == pytest.approx(aperture / np.linalg.norm(HAND_M[9] - HAND_M[0]))


def test_the_hand_frame_is_along_the_fingers_and_across_the_palm():
    origin, R = hand_frame(HAND_M)
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    assert R[:, 0] @ (HAND_M[9] - HAND_M[0]) > 0.09  # x: wrist → middle knuckle
    assert R[:, 1] @ (HAND_M[17] - HAND_M[5]) > 0.06  # y: index knuckle → little-finger knuckle
    with pytest.raises(ValueError):
        hand_frame(np.zeros((21, 3)) + np.arange(21)[:, None] * np.array([0.0, 0.01, 0.0]))
