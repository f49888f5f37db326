"""The real libfreenect driver path, replaying a recording through libfreenect's fakenect.

A synthetic sequence is recorded with the station's recorder, then ``hmi-station --source
kinect`` runs in a subprocess with ``LD_LIBRARY_PATH=<libdir>/fakenect FAKENECT_PATH=<dir>``
(the variables must be set before the library loads) and its estimates are checked against
the recording's ground truth.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from operator_station.cameras import kinect
from operator_station.config import StationConfig
from operator_station.cameras.recorder import Recorder
from operator_station.cameras.base import SourceError
from operator_station.sim.source import SyntheticSource
from shared.geometry import matrix_from_quat, rotation_angle_rad

FAKENECT_DIR = Path("/usr/lib/x86_64-linux-gnu/fakenect")
needs_fakenect = pytest.mark.skipif(not (FAKENECT_DIR / "libfreenect.so.0.5").exists(),
                                    reason="libfreenect0.5 (with fakenect) is not installed")
N_FRAMES = 36


def _station(args: list[str], env: dict[str, str], timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", "import sys; from operator_station.cli import main; sys.exit(main())",
                           "--no-view", *args],
                          env={**os.environ, **env}, capture_output=True, text=True, timeout=timeout_s)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    directory = tmp_path_factory.mktemp("fakenect") / "wave"
    source = SyntheticSource("wave", seed=6)
    recorder = Recorder(directory, StationConfig().camera)
    for _ in range(N_FRAMES):
        recorder.write(source.read())
    recorder.close()
    return directory


@needs_fakenect
def test_kinect_source_through_fakenect_matches_ground_truth(recording, tmp_path):
    out = tmp_path / "estimates.jsonl"
    result = _station(["--source", "kinect", "--no-publish", "--jsonl", str(out), "--frames", str(N_FRAMES)],
                      {"LD_LIBRARY_PATH": str(FAKENECT_DIR), "FAKENECT_PATH": str(recording)})
    assert result.returncode == 0, result.stderr
    assert "using fakenect" in result.stderr
    estimates = [json.loads(line) for line in out.read_text().splitlines()]
    truth = [json.loads(line) for line in (recording / "truth.jsonl").read_text().splitlines()]
    assert len(estimates) == N_FRAMES == len(truth)
    assert all(e["tracking"] for e in estimates)
    pos_err = [np.linalg.norm(np.subtract(e["position_m"], t["palm_position_m"])) for e, t in zip(estimates, truth)]
    ang_err = [np.degrees(rotation_angle_rad(matrix_from_quat(e["orientation_wxyz"]), np.array(t["orientation"])))
               for e, t in zip(estimates, truth)]
    marker_err = [np.linalg.norm(np.subtract(e["markers_m"], t["markers_m"]), axis=1) for e, t in zip(estimates, truth)]
    assert np.median(pos_err) < 0.003 and max(pos_err) < 0.010
    assert np.median(ang_err) < 3.0 and np.max(marker_err) < 0.015
    # the frames are paced by the recorded times (30 fps): not delivered faster (how much slower a
    # loaded machine delivers them is the station benchmark's business, not this test's)
    t = [e["t_capture_s"] for e in estimates]
    assert t == sorted(t) and t[-1] - t[0] > 0.7 * (N_FRAMES - 1) / 30


@needs_fakenect
def test_fakenect_with_a_bad_recording_is_a_clear_error(recording, tmp_path):
    env = {"LD_LIBRARY_PATH": str(FAKENECT_DIR)}
    result = _station(["--source", "kinect", "--no-publish", "--frames", "3"], env)
    assert result.returncode == 2 and "FAKENECT_PATH is not set" in result.stderr
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "INDEX.txt").write_text("r-1.0-0.ppm\nd-1.0-0.pgm\n")
    result = _station(["--source", "kinect", "--no-publish", "--frames", "3"], {**env, "FAKENECT_PATH": str(broken)})
    assert result.returncode == 2 and "2 listed files missing" in result.stderr


def test_missing_library_or_device_is_a_clear_error():
    with pytest.raises(SourceError, match="apt-get install libfreenect0.5"):
        kinect.load_library("libfreenect-does-not-exist.so.0")
    if not FAKENECT_DIR.exists():
        pytest.skip("libfreenect0.5 is not installed")
    try:
        source = kinect.KinectSource(StationConfig().camera)
    except SourceError as exc:
        assert "no Kinect found" in str(exc) or "freenect_init failed" in str(exc)
    else:  # a Kinect is plugged in: it must deliver a frame
        try:
            assert source.read().color_bgr.shape == (480, 640, 3)
        finally:
            source.close()
