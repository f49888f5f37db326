"""``hmi-station``: runs without Zenoh, records, exits 2 on bad input, publishes through a real router."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from operator_station.cli import main
from shared import keys, messages, session


def test_no_publish_jsonl_run(tmp_path):
    out = tmp_path / "estimates.jsonl"
    assert main(["--source", "synthetic:occlusion", "--fast", "--frames", "40", "--no-publish", "--no-view",
                 "--jsonl", str(out), "--filter", "kf", "--seed", "3"]) == 0
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["frame"] for r in lines] == list(range(40))
    assert set(lines[0]) == {"frame", "t_capture_s", "tracking", "markers_m", "position_m", "orientation_wxyz",
                             "grip_closed", "aperture_m", "detected"}
    assert sum(r["tracking"] for r in lines) >= 35
    assert all(len(r["markers_m"]) == 3 and len(r["orientation_wxyz"]) == 4 for r in lines)


def test_record_then_replay(tmp_path):
    rec = tmp_path / "rec"
    assert main(["--source", "synthetic:wave", "--fast", "--duration", "0.3", "--no-publish", "--no-view",
                 "--record", str(rec)]) == 0
    out = tmp_path / "replayed.jsonl"
    assert main(["--source", f"replay:{rec}", "--fast", "--no-publish", "--no-view", "--jsonl", str(out)]) == 0
    assert len(out.read_text().splitlines()) == len((rec / "truth.jsonl").read_text().splitlines()) == 9


@pytest.mark.parametrize("argv, message", [
    (["--source", "webcam"], "bad source 'webcam'"),
    (["--source", "synthetic:nope"], "unknown scenario 'nope'"),
    (["--source", "replay:/no/such/dir"], "no such directory"),
    (["--config", "/no/such/station.toml"], "no such file"),
    (["--robot", "arm/0"], "invalid robot id"),
])
def test_bad_input_exits_2(argv, message, caplog):
    assert main([*argv, "--no-publish", "--frames", "1"]) == 2
    assert message in caplog.text


def test_bad_config_key_and_bad_flags(tmp_path, caplog, capsys):
    bad = tmp_path / "station.toml"
    bad.write_text("[filter]\nn_particle = 100\n")
    assert main(["--config", str(bad), "--no-publish"]) == 2
    assert "unknown key 'filter.n_particle'" in caplog.text
    for argv in (["--filter", "ukf"], ["--frames", "0"], ["--frames", "x"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2


@pytest.mark.slow
def test_station_publishes_hand_samples_through_a_router(router_endpoint, tmp_path):
    """A real hmi-router subprocess, the station as a subprocess, a plain Zenoh client listening."""
    client = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    samples, presence, lock = [], [], threading.Lock()

    def on_hand(sample):
        with lock:
            samples.append(messages.decode(sample.payload.to_bytes(), messages.HandSample))

    def on_alive(sample):
        with lock:
            presence.append(sample.kind)

    subs = [client.declare_subscriber(keys.hand("arm7"), on_hand),
            client.liveliness().declare_subscriber(keys.alive("arm7", "station"), on_alive)]
    started = time.monotonic()
    station = subprocess.Popen(
        [sys.executable, "-c", "import sys; from operator_station.cli import main; sys.exit(main())",
         "--source", "synthetic:wave", "--frames", "60", "--robot", "arm7", "--no-view", "--connect", router_endpoint],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=dict(os.environ))
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and station.poll() is None:
            time.sleep(0.05)
        output = station.communicate(timeout=10)[0]
        run_s = time.monotonic() - started
        assert station.returncode == 0, output
        time.sleep(0.5)
    finally:
        if station.poll() is None:
            station.kill()
        for s in subs:
            s.undeclare()
        client.close()
    with lock:
        got, kinds = list(samples), list(presence)
    # express, real-time samples over loopback: practically none lost; the shipped router's cap drops
    # only a sample that follows the previous one by less than 20 ms (a frame caught up after a slow one)
    assert len(got) >= 50
    # --frames 60: 60 frames processed, one sample each; the real-time source numbers its frames by
    # the wall clock at 30 fps and skips the ones a slow station missed, as a camera does
    assert [s.seq for s in got] == sorted(s.seq for s in got) and got[-1].seq <= 59
    frames = [s.frame for s in got]
    assert frames == sorted(set(frames)) and frames[-1] <= 30.0 * run_s
    assert sum(s.tracking for s in got) >= len(got) - 2
    assert all(0.0 < s.aperture_m < 0.2 and 0.7 < s.position_m[2] < 1.6 for s in got)
    assert kinds[:1] == [zenoh.SampleKind.PUT] and kinds[-1] == zenoh.SampleKind.DELETE
    assert "publishing HandSample on hmi/arm7/hand" in output


def test_sigint_stops_the_station_cleanly(tmp_path):
    out = tmp_path / "estimates.jsonl"
    station = subprocess.Popen(
        [sys.executable, "-c", "import sys; from operator_station.cli import main; sys.exit(main())",
         "--source", "synthetic:wave", "--no-publish", "--no-view", "--jsonl", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 20.0
        while time.monotonic() < deadline and (not out.exists() or len(out.read_text().splitlines()) < 10):
            time.sleep(0.05)
        station.send_signal(signal.SIGINT)
        output = station.communicate(timeout=10)[0]
    finally:
        if station.poll() is None:
            station.kill()
    assert station.returncode == 0 and "done (stopped)" in output
    assert len(out.read_text().splitlines()) >= 10
