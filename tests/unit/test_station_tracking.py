"""CamShift tracker and marker detector against rendered ground truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from operator_station.config import StationConfig
from operator_station.markers import MarkerDetector
from operator_station.pipeline import StationPipeline
from operator_station.pose import INDEX, PALM, THUMB
from operator_station.cameras.truth import GloveState
from operator_station.sim.glove import NEUTRAL_ORIENTATION
from operator_station.sim.renderer import GloveRenderer
from operator_station.sim.source import SyntheticSource
from operator_station.tracker import CamShiftTracker
from shared.geometry import matrix_from_rotation_vector

CONFIG = StationConfig()


@pytest.fixture(scope="module")
def wave_frames():
    source = SyntheticSource("wave", seed=4, duration_s=4.0, t0_s=0.0)
    return [source.read() for _ in range(120)]


def _detector() -> MarkerDetector:
    return MarkerDetector(CONFIG.markers, CONFIG.tracker.glove, CONFIG.camera.color)


def _inside(box, point) -> bool:
    return cv2.pointPolygonTest(cv2.boxPoints(box).reshape(-1, 1, 2), tuple(map(float, point)), False) >= 0


def test_camshift_locks_on_and_follows(wave_frames):
    tracker = CamShiftTracker(CONFIG.tracker)
    results = [tracker.update(f) for f in wave_frames]
    assert results[0].acquired and all(r.found for r in results)
    assert sum(r.acquired for r in results) == 1  # acquired once, then tracked
    for frame, result in zip(wave_frames, results):
        assert _inside(result.box, frame.truth.pixels[PALM])
        (w, h) = result.box[1]
        glove_px = 0.09 * CONFIG.camera.color.fx / frame.truth.markers_m[PALM, 2]  # ~9 cm glove
        assert 0.4 * glove_px < max(w, h) < 2.5 * glove_px


def test_camshift_reacquires_after_losing_the_glove():
    renderer = GloveRenderer(seed=2)
    here = GloveState(np.array([0.0, 0.0, 1.1]), NEUTRAL_ORIENTATION, 0.08)
    gone = GloveState(np.array([3.0, 0.0, 1.1]), NEUTRAL_ORIENTATION, 0.08)  # far outside the view
    back = GloveState(np.array([-0.15, 0.05, 1.2]), NEUTRAL_ORIENTATION, 0.08)
    tracker = CamShiftTracker(CONFIG.tracker)
    found = [tracker.update(renderer.render(s, i / 30, i)).found
             for i, s in enumerate([here] * 5 + [gone] * 5 + [back] * 5)]
    assert found == [True] * 5 + [False] * 5 + [True] * 5


def test_a_glove_that_never_appears():
    renderer = GloveRenderer(seed=2)
    gone = GloveState(np.array([0.0, 3.0, 1.1]), NEUTRAL_ORIENTATION, 0.08)
    pipeline = StationPipeline(CONFIG)
    estimates = [pipeline.process(renderer.render(gone, i / 30, i)) for i in range(10)]
    assert not any(e.tracking or e.detected.any() for e in estimates)
    assert all(np.all(np.isfinite(e.markers_m)) and e.error is None for e in estimates)


def test_markers_in_3d_within_tolerance(wave_frames):
    tracker, detector = CamShiftTracker(CONFIG.tracker), _detector()
    errors, missed = [], 0
    for frame in wave_frames:
        m = detector.detect(frame, tracker.update(frame))
        missed += int(np.sum(frame.truth.visible & ~m.valid))
        assert not np.any(m.valid & ~frame.truth.visible)
        errors.append(np.where(m.valid, np.linalg.norm(m.positions_m - frame.truth.markers_m, axis=1), np.nan))
        assert m.palm_normal is not None
    errors = np.array(errors)
    assert missed <= 0.01 * errors.size
    assert np.nanmax(errors) < 0.012  # a swapped thumb/index would be several cm off
    assert np.sqrt(np.nanmean(errors**2)) < 0.003


@pytest.mark.parametrize("z_m", [0.9, 1.4])
def test_pinched_tips_are_split_and_told_apart(z_m):
    """Tips 15 mm apart (touching markers) on a turned hand, with no history to go by."""
    renderer = GloveRenderer(seed=8)
    rng = np.random.default_rng(1)
    for i in range(10):
        state = GloveState(np.array([0.03, -0.02, z_m]),
                           NEUTRAL_ORIENTATION @ matrix_from_rotation_vector(rng.uniform(-0.5, 0.5, 3)), 0.015)
        frame = renderer.render(state, i / 30, i)
        m = _detector().detect(frame, CamShiftTracker(CONFIG.tracker).update(frame))
        assert m.valid.all()
        err = np.linalg.norm(m.positions_m - frame.truth.markers_m, axis=1)
        assert err[THUMB] < 0.012 and err[INDEX] < 0.012


def test_tips_told_apart_by_geometry_alone():
    """A fresh detector (no continuity) labels thumb and index right on any facing pose."""
    renderer = GloveRenderer(seed=9)
    rng = np.random.default_rng(2)
    for i in range(20):
        state = GloveState(rng.uniform([-0.15, -0.1, 0.85], [0.15, 0.1, 1.4]),
                           NEUTRAL_ORIENTATION @ matrix_from_rotation_vector(rng.uniform(-0.6, 0.6, 3)),
                           float(rng.uniform(0.03, 0.09)))
        frame = renderer.render(state, i / 30, i)
        m = _detector().detect(frame, CamShiftTracker(CONFIG.tracker).update(frame))
        assert m.valid[[THUMB, INDEX]].all()
        px = frame.truth.pixels
        assert np.linalg.norm(m.pixels[THUMB] - px[THUMB]) < np.linalg.norm(m.pixels[THUMB] - px[INDEX])


def test_hidden_markers_are_not_reported():
    renderer = GloveRenderer(seed=3)
    state = GloveState(np.array([0.0, 0.0, 1.1]), NEUTRAL_ORIENTATION, 0.08)
    tracker, detector = CamShiftTracker(CONFIG.tracker), _detector()
    full = renderer.render(state, 0.0, 0)
    m = detector.detect(full, tracker.update(full))
    for hidden, slot in (("thumb", THUMB), ("palm", PALM)):
        frame = renderer.render(state, 0.1, 1, occluded={hidden})
        m = detector.detect(frame, tracker.update(frame), m.pixels)
        assert not m.valid[slot] and m.valid.sum() == 2
