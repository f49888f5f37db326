"""``hmi-site`` as a real process: bad arguments, and loopback integration through a real router.

The loopback test runs a real ``hmi-router`` subprocess, a real ``hmi-site`` subprocess and a
scripted station (this file run as a script: real HandSamples over Zenoh, with the station's
liveliness token), and reads the site's RobotState telemetry over Zenoh.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from experiment.processes import Process
from robot_site.cli import main as site_main
from robot_site.config import AMTConfig
from shared import keys, messages, session
from tests.support.site import StateLog

ROBOT = "loop0"
#: this module run as the station (``python -m`` from the repository, where ``tests.support`` imports)
STATION = (sys.executable, "-m", "tests.process.test_site_loopback")
ROOT = Path(__file__).resolve().parents[2]
RATE_HZ = 30.0
STILL_S = 1.5
#: scripted hand moves (console frame, m) and their durations (s), after STILL_S at rest
MOVES = [((0.03, -0.02, -0.04), 1.0), ((-0.02, 0.01, 0.015), 0.6)]
SETTLE_S = 1.2


def hand_path(t: float) -> np.ndarray:
    """Palm position at ``t`` s after the start: still, the MOVES one after another, still."""
    p, t = np.array([0.0, 0.0, 0.8]), t - STILL_S
    for delta, duration in MOVES:
        p = p + np.asarray(delta) * min(max(t / duration, 0.0), 1.0)
        t -= duration
    return p


def publish(argv: list[str]) -> int:
    """The scripted station: HandSamples of :func:`hand_path` at RATE_HZ until killed.

    Each sample is the path at the time it is stamped, as a camera's frame is: a stall of this
    process on a loaded host is then a gap in the stream (the site bridges it, or holds after
    ``link.timeout_s``), not a burst of old positions with new stamps, which reads as a jump."""
    p = argparse.ArgumentParser()
    session.add_arguments(p)
    p.add_argument("--robot", default=ROBOT)
    args = p.parse_args(argv)
    zs = session.open_session(session.settings_from_args(args))
    token = zs.liveliness().declare_token(keys.alive(args.robot, "station"))
    pub = session.declare_publisher(zs, keys.hand(args.robot), messages.HandSample)
    print(json.dumps({"ready": True}), flush=True)
    start = time.monotonic()
    for k in range(10**9):
        now = time.time()
        palm = tuple(hand_path(time.monotonic() - start).tolist())
        pub.put(messages.HandSample(
            seq=k, t=now, t_capture=now, frame=k, tracking=True, position_m=palm,
            orientation_wxyz=(1.0, 0.0, 0.0, 0.0), grip_closed=False, aperture_m=0.08,
            markers_m=(palm, palm, palm)).encode())
        time.sleep(max(0.0, start + (k + 1) / RATE_HZ - time.monotonic()))
    token.undeclare()
    return 0


# -- CLI errors ---------------------------------------------------------------------------------
@pytest.mark.parametrize("argv, message", [
    (["--model", "nosuch"], "unknown robot 'nosuch'"),
    (["--robot", "bad/id"], "invalid robot id"),
    (["--connect", "127.0.0.1:7447"], "expected <proto>/<address>"),
    (["--config", "{toml}"], "unknown key 'control.speed'"),
    (["--config", "{missing}"], "no such file"),
    (["--config", "{missing_json5}"], "no such Zenoh config file"),  # a .json5 --config is Zenoh's
])
def test_cli_bad_configuration_exits_2_with_a_clear_message(tmp_path, caplog, argv, message):
    toml = tmp_path / "site.toml"
    toml.write_text("[control]\nspeed = 3\n")
    argv = [a.format(toml=toml, missing=tmp_path / "missing.toml", missing_json5=tmp_path / "zenoh.json5")
            for a in argv]
    assert site_main(argv) == 2
    assert message in caplog.text


@pytest.mark.parametrize("argv", [["--rate", "fast"], ["--mapping", "mirror"], ["--config", "site.yaml"],
                                  ["--duration", "-1"]])
def test_cli_bad_arguments_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        site_main(argv)
    assert exc.value.code == 2
    assert "hmi-site: error" in capsys.readouterr().err


# -- loopback ---------------------------------------------------------------------------------
@pytest.mark.slow
def test_site_follows_a_hand_over_zenoh_and_holds_when_the_station_dies(router_endpoint, tmp_path):
    site = Process("hmi-site", ["--connect", router_endpoint, "--robot", ROBOT, "--mapping", "direct",
                                "--duration", "60", "--jsonl", str(tmp_path / "telemetry.jsonl")],
                   log_file=tmp_path / "site.log")
    zs = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    log = StateLog(zs, ROBOT)
    station = None
    try:
        site.start()
        assert log.wait_for(lambda s: True, 30.0) is not None, (tmp_path / "site.log").read_text()
        junk = session.declare_publisher(zs, keys.hand(ROBOT), messages.HandSample)
        deadline = time.monotonic() + 10.0  # until the route to the site's subscriber is known: a
        while not junk.matching_status.matching and time.monotonic() < deadline:  # put before that
            time.sleep(0.01)  # may be dropped at this end on a slow machine
        for payload in (b"not msgpack", b"\x81\xa1v\x92\x01\x00", messages.EStop(
                seq=1, t=time.time(), engage=True, source="test").encode()):
            junk.put(payload)  # garbage, a map without fields, a wrong type: dropped and counted
            time.sleep(1.0 / RATE_HZ)  # at the camera's rate: the router's cap passes one in 20 ms
        station = subprocess.Popen([*STATION, "--connect", router_endpoint, "--robot", ROBOT],
                                   stdout=subprocess.PIPE, text=True, start_new_session=True, cwd=ROOT)
        assert json.loads(station.stdout.readline()) == {"ready": True}
        t_ready = time.time()
        tracking = log.wait_for(lambda s: s.mode == "TRACK", 10.0)
        assert tracking is not None and tracking.t < t_ready + STILL_S, "site did not track before the move"
        start = np.array(tracking.ee_position_m)
        t_still = t_ready + STILL_S + sum(d for _, d in MOVES) + SETTLE_S
        assert log.wait_for(lambda s: s.t > t_still + 0.3, 10.0) is not None
        settled = log.between(t_still, t_still + 0.3)
        assert settled and all(s.mode == "TRACK" for s in settled)
        end = np.mean([s.ee_position_m for s in settled], axis=0)
        # direct mapping: the TCP moves by the hand's displacement rotated into the base frame
        expected = np.asarray(AMTConfig().console_to_base) @ (hand_path(1e9) - hand_path(0.0))
        error_mm = np.linalg.norm(end - start - expected) * 1e3
        assert error_mm <= 1.0, f"steady-state error {error_mm:.3f} mm (moved {end - start}, expected {expected})"
        last = settled[-1]
        assert last.rejected == 3 and last.hand_latency_s is not None and last.hand_age_s < 0.2
        # E-stop over Zenoh: latched while the station streams on, released back to tracking
        estop = session.declare_publisher(zs, keys.estop(ROBOT), messages.EStop)
        estop.put(messages.EStop(seq=1, t=time.time(), engage=True, source="test", reason="drill").encode())
        stopped = log.wait_for(lambda s: s.mode == "ESTOP", 2.0)
        assert stopped is not None and "drill" in stopped.reason
        assert log.wait_for(lambda s: s.t > stopped.t + 0.3, 2.0).mode == "ESTOP"
        estop.put(messages.EStop(seq=2, t=time.time(), engage=False, source="test").encode())
        resumed = log.wait_for(lambda s: s.t > stopped.t and s.mode == "TRACK", 2.0)
        assert resumed is not None
        # an engage stamped 5 s ago (a late link, a clock that is off) still stops the arm; a
        # release as late does not release it, a fresh one does
        estop.put(messages.EStop(seq=3, t=time.time() - 5.0, engage=True, source="test", reason="late").encode())
        late = log.wait_for(lambda s: s.t > resumed.t and s.mode == "ESTOP", 2.0)
        assert late is not None and "late" in late.reason
        estop.put(messages.EStop(seq=4, t=time.time() - 5.0, engage=False, source="test").encode())
        assert log.wait_for(lambda s: s.t > late.t + 0.3, 2.0).mode == "ESTOP"
        estop.put(messages.EStop(seq=5, t=time.time(), engage=False, source="test").encode())
        assert log.wait_for(lambda s: s.t > late.t and s.mode == "TRACK", 2.0) is not None
        # the station dies: HOLD within 200 ms
        t_kill = time.time()
        station.kill()
        hold = log.wait_for(lambda s: s.t > t_kill and s.mode == "HOLD", 5.0)
        assert hold is not None, "site did not hold after the station died"
        assert hold.t - t_kill <= 0.2, f"HOLD {1e3 * (hold.t - t_kill):.0f} ms after the station died"
        print(f"steady-state error {error_mm:.4f} mm; HOLD {1e3 * (hold.t - t_kill):.1f} ms after the kill "
              f"({hold.reason}); hand latency {1e3 * last.hand_latency_s:.2f} ms")
    finally:
        if station is not None:
            station.kill()
            station.wait()
        rc = site.stop()
        log.sub.undeclare()
        zs.close()
    assert rc == 0, (tmp_path / "site.log").read_text()
    lines = (tmp_path / "telemetry.jsonl").read_text().splitlines()
    assert len(lines) > 100 and {"state", "scene"} <= set(json.loads(lines[-1]))
    assert not math.isnan(json.loads(lines[-1])["state"]["ee_position_m"][0])


if __name__ == "__main__":
    sys.exit(publish(sys.argv[1:]))
