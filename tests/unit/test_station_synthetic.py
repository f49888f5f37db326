"""The synthetic RGB-D source: ground truth, the hand-frame convention and the noise model."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from operator_station.camera import depth_from_raw, raw_from_depth
from operator_station.config import CameraIntrinsics, StationConfig
from operator_station.pose import hand_pose
from operator_station.cameras.truth import GloveState
from operator_station.sim.glove import APERTURE_CLOSED_M, NEUTRAL_ORIENTATION, glove_markers
from operator_station.sim.renderer import GloveRenderer
from operator_station.sim.scenarios import occlusion, wave
from operator_station.sim.source import SyntheticSource
from operator_station.tracker import hsv_mask
from shared import config as shared_config
from shared.geometry import matrix_from_rotation_vector

ROOT = Path(__file__).resolve().parents[2]


def _random_states(n: int, seed: int = 7) -> list[GloveState]:
    rng = np.random.default_rng(seed)
    return [GloveState(rng.uniform([-0.2, -0.15, 0.8], [0.2, 0.15, 1.5]),
                       NEUTRAL_ORIENTATION @ matrix_from_rotation_vector(rng.uniform(-0.7, 0.7, 3)),
                       float(rng.uniform(0.012, 0.09))) for _ in range(n)]


def test_hand_pose_of_ideal_markers_is_the_commanded_pose():
    for state in _random_states(200):
        position, R = hand_pose(glove_markers(state))
        np.testing.assert_allclose(position, state.palm_position_m, atol=1e-12)
        np.testing.assert_allclose(R, state.orientation, atol=1e-12)


def test_frame_and_truth():
    renderer = GloveRenderer(CameraIntrinsics(), seed=3)
    state = GloveState(np.array([0.05, -0.02, 1.1]), NEUTRAL_ORIENTATION, 0.08)
    frame = renderer.render(state, 2.0, 60, occluded={"thumb"})
    assert frame.color_bgr.shape == (480, 640, 3) and frame.color_bgr.dtype == np.uint8
    assert frame.depth_m.shape == (480, 640) and frame.depth_m.dtype == np.float32
    assert (frame.index, frame.t_capture_s) == (60, 2.0)
    truth = frame.truth
    np.testing.assert_allclose(truth.markers_m, glove_markers(state))
    assert truth.visible.tolist() == [True, False, True] and truth.occluded.tolist() == [False, True, False]
    # the true palm marker pixel is red in the image, the hidden thumb marker is not blue
    hsv = cv2.cvtColor(frame.color_bgr, cv2.COLOR_BGR2HSV)
    cfg = StationConfig().markers
    u, v = np.round(truth.pixels).astype(int).T
    assert hsv_mask(hsv, cfg.palm)[v[0], u[0]] and hsv_mask(hsv, cfg.tips)[v[2], u[2]]
    assert not hsv_mask(hsv, cfg.tips)[v[1], u[1]]


@pytest.mark.parametrize("z_m", [1.0, 1.45])
def test_depth_noise_follows_the_kinect_model(z_m):
    """Residual depth noise on the glove = axial σ_z(z) with 11-bit quantisation; ≥ 1 % holes."""
    intr = CameraIntrinsics()
    renderer = GloveRenderer(intr, seed=11)
    state = GloveState(np.array([0.0, 0.0, z_m]), NEUTRAL_ORIENTATION @ matrix_from_rotation_vector([0.3, 0.2, 0]), 0.08)
    residuals, holes = [], []
    for i in range(8):
        frame = renderer.render(state, i / 30, i)
        glove = cv2.erode(hsv_mask(cv2.cvtColor(frame.color_bgr, cv2.COLOR_BGR2HSV), StationConfig().tracker.glove),
                          np.ones((5, 5), np.uint8)) > 0
        n = state.orientation[:, 2]
        v, u = np.nonzero(glove)
        rays = np.column_stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(len(u))])
        plane = (n @ state.palm_position_m) / (rays @ n)
        d = frame.depth_m[v, u]
        ok = np.isfinite(d)
        residuals.append(d[ok] - plane[ok])
        holes.append(np.isnan(frame.depth_m).mean())
        # every depth is a value of the 11-bit disparity grid
        finite = frame.depth_m[np.isfinite(frame.depth_m)]
        np.testing.assert_allclose(depth_from_raw(raw_from_depth(finite)), finite, rtol=1e-5)
    r = np.concatenate(residuals)
    sigma_z = 0.0012 + 0.0019 * (z_m - 0.4) ** 2
    step = 0.0030711016 * z_m**2
    expected = math.sqrt(sigma_z**2 + step**2 / 12)
    inliers = np.abs(r) < 6 * expected  # a few mixed pixels where colour and depth edges differ
    assert inliers.mean() > 0.99
    assert 0.8 * expected < np.std(r[inliers]) < 1.25 * expected
    assert abs(np.mean(r[inliers])) < 0.3 * expected
    assert min(holes) >= 0.01


def test_colour_noise_and_lighting_change():
    renderer = GloveRenderer(seed=5)
    state = GloveState(np.array([0.0, 0.0, 1.2]), NEUTRAL_ORIENTATION, 0.08)
    a, b = renderer.render(state, 0.0, 0), renderer.render(state, 0.0, 1)
    diff = a.color_bgr.astype(float) - b.color_bgr.astype(float)
    assert 3.0 < np.std(diff) / math.sqrt(2) < 5.0  # σ = 4 levels per channel (less where clipped)
    gains = np.array([renderer.lighting(t) for t in np.arange(0.0, 30.0, 0.5)])
    assert gains.max() / gains.min() > 1.3


def test_scenarios_are_seeded_and_cover_the_workspace():
    for make in (wave, occlusion):
        a, b, c = make(1), make(1), make(2)
        times = np.arange(0.0, 30.0, 0.1)
        za = np.array([a.state(t).palm_position_m[2] for t in times])
        assert 0.8 <= za.min() and za.max() <= 1.5
        assert np.array_equal(za, [b.state(t).palm_position_m[2] for t in times])
        assert not np.array_equal(za, [c.state(t).palm_position_m[2] for t in times])
        apertures = np.array([a.aperture(t) for t in times])
        assert apertures.min() < APERTURE_CLOSED_M + 0.003 and apertures.max() > 0.08
    w = wave(0)
    z = np.array([w.state(t).palm_position_m[2] for t in np.arange(0.0, 30.0, 0.1)])
    assert z.max() - z.min() > 0.45 and not w.occlusion_events(30.0)
    events = occlusion(0).occlusion_events(30.0)
    assert len(events) >= 10
    assert all(0.2 <= end - start <= 1.0 and 1 <= len(hidden) <= 2 for start, end, hidden in events)


def test_source_pose_input_and_end():
    commanded = GloveState(np.array([0.0, 0.05, 1.0]), NEUTRAL_ORIENTATION, 0.05)
    source = SyntheticSource("wave", seed=0, pose_input=lambda t: commanded, t0_s=100.0)
    frame = source.read()
    np.testing.assert_allclose(frame.truth.markers_m, glove_markers(commanded))
    assert frame.t_capture_s == 100.0 and source.read().t_capture_s == pytest.approx(100.0 + 1 / 30)
    short = SyntheticSource("wave", seed=0, duration_s=0.05)
    short.read(), short.read()
    with pytest.raises(Exception, match="end of the 0.05 s scenario"):
        short.read()


def test_default_station_toml_is_the_built_in_defaults():
    assert shared_config.load(StationConfig, ROOT / "deploy" / "station.toml") == StationConfig()


def _glove_plane_residuals(frame, state, intr):
    """Depth minus the true palm plane on the eroded glove (the noise), as an image (NaN elsewhere)."""
    glove = cv2.erode(hsv_mask(cv2.cvtColor(frame.color_bgr, cv2.COLOR_BGR2HSV), StationConfig().tracker.glove),
                      np.ones((5, 5), np.uint8)) > 0
    n = state.orientation[:, 2]
    v, u = np.mgrid[0:intr.height, 0:intr.width]
    rays = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones(u.shape)], axis=-1)
    plane = (n @ state.palm_position_m) / (rays @ n)
    return np.where(glove, frame.depth_m - plane, np.nan)


def test_depth_noise_is_correlated_over_the_window_and_does_not_average_away():
    """Kinect disparity comes from a ~9 px correlation window: neighbours share their error,
    so the mean over a marker-sized 5 × 5 patch keeps most of a pixel's σ (white noise: 1/5)."""
    intr = CameraIntrinsics()
    renderer = GloveRenderer(intr, seed=12)
    state = GloveState(np.array([0.0, 0.0, 1.3]), NEUTRAL_ORIENTATION, 0.08)
    pairs, patch_means = [], []
    u, v = int(intr.cx) - 10, int(intr.cy) + 12  # on the palm, beside the marker
    for i in range(20):
        r = _glove_plane_residuals(renderer.render(state, i / 30, i), state, intr)
        a, b = r[:, :-3], r[:, 3:]
        ok = np.isfinite(a) & np.isfinite(b) & (np.abs(a) < 0.02) & (np.abs(b) < 0.02)
        pairs.append(np.column_stack([a[ok], b[ok]]))
        patch_means.append(np.nanmean(r[v - 2:v + 3, u - 2:u + 3]))
    p = np.concatenate(pairs)
    assert np.corrcoef(p[:, 0], p[:, 1])[0, 1] > 0.5  # 3 px apart: strongly correlated
    sigma = 0.0012 + 0.0019 * (1.3 - 0.4) ** 2
    assert np.std(patch_means) > 0.5 * sigma


def test_depth_is_taken_apart_from_colour_and_colour_is_smeared_by_motion():
    """A glove moving right at 1 m/s at 1 m: the depth silhouette is offset by v·depth_offset_s
    from the colour one, and the colour edges are ramps as long as the 16 ms exposure's smear
    (8.4 px) instead of steps."""
    intr = CameraIntrinsics()
    px_per_s = intr.fx * 1.0 / 1.0
    offsets = []
    for seed in (1, 2, 3, 4):
        renderer = GloveRenderer(intr, seed=seed)
        frames = [renderer.render(GloveState(np.array([-0.1 + speed * i / 30, 0.0, 1.0]), NEUTRAL_ORIENTATION, 0.08),
                                  i / 30, i) for i, speed in enumerate((0.0, 0.0, 1.0, 1.0))]
        steepest = []
        for f in (frames[1], frames[3]):
            v = int(f.truth.pixels[0, 1]) + 15  # a row across the palm below the marker
            rows = f.color_bgr[v - 4:v + 5].astype(float)  # the edges are vertical: average along them
            yellowness = np.mean(rows[:, :, 1] - rows[:, :, 0], axis=0)
            glove = np.flatnonzero(hsv_mask(cv2.cvtColor(f.color_bgr, cv2.COLOR_BGR2HSV),
                                            StationConfig().tracker.glove)[v] > 0)
            edges = np.r_[glove.min() - 12:glove.min() + 12, glove.max() - 12:glove.max() + 12]
            steepest.append(np.max(np.abs(np.diff(yellowness))[edges]))
            near = np.flatnonzero(np.isfinite(f.depth_m[v]) & (f.depth_m[v] < 1.2))
            shift_px = 0.5 * (near.min() + near.max()) - 0.5 * (glove.min() + glove.max())
        assert steepest[1] < 0.4 * steepest[0]
        offsets.append((shift_px, renderer.depth_offset_s))
    for shift_px, offset_s in offsets:
        assert abs(shift_px - px_per_s * offset_s) < 2.5
    assert max(abs(o) for _, o in offsets) <= 1 / 60 and len({o for _, o in offsets}) == 4


def test_specular_highlight_desaturates_markers_at_the_mirror_tilt():
    from operator_station.sim.kinect_model import LIGHT_DIR, reflected_gain
    p = np.array([0.0, 0.0, 1.1])
    view = -p / np.linalg.norm(p)
    mirror = (LIGHT_DIR + view) / np.linalg.norm(LIGHT_DIR + view)
    _, at_mirror = reflected_gain(mirror, p)
    _, facing = reflected_gain(np.array([0.0, 0.0, -1.0]), p)
    _, away = reflected_gain(matrix_from_rotation_vector([0.0, 0.8, 0.0]) @ np.array([0.0, 0.0, -1.0]), p)
    assert at_mirror == pytest.approx(0.2) and away < facing < at_mirror


def test_the_bare_forearm_is_rendered_in_skin_colour_and_depth():
    from operator_station.camera import project
    for seed in range(6):
        renderer = GloveRenderer(seed=seed)
        state = GloveState(np.array([0.0, -0.05, 1.1]), NEUTRAL_ORIENTATION, 0.08)
        frame = renderer.render(state, 0.0, 0)
        u, v = np.round(project(state.palm_position_m + state.orientation @ [-0.15, 0.0, 0.0],
                                renderer.intr)).astype(int)
        patch = frame.color_bgr[v - 2:v + 3, u - 2:u + 3]
        b, g, r = patch.reshape(-1, 3).mean(axis=0)
        assert r > g > b and not hsv_mask(cv2.cvtColor(patch, cv2.COLOR_BGR2HSV), StationConfig().tracker.glove).any()
        assert abs(np.nanmedian(frame.depth_m[v - 2:v + 3, u - 2:u + 3]) - 1.105) < 0.02


def test_a_real_time_source_drops_the_frames_a_slow_reader_missed():
    import time
    source = SyntheticSource("wave", seed=0, realtime=True, duration_s=5.0)
    first = source.read()
    time.sleep(0.3)  # the reader is busy for 9 frame periods
    second = source.read()
    assert second.index - first.index >= 8 and source.dropped == second.index - first.index - 1
    assert second.truth.t_s == pytest.approx(second.index / 30)
