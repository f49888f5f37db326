"""A real-hand video through the real ``hmi-station --tracker hands``, a real router and a real
``hmi-site`` (the simulated arm): the site tracks (TRACK) while a hand is seen, holds (HOLD) while
none is, and where the hand jumps (the next photograph) every command stays within the arm's limits."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

from experiment.bench.hand_video import photo_video
from experiment.processes import Process
from robot_site.kinematics.loader import load_robot
from shared import session
from shared.messages import Mode
from tests.support.site import StateLog

PHOTOS = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "hands"
if not PHOTOS.is_dir():
    pytest.skip(f"the real hand photographs are not at {PHOTOS} (../shared/data/hands/ beside the repository)",
                allow_module_level=True)

ROBOT = "handsarm"
ROBOT_MODEL = "grb3016"  # hmi-site's default model
HOLD_FRAMES = 20
SETTLE_S = 0.3  # the site's resume (3 fresh samples) and the link's latency after a change


def runs(records: list[dict]) -> list[tuple[bool, float, float]]:
    """(tracking, first, last capture time) of each run of equal ``tracking`` in the station's records."""
    out = []
    for r in records:
        if out and out[-1][0] == r["tracking"]:
            out[-1] = (out[-1][0], out[-1][1], r["t_capture_s"])
        else:
            out.append((r["tracking"], r["t_capture_s"], r["t_capture_s"]))
    return out


@pytest.mark.slow
def test_the_site_tracks_a_seen_hand_holds_without_one_and_stays_within_limits(router_endpoint, tmp_path):
    photo_video(PHOTOS, tmp_path / "photos.mp4", HOLD_FRAMES)
    site = Process("hmi-site", ["--connect", router_endpoint, "--robot", ROBOT, "--duration", "60",
                                "--no-camera-stream"], log_file=tmp_path / "site.log")
    station = Process("hmi-station", ["--connect", router_endpoint, "--robot", ROBOT, "--tracker", "hands",
                                      "--source", f"video:{tmp_path / 'photos.mp4'}", "--no-view",
                                      "--jsonl", str(tmp_path / "station.jsonl")], log_file=tmp_path / "station.log")
    zs = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    telemetry = StateLog(zs, ROBOT)
    try:
        site.start()
        assert telemetry.wait_for(lambda s: True, 30.0), (tmp_path / "site.log").read_text()
        station.start()
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and station.alive():
            time.sleep(0.2)
        assert station.stop() == 0, (tmp_path / "station.log").read_text()[-3000:]
    finally:
        station.stop()
        rc = site.stop()
        telemetry.sub.undeclare()
        zs.close()
    site_log = (tmp_path / "site.log").read_text()
    assert rc == 0, site_log[-3000:]
    records = [json.loads(line) for line in (tmp_path / "station.jsonl").read_text().splitlines()]
    frames = [r["frame"] for r in records]  # real time: a frame the station was too busy for is skipped
    assert frames == sorted(set(frames)) and frames[-1] >= 20 * HOLD_FRAMES - 3
    states = telemetry.states
    t = np.array([s.t for s in states])
    modes = np.array([s.mode for s in states])
    assert Mode.FAULT not in set(modes), site_log[-3000:]
    # through every jump: no command outside the arm's limits, and the arm within them
    assert states[-1].violations == 0
    model = load_robot(ROBOT_MODEL)
    q, dq = np.array([s.q_rad for s in states]), np.array([s.dq_rad_s for s in states])
    assert np.all(q >= model.q_min - 1e-9) and np.all(q <= model.q_max + 1e-9)
    assert np.all(np.abs(dq) <= model.dq_max + 1e-9)
    judged = {True: [], False: []}
    for tracking, first, last in runs(records):
        if last - first < 0.4:
            continue  # too short to judge past the settling time
        during = modes[(t > first + SETTLE_S) & (t <= last)]
        judged[tracking].append(float(np.mean(during == (Mode.TRACK if tracking else Mode.HOLD))))
    assert judged[True] and judged[False], runs(records)  # a photograph without a hand is in the video
    assert min(judged[False]) == 1.0, judged  # HOLD throughout while no hand is seen
    # TRACK most of the time in most runs of seen frames (a station starved by the host's load skips frames,
    # as a camera, and a gap longer than the link's timeout is a HOLD until 3 fresh samples)
    assert np.median(judged[True]) >= 0.9, judged
