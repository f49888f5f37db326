"""Colour calibration (``operator_station.calibration``, ``hmi-station --calibrate``) on rendered gloves.

A glove of other colours than the defaults' (green, an orange palm marker, purple tips) under the
sensor model's lighting (``kinect_model``: drift, switched lights, colour temperature, highlights,
noise — its parameters fixed, from the literature): the default thresholds find nothing; the
thresholds learnt from the first 3 s track the rest. Captures that cannot give thresholds are
refused with the reason, and nothing is written.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from operator_station.calibration import CalibrationError, calibrate, calibration_box, mask_image, write_config
from operator_station.cameras.recorder import Recorder
from operator_station.cameras.truth import GloveState
from operator_station.cli import DEFAULT_CONFIG, main
from operator_station.config import StationConfig
from operator_station.pipeline import StationPipeline
from operator_station.sim.glove import NEUTRAL_ORIENTATION, GlovePalette
from operator_station.sim.source import SyntheticSource
from shared import config as shared_config

#: BGR of sRGB green (40, 170, 60), orange (235, 120, 30) and purple (130, 40, 160): hues 64, 13, 142
GREEN_GLOVE = GlovePalette(glove=(60.0, 170.0, 40.0), palm=(30.0, 120.0, 235.0), tips=(160.0, 40.0, 130.0))
CAPTURE_FRAMES = 90  # 3 s
TOTAL_FRAMES = 450   # 15 s: the lights switch every 6–12 s and drift over 9 s
PALM_RMSE_BOUND_MM = 3.0  # the synthetic benchmark's bound (hmi-bench tracking: pf_hand_position_rmse_le_3mm)


@pytest.fixture(scope="module")
def green_glove():
    source = SyntheticSource("wave", seed=1, palette=GREEN_GLOVE)
    return [source.read() for _ in range(TOTAL_FRAMES)]


def _track(config: StationConfig, frames) -> tuple[float, float]:
    """(fraction of frames tracked, palm RMSE in mm over them)."""
    pipeline = StationPipeline(config)
    errors = []
    for frame in frames:
        estimate = pipeline.process(frame)
        if estimate.tracking:
            errors.append(np.linalg.norm(estimate.position_m - frame.truth.markers_m[0]))
    rmse_mm = 1e3 * float(np.sqrt(np.mean(np.square(errors)))) if errors else float("nan")
    return len(errors) / len(frames), rmse_mm


def test_a_glove_of_other_colours_is_tracked_after_calibration(green_glove, tmp_path):
    config = StationConfig()
    rest = green_glove[CAPTURE_FRAMES:]
    assert _track(config, rest)[0] == 0.0  # the defaults look for a yellow glove
    calibration = calibrate(green_glove[:CAPTURE_FRAMES], config)
    tracked, rmse_mm = _track(calibration.apply(config), rest)
    print(f"calibrated: {100 * tracked:.1f} % of {len(rest)} frames tracked, palm RMSE {rmse_mm:.2f} mm")
    assert tracked >= 0.95
    assert rmse_mm <= PALM_RMSE_BOUND_MM
    # the station TOML written with them loads, with every other setting of the base file kept
    out = tmp_path / "green.toml"
    write_config(calibration, out, DEFAULT_CONFIG, "synthetic")
    loaded = shared_config.load(StationConfig, out)
    base = shared_config.load(StationConfig, DEFAULT_CONFIG)
    assert (loaded.tracker.glove, loaded.markers.palm, loaded.markers.tips) == (calibration.glove, calibration.palm,
                                                                                calibration.tips)
    assert loaded.filter == base.filter and loaded.camera == base.camera
    assert "smallest glove (pixels)" in out.read_text()  # the base file's comments kept
    masks = mask_image(calibration, config)
    assert masks.shape == (960, 1280, 3) and masks[480:, :640].any()  # the glove's mask picks something


def _held(x_m: float, y_m: float = 0.0, z_m: float = 1.1):
    """A pose input: the open hand held still at (x, y, z) in the camera frame, facing it."""
    return lambda t_s: GloveState(np.array([x_m, y_m, z_m]), NEUTRAL_ORIENTATION, 0.085)


def _frames(pose_input, palette=GREEN_GLOVE, n=30):
    source = SyntheticSource("wave", seed=2, pose_input=pose_input, palette=palette)
    return [source.read() for _ in range(n)]


def test_a_capture_of_the_hand_at_rest_in_the_box_calibrates():
    calibration = calibrate(_frames(_held(0.0)), StationConfig())
    assert calibration.frames_used == 30 and calibration.detected_fraction >= 0.8
    (lo, hi), = calibration.glove.hue_ranges
    assert lo <= 64 <= hi and not lo <= 13 <= hi  # green, not orange


@pytest.mark.parametrize("capture, reason", [
    (lambda: _frames(_held(-0.445)), "out of the box"),  # the glove across the box's left edge
    (lambda: _frames(_held(0.0, z_m=-1.0)), "no saturated colour in the box"),  # behind the camera: not in view
    (lambda: _frames(_held(0.0), GlovePalette((60.0, 170.0, 40.0), (60.0, 170.0, 40.0), (60.0, 170.0, 40.0))),
     "0 marker colour(s) distinct from the glove's"),
    (lambda: _frames(_held(0.0), GlovePalette((60.0, 170.0, 40.0), (30.0, 120.0, 235.0), (60.0, 170.0, 40.0))),
     "1 marker colour(s) distinct from the glove's"),
    (lambda: [], "no frames"),
], ids=["out-of-box", "no-glove", "no-markers", "one-marker-colour", "nothing"])
def test_bad_captures_are_refused_with_the_reason(capture, reason):
    with pytest.raises(CalibrationError, match=reason.replace("(", r"\(").replace(")", r"\)")):
        calibrate(capture(), StationConfig())


def test_hmi_station_calibrate_writes_a_config_that_loads(tmp_path):
    out = tmp_path / "glove.toml"
    assert main(["--source", "synthetic:wave", "--calibrate", str(out), "--duration", "2", "--fast",
                 "--no-publish", "--no-view"]) == 0
    loaded = shared_config.load(StationConfig, out)
    (lo, hi), = loaded.tracker.glove.hue_ranges
    assert lo <= 25 <= hi  # the rendered yellow glove
    assert (tmp_path / "glove.masks.png").stat().st_size > 0
    assert main(["--source", "synthetic:wave", "--config", str(out), "--duration", "2", "--fast",
                 "--no-publish", "--no-view", "--jsonl", str(tmp_path / "e.jsonl")]) == 0
    estimates = [json.loads(line) for line in (tmp_path / "e.jsonl").read_text().splitlines()]
    assert sum(e["tracking"] for e in estimates) >= 0.95 * len(estimates)


def test_hmi_station_refuses_a_bad_capture_and_writes_nothing(tmp_path, caplog):
    recording = tmp_path / "out-of-box"
    recorder = Recorder(recording, StationConfig().camera)
    for frame in _frames(_held(-0.445), n=10):
        recorder.write(frame)
    recorder.close()
    out = tmp_path / "glove.toml"
    assert main(["--source", f"replay:{recording}", "--calibrate", str(out), "--fast", "--no-publish",
                 "--no-view"]) == 2
    assert "calibration refused" in caplog.text and "out of the box" in caplog.text, caplog.text
    assert not out.exists() and not (tmp_path / "glove.masks.png").exists()
    out.write_text("# mine\n")
    caplog.clear()
    assert main(["--source", "synthetic:wave", "--calibrate", str(out), "--duration", "1", "--fast",
                 "--no-publish", "--no-view"]) == 2
    assert "already exists" in caplog.text and out.read_text() == "# mine\n"


def test_the_box_is_the_middle_of_the_image():
    assert calibration_box(StationConfig().camera.color) == (107, 40, 533, 440)


def test_a_stream_without_the_glove_colour_says_so(tmp_path, caplog):
    wrong = tmp_path / "wrong.toml"  # thresholds for a glove the rendered scene does not have
    wrong.write_text("[tracker.glove]\nhue_ranges = [[150, 160]]\n")
    assert main(["--source", "synthetic:wave", "--config", str(wrong), "--duration", "4", "--fast",
                 "--no-publish", "--no-view"]) == 0
    assert "no glove colour seen in 90 frames: check the colour format and lighting" in caplog.text, caplog.text
    caplog.clear()
    assert main(["--source", "synthetic:wave", "--duration", "4", "--fast", "--no-publish", "--no-view"]) == 0
    assert "no glove colour seen" not in caplog.text
