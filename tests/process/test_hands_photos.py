"""Real photographs of real hands through the real ``hmi-station --tracker hands``: a video of the 20
photographs of ``../shared/data/hands/`` (each held for 20 frames, swaying as a hand-held camera)
played with ``--source video:FILE --fast --no-publish --no-view --jsonl OUT``."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from experiment.bench.hand_video import photo_video, shot_of

PHOTOS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "hands"
if not PHOTOS.is_dir():
    pytest.skip(f"the real hand photographs are not at {PHOTOS} (../shared/data/hands/ beside the repository)",
                allow_module_level=True)

HOLD_FRAMES = 20


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """(shots, records, completed process) of the station on the photographs' video."""
    tmp = tmp_path_factory.mktemp("hands")
    shots = photo_video(PHOTOS, tmp / "photos.mp4", HOLD_FRAMES)
    out = tmp / "estimates.jsonl"
    done = subprocess.run([sys.executable, "-m", "operator_station.cli", "--tracker", "hands", "--source",
                           f"video:{tmp / 'photos.mp4'}", "--fast", "--no-publish", "--no-view", "--jsonl", str(out)],
                          capture_output=True, text=True, timeout=300)
    records = [json.loads(line) for line in out.read_text().splitlines()] if out.exists() else []
    return shots, records, done


@pytest.mark.slow
def test_a_hand_is_tracked_on_at_least_16_of_the_20_photographs(run):
    shots, records, done = run
    assert done.returncode == 0, done.stderr[-3000:]
    assert len(shots) == 20 and len(records) == 20 * HOLD_FRAMES
    tracked = {shot_of(shots, r["frame"]).photo for r in records if r["tracking"]}
    assert len(tracked) >= 16, f"tracked on {len(tracked)} of 20 photographs"


@pytest.mark.slow
def test_every_tracked_open_palm_is_an_open_gripper_and_every_orientation_a_unit_quaternion(run):
    shots, records, done = run
    assert done.returncode == 0, done.stderr[-3000:]
    open_palms = [r for r in records if r["tracking"] and shot_of(shots, r["frame"]).gesture == "four"]
    assert len(open_palms) >= 2 * HOLD_FRAMES  # the four/ photographs are seen, or this checks nothing
    assert not any(r["grip_closed"] for r in open_palms)
    for r in records:
        assert np.linalg.norm(r["orientation_wxyz"]) == pytest.approx(1.0, abs=1e-6)
        assert set(r) >= {"frame", "t_capture_s", "tracking", "position_m", "orientation_wxyz", "grip_closed",
                          "aperture_m", "markers_m"}
        if r["tracking"]:
            assert r["position_m"][2] > 0.1  # in front of the camera


@pytest.mark.slow
def test_the_frames_are_stamped_on_the_files_time_line(run):
    _, records, _ = run
    t = np.array([r["t_capture_s"] for r in records])
    assert t[0] == 0.0 and np.allclose(np.diff(t), 1 / 30, atol=1e-6)


def test_with_depth_the_palm_is_placed_at_the_depth_and_without_a_hand_tracking_is_false_at_once():
    """A real photograph with a flat depth image 0.9 m away (an RGB-D camera's frame): the depth path
    places the palm on it; the next frame, black, has no hand: tracking = false in that frame."""
    import cv2

    from operator_station.cameras.base import Frame
    from operator_station.cameras.capture import fit_image
    from operator_station.config import StationConfig
    from operator_station.pipeline import StationPipeline

    config = StationConfig()
    config.tracker.kind = "hands"
    pipeline = StationPipeline(config)
    image = fit_image(cv2.imread(str(sorted((PHOTOS / "none").glob("*.jpg"))[-1])))
    depth = np.full((480, 640), 0.9, np.float32)
    try:
        estimates = [pipeline.process(Frame(k, k / 30, image, depth)) for k in range(5)]
        black = pipeline.process(Frame(5, 5 / 30, np.zeros_like(image), depth))
    finally:
        pipeline.close()
    assert all(e.tracking for e in estimates)
    assert abs(estimates[-1].position_m[2] - 0.9) < 0.01
    assert estimates[-1].landmarks_px is not None and estimates[-1].landmarks_px.shape == (21, 2)
    assert not black.tracking and black.landmarks_px is None
    assert np.allclose(black.position_m, estimates[-1].position_m)  # the last pose held
