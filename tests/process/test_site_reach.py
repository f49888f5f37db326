"""A velocity mapping keeps the whole of a brisk reach: ``hmi-site`` as a real process, a real
router, and a scripted station (this file run as a script) sending a minimum-jerk reach of
0.2 m at 30 Hz with jittered sample timing, as a plain client written from docs/protocol.md.

The TCP must end K × 0.2 m along the expected axis (± 1 mm), within 1 mm of that axis, within
:data:`SETTLE_S` of the hand stopping, and never pass its final position by more than 1 mm.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from experiment.processes import Process
from robot_site.config import AMTConfig
from shared import keys, messages, session
from tests.support.site import StateLog

ROBOT = "loop0"
#: this module run as the station (``python -m`` from the repository, where ``tests.support`` imports)
STATION = (sys.executable, "-m", "tests.process.test_site_reach")
ROOT = Path(__file__).resolve().parents[2]
RATE_HZ = 30.0
#: sample times are jittered by up to this much either way (s)
JITTER_S = 0.012
STILL_S = 1.5
AMPLITUDE_M = 0.2
#: the TCP is within 1 mm of its final position this long after the hand stopped (s): the arm
#: trails a 1 m/s reach by up to ~0.2 m (0.3 m at K = 1.5), which it closes braking toward a
#: point at most ``ik.max_error_m`` ahead, then with the pose loop's time constant 1/k_p = 0.2 s;
#: 1.0–1.5 s on the simulated clock, the rest is room for a loaded machine
SETTLE_S = 2.5
AFTER_S = 3.0


def minimum_jerk(s: float) -> float:
    """Flash & Hogan (1985): the position fraction 10s³ − 15s⁴ + 6s⁵ at time fraction s."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10.0 + s * (6.0 * s - 15.0))


def move_duration_s(peak_m_s: float) -> float:
    """The minimum-jerk move's duration for its peak speed: 1.875 A / v_peak."""
    return 1.875 * AMPLITUDE_M / peak_m_s


def hand_path(t: float, peak_m_s: float, direction) -> np.ndarray:
    """Palm position (console frame, m) ``t`` s after the start: still, the reach, still."""
    s = (t - STILL_S) / move_duration_s(peak_m_s)
    return np.array([0.0, 0.0, 0.8]) + AMPLITUDE_M * minimum_jerk(s) * np.asarray(direction, float)


def publish(argv: list[str]) -> int:
    """The scripted station: HandSamples of :func:`hand_path`, captured at jittered times."""
    p = argparse.ArgumentParser()
    session.add_arguments(p)
    p.add_argument("--robot", default=ROBOT)
    p.add_argument("--peak", type=float, required=True)
    p.add_argument("--direction", type=float, nargs=3, required=True)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    rng = np.random.default_rng(args.seed)
    zs = session.open_session(session.settings_from_args(args))
    token = zs.liveliness().declare_token(keys.alive(args.robot, "station"))
    pub = session.declare_publisher(zs, keys.hand(args.robot), messages.HandSample)
    print(json.dumps({"ready": True, "t": time.time()}), flush=True)
    start = time.time()
    for k in range(10**9):
        time.sleep(max(0.0, start + k / RATE_HZ + rng.uniform(-JITTER_S, JITTER_S) - time.time()))
        now = time.time()
        palm = tuple(hand_path(now - start, args.peak, args.direction).tolist())
        pub.put(messages.HandSample(
            seq=k, t=now, t_capture=now, frame=k, tracking=True, position_m=palm,
            orientation_wxyz=(1.0, 0.0, 0.0, 0.0), grip_closed=False, aperture_m=0.08,
            markers_m=(palm, palm, palm)).encode())
    token.undeclare()
    return 0


@pytest.mark.slow
@pytest.mark.parametrize("mapping, scale, peak_m_s, direction", [
    # image-down: base -x, toward the base (0.2 m away from it the GRB3016's tool-down wrist is
    # singular, condition number 32 > 30: the singularity slow-down stops the arm short of it)
    ("direct", 1.0, 0.45, (0.0, 1.0, 0.0)),
    ("direct", 1.0, 1.0, (0.0, 1.0, 0.0)),
    ("amt", 1.5, 1.0, (-1.0, 0.0, 0.0)),      # image-left: base +y, K = 1.5 throughout
])
def test_a_brisk_reach_arrives_whole(router_endpoint, tmp_path, mapping, scale, peak_m_s, direction):
    config = tmp_path / "site.toml"
    config.write_text(f"[amt]\nscale_fine = {scale}\nscale_coarse = {scale}\nscale_neutral = {scale}\n")
    site = Process("hmi-site", ["--connect", router_endpoint, "--robot", ROBOT, "--mapping", mapping,
                                "--config", str(config), "--duration", "60"], log_file=tmp_path / "site.log")
    zs = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    log = StateLog(zs, ROBOT)
    station = None
    try:
        site.start()
        assert log.wait_for(lambda s: True, 30.0) is not None, (tmp_path / "site.log").read_text()
        station = subprocess.Popen(
            [*STATION, "--connect", router_endpoint, "--robot", ROBOT, "--peak", str(peak_m_s),
             "--direction", *map(str, direction)], stdout=subprocess.PIPE, text=True, start_new_session=True, cwd=ROOT)
        t_start = json.loads(station.stdout.readline())["t"]
        t_move, t_stop = t_start + STILL_S, t_start + STILL_S + move_duration_s(peak_m_s)
        assert log.wait_for(lambda s: s.t > t_stop + AFTER_S, 30.0) is not None
        states = log.between(t_move - 0.3, t_stop + AFTER_S)
        assert all(s.mode == "TRACK" for s in states), {s.mode for s in states}
        before = [s for s in states if s.t < t_move]
        assert before, "no telemetry before the move"
        start = np.array(before[-1].ee_position_m)
        t = np.array([s.t for s in states])
        moved = np.array([s.ee_position_m for s in states]) - start
    finally:
        if station is not None:
            station.kill()
            station.wait()
        rc = site.stop()
        log.sub.undeclare()
        zs.close()
    assert rc == 0, (tmp_path / "site.log").read_text()
    axis = np.asarray(AMTConfig().console_to_base) @ np.asarray(direction)
    along = moved @ axis
    off = np.linalg.norm(moved - np.outer(along, axis), axis=1)
    final = along[-1]
    away = np.nonzero(np.abs(along - final) > 1e-3)[0]
    settled_s = t[away[-1] + 1] - t_stop if len(away) else 0.0
    report = (f"{mapping} K={scale} peak {peak_m_s} m/s: {final * 1e3:.2f} mm along, {off[-1] * 1e3:.2f} mm off the "
              f"axis, overshoot {(along.max() - final) * 1e3:.2f} mm, within 1 mm {settled_s:.2f} s after the hand "
              "stopped")
    print(report)
    assert abs(final - scale * AMPLITUDE_M) <= 1e-3, report
    assert off[-1] <= 1e-3, report
    assert along.max() - final <= 1e-3, report
    assert settled_s <= SETTLE_S, report
    assert np.ptp(along[t > t_stop + SETTLE_S]) <= 1e-3, report  # and it stays there


if __name__ == "__main__":
    sys.exit(publish(sys.argv[1:]))
