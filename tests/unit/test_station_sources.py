"""Recording and replaying fakenect directories; bad recordings, specs and frames."""

from __future__ import annotations

import numpy as np
import pytest

from operator_station.config import StationConfig
from operator_station.pipeline import StationPipeline, to_message
from operator_station.cameras.recorder import Recorder, RecorderError
from operator_station.cameras.replay import ReplaySource
from operator_station.cameras.factory import open_source
from operator_station.cameras.base import EndOfStream, Frame, SourceError
from operator_station.sim.source import SyntheticSource
from shared import messages

CONFIG = StationConfig()
N_FRAMES = 6


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A short synthetic recording and the frames it was made from."""
    directory = tmp_path_factory.mktemp("rec") / "wave"
    source = SyntheticSource("wave", seed=1, t0_s=1_700_000_000.0)
    frames = [source.read() for _ in range(N_FRAMES)]
    recorder = Recorder(directory, CONFIG.camera)
    for frame in frames:
        recorder.write(frame)
    recorder.close()
    return directory, frames


def test_recording_replays_the_frames(recording):
    directory, frames = recording
    lines = (directory / "INDEX.txt").read_text().splitlines()
    assert len(lines) == 3 * N_FRAMES and lines[0].startswith("r-1700000000.000000-0.")
    assert (directory / lines[2]).stat().st_size == 12  # freenect_raw_tilt_state
    replay = ReplaySource(directory, CONFIG.camera, realtime=False)
    for original in frames:
        frame = replay.read()
        assert np.array_equal(frame.color_bgr, original.color_bgr)
        both = np.isfinite(frame.depth_m) & np.isfinite(original.depth_m)
        assert both.mean() > 0.95  # registration round trip leaves a few more holes at edges
        np.testing.assert_allclose(frame.depth_m[both], original.depth_m[both], rtol=1e-5)
        assert frame.t_capture_s == pytest.approx(original.t_capture_s, abs=1e-6)
        np.testing.assert_allclose(frame.truth.markers_m, original.truth.markers_m)
    with pytest.raises(EndOfStream):
        replay.read()


def test_replayed_frames_track(recording):
    directory, _ = recording
    source = open_source(f"replay:{directory}", CONFIG, realtime=False)
    pipeline = StationPipeline(CONFIG)
    estimates = [pipeline.process(source.read()) for _ in range(N_FRAMES)]
    assert all(e.tracking for e in estimates)
    messages.decode(to_message(estimates[-1], 0, 1.0).encode(), messages.HandSample)


def test_recorder_refuses_to_overwrite(recording):
    with pytest.raises(RecorderError, match="already holds a recording"):
        Recorder(recording[0], CONFIG.camera)


def _copy(recording, tmp_path):
    directory = tmp_path / "copy"
    directory.mkdir()
    for f in recording[0].iterdir():
        (directory / f.name).write_bytes(f.read_bytes())
    return directory


def _first(directory, kind: str):
    return directory / next(n for n in (directory / "INDEX.txt").read_text().splitlines() if n.startswith(kind))


BREAKAGES = {
    "no INDEX.txt": (lambda d: (d / "INDEX.txt").unlink(), "no INDEX.txt"),
    "broken INDEX.txt": (lambda d: (d / "INDEX.txt").write_text("r-1.0-0.ppm\nnot a file name\n"), ":2:"),
    "binary INDEX.txt": (lambda d: (d / "INDEX.txt").write_bytes(b"\xff\xfe\x00garbage"), "cannot read"),
    "empty INDEX.txt": (lambda d: (d / "INDEX.txt").write_text(""), "no colour"),
    "missing image": (lambda d: _first(d, "d-").unlink(), "missing"),
    "corrupt PPM": (lambda d: _first(d, "r-").write_bytes(b"JUNK" * 1000), "not a P6 dump"),
    "truncated PPM": (lambda d: _first(d, "r-").write_bytes(_first(d, "r-").read_bytes()[:5000]), "truncated"),
    "truncated PGM": (lambda d: _first(d, "d-").write_bytes(_first(d, "d-").read_bytes()[:-2]), "truncated"),
    "wrong size": (lambda d: _first(d, "r-").write_bytes(b"P6 320 240 255\n" + bytes(320 * 240 * 3)),
                   "320×240, expected 640×480"),
    "PGM header in PPM": (lambda d: _first(d, "r-").write_bytes(_first(d, "d-").read_bytes()), "not a P6 dump"),
}


@pytest.mark.parametrize("breakage", list(BREAKAGES))
def test_bad_recordings_give_clear_errors(recording, tmp_path, breakage):
    directory = _copy(recording, tmp_path)
    damage, message = BREAKAGES[breakage]
    damage(directory)
    with pytest.raises(SourceError, match=message):
        source = ReplaySource(directory, CONFIG.camera, realtime=False)
        for _ in range(N_FRAMES):
            source.read()


def test_bad_source_specs():
    for spec in ("", "camera", "synthetic:nope", "replay:", "kinect:1"):
        with pytest.raises(SourceError, match="synthetic:<scenario>|scenarios: wave, occlusion"):
            open_source(spec, CONFIG)
    with pytest.raises(SourceError, match="no such directory"):
        open_source("replay:/nonexistent/recording", CONFIG)


def test_bad_frames_do_not_crash_the_pipeline(recording):
    _, frames = recording
    good = frames[0]
    pipeline = StationPipeline(CONFIG)
    first = pipeline.process(good)
    assert first.tracking
    bad = [
        (Frame(1, good.t_capture_s + 0.1, good.color_bgr[:, :-1], good.depth_m), "colour image"),
        (Frame(2, good.t_capture_s + 0.2, good.color_bgr.astype(np.float32), good.depth_m), "colour image"),
        (Frame(3, good.t_capture_s + 0.3, good.color_bgr, good.depth_m[::2]), "depth image"),
        (Frame(4, good.t_capture_s + 0.4, good.color_bgr, np.zeros((480, 640), np.uint16)), "depth image"),
        (Frame(5, float("nan"), good.color_bgr, good.depth_m), "capture time"),
        (Frame(6, good.t_capture_s - 1.0, good.color_bgr, good.depth_m), "does not advance"),
        (Frame(7, good.t_capture_s + 0.5, None, None), "colour image"),
    ]
    for frame, message in bad:
        estimate = pipeline.process(frame)
        assert not estimate.tracking and message in estimate.error
        np.testing.assert_allclose(estimate.position_m, first.position_m)  # the last pose is held
        messages.decode(to_message(estimate, frame.index, 1.0).encode(), messages.HandSample)
    # all-invalid depth: the glove is seen but no marker has depth → tracking is lost
    no_depth = np.full_like(good.depth_m, np.nan)
    t = good.t_capture_s + 1.0
    estimates = [pipeline.process(Frame(10 + i, t + i / 30, good.color_bgr, no_depth)) for i in range(20)]
    assert not estimates[-1].tracking and not any(e.detected.any() for e in estimates)
    assert all(e.error is None for e in estimates)
