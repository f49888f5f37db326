"""The Intel RealSense path through the real librealsense (``pyrealsense2``), without a camera.

Frames of the synthetic glove are pushed through the SDK's ``software_device`` and written by its
``recorder`` (:class:`RealSenseRecorder`), then ``hmi-station --source realsense-file:`` plays the
file back through ``rs.config.enable_device_from_file`` and ``rs.align``; its estimates are checked
against the recording's ground truth, as the Kinect path is through fakenect.
"""

from __future__ import annotations

import json
import time

import cv2
import numpy as np
import pytest

# a test dependency (make test installs it, so CI runs these tests); without it: a skip that names it
pytest.importorskip("pyrealsense2", reason="pyrealsense2 is not installed (pip install -e '.[test]')")

from operator_station.cli import main
from operator_station.config import StationConfig
from operator_station.cameras.realsense import RealSenseRecorder, RealSenseSource, truth_path
from operator_station.sim.source import SyntheticSource
from shared.geometry import matrix_from_quat, rotation_angle_rad
from tests.support.realsense import record_glove, write_unreadable

N_FRAMES = 45  # 1.5 s of the wave scenario


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("realsense") / "wave.db3"
    source = SyntheticSource("wave", seed=6)
    recorder = RealSenseRecorder(path, StationConfig().camera)
    for _ in range(N_FRAMES):
        recorder.write(source.read())
    recorder.close()
    return path


def test_realsense_file_playback_matches_ground_truth(recording, tmp_path):
    out = tmp_path / "estimates.jsonl"
    assert main(["--source", f"realsense-file:{recording}", "--no-realtime", "--no-publish", "--no-view",
                 "--jsonl", str(out)]) == 0
    estimates = [json.loads(line) for line in out.read_text().splitlines()]
    truth = [json.loads(line) for line in truth_path(recording).read_text().splitlines()]
    assert len(estimates) == N_FRAMES == len(truth)
    assert [e["frame"] for e in estimates] == list(range(N_FRAMES)) and all(e["tracking"] for e in estimates)
    # every frame, in order, with its recorded capture time (the SDK keeps the millisecond stamps)
    assert np.allclose([e["t_capture_s"] for e in estimates], [t["t_capture_s"] for t in truth], atol=1e-3)
    pos_err = np.array([np.linalg.norm(np.subtract(e["position_m"], t["palm_position_m"]))
                        for e, t in zip(estimates, truth)])
    ang_err = [np.degrees(rotation_angle_rad(matrix_from_quat(e["orientation_wxyz"]), np.array(t["orientation"])))
               for e, t in zip(estimates, truth)]
    rmse_mm = 1e3 * float(np.sqrt(np.mean(pos_err**2)))
    print(f"palm RMSE {rmse_mm:.3f} mm over {N_FRAMES} frames")
    assert rmse_mm <= 3.0, f"palm RMSE {rmse_mm:.2f} mm"
    assert np.median(ang_err) < 3.0


def test_realsense_file_real_time_playback_is_paced_and_stamped_now(recording):
    source = RealSenseSource(path=recording, realtime=True)
    try:
        frames = [source.read() for _ in range(15)]
        now = time.time()
    finally:
        source.close()
    intr = source.intrinsics
    assert (intr.fx, intr.cx, intr.width, intr.height) == (525.0, 319.5, 640, 480)
    t = [f.t_capture_s for f in frames]
    assert 0.7 * 14 / 30 < t[-1] - t[0] < 2.0 * 14 / 30
    assert abs(t[-1] - now) < 1.0  # stamped with the wall clock, as if live
    depth = frames[0].depth_m
    assert depth.dtype == np.float32 and np.isnan(depth).any() and np.nanmax(depth) < 10.0
    # the recorded colour comes back bit for bit
    assert np.array_equal(frames[0].color_bgr, SyntheticSource("wave", seed=6).read().color_bgr)


def test_bad_realsense_files_exit_2_with_the_reason(recording, tmp_path, caplog):
    truncated, garbage = tmp_path / "truncated.db3", tmp_path / "garbage.db3"
    truncated.write_bytes(recording.read_bytes()[: recording.stat().st_size // 3])
    garbage.write_bytes(b"not a recording" * 100)
    for path, message in ((truncated, "malformed"), (garbage, "not a database"), (tmp_path / "none.db3", "no such file")):
        caplog.clear()
        assert main(["--source", f"realsense-file:{path}", "--no-publish", "--no-view", "--frames", "3"]) == 2
        assert f"realsense-file:{path}" in caplog.text and message in caplog.text, caplog.text


def test_no_camera_or_a_bad_record_path_exits_2(tmp_path, caplog):
    import pyrealsense2 as rs

    argv = ["--no-publish", "--no-view", "--frames", "1"]
    if len(rs.context().query_devices()) == 0:
        assert main(["--source", "realsense", *argv]) == 2
        assert "realsense: no RealSense device connected" in caplog.text
    else:  # a RealSense is plugged in: it must deliver a frame
        assert main(["--source", "realsense", *argv]) == 0
    caplog.clear()
    assert main(["--source", "realsense:0123456789", *argv]) == 2
    assert "realsense:0123456789: no RealSense" in caplog.text
    caplog.clear()
    assert main(["--source", "synthetic:wave", "--fast", *argv, "--record", str(tmp_path / "no" / "dir.db3")]) == 2
    assert "no such directory" in caplog.text


# --- recordings as a D435 and realsense-viewer make them (tests/support/realsense.py) ----------
SDK_FRAMES = 60  # 2 s of the wave scenario


@pytest.fixture(scope="module", params=[("rgb8", (640, 480), (640, 480)), ("bgr8", (640, 480), (640, 480)),
                                        ("rgb8", (1280, 720), (848, 480)), ("bgr8", (1280, 720), (848, 480))],
                ids=lambda p: f"{p[0]}-{p[1][0]}x{p[1][1]}-depth{p[2][0]}x{p[2][1]}")
def sdk_recording(request, tmp_path_factory):
    color_format, color_size, depth_size = request.param
    path = tmp_path_factory.mktemp("sdk") / f"{color_format}.db3"
    return record_glove(path, color_format, color_size, depth_size, SDK_FRAMES)


def test_sdk_recordings_of_any_colour_format_and_size_are_tracked(sdk_recording, tmp_path):
    out = tmp_path / "estimates.jsonl"
    assert main(["--source", f"realsense-file:{sdk_recording.path}", "--no-realtime", "--no-publish", "--no-view",
                 "--jsonl", str(out)]) == 0
    estimates = [json.loads(line) for line in out.read_text().splitlines()]
    assert [e["frame"] for e in estimates] == list(range(SDK_FRAMES))
    tracked = [e for e in estimates if e["tracking"]]
    # the glove's markers lie in its surface: no marker offset to allow for
    err_mm = [1e3 * np.linalg.norm(np.subtract(e["position_m"], sdk_recording.palm_m[e["frame"]])) for e in tracked]
    print(f"{sdk_recording.path.name}: {len(tracked)} / {SDK_FRAMES} tracked, palm median {np.median(err_mm):.2f} mm")
    assert len(tracked) >= 0.95 * SDK_FRAMES
    assert np.median(err_mm) <= 3.0


def test_a_large_colour_stream_is_scaled_to_the_working_size_with_its_intrinsics(sdk_recording):
    source = RealSenseSource(path=sdk_recording.path, realtime=False)
    try:
        frame = source.read()
    finally:
        source.close()
    intr = source.intrinsics
    assert frame.color_bgr.shape == (480, 640, 3) and frame.depth_m.shape == (480, 640)
    assert (intr.width, intr.height) == (640, 480)
    if sdk_recording.first_bgr.shape[:2] == (480, 640):  # nothing to scale: the colour comes back bit for bit
        assert np.array_equal(frame.color_bgr, sdk_recording.first_bgr)
        assert intr.fx == 615.0 and intr.cx == 319.5
    else:  # 1280 × 720 → 640 × 360, 60 rows above and below without colour or depth
        assert intr.fx == pytest.approx(455.0) and intr.cy == pytest.approx(239.5)
        assert not frame.color_bgr[:60].any() and not frame.color_bgr[420:].any()
        assert np.isnan(frame.depth_m[:60]).all() and np.isnan(frame.depth_m[420:]).all()
        assert np.isfinite(frame.depth_m[60:420]).mean() > 0.9
        half = cv2.resize(sdk_recording.first_bgr, (640, 360), interpolation=cv2.INTER_LINEAR)
        assert np.array_equal(frame.color_bgr[60:420], half)


@pytest.mark.parametrize("color_format", ["rgba8", "bgra8", "yuyv"])
def test_every_readable_colour_format_comes_back_as_bgr(color_format, tmp_path):
    recorded = record_glove(tmp_path / f"{color_format}.db3", color_format, (640, 480), (640, 480), 2)
    source = RealSenseSource(path=recorded.path, realtime=False)
    try:
        bgr = source.read().color_bgr
    finally:
        source.close()
    diff = np.abs(bgr.astype(int) - recorded.first_bgr)
    if color_format == "yuyv":  # 4:2:2 chroma: colour is halved across, edges blur a little
        assert np.median(diff) <= 2 and np.percentile(diff, 99) <= 40
    else:
        assert not diff.any()


def test_a_colour_format_the_station_cannot_read_is_refused_by_name(tmp_path, caplog):
    path = write_unreadable(tmp_path / "raw16.db3", "raw16")
    assert main(["--source", f"realsense-file:{path}", "--no-realtime", "--no-publish", "--no-view"]) == 2
    assert f"realsense-file:{path}: the colour stream's format is raw16" in caplog.text, caplog.text
