"""``hmi-site`` and ``hmi-station`` started with no router reachable: they say so in the log, give
up after ``--router-timeout-s`` with exit status 1, stop within 1 s of SIGINT or SIGTERM while
they wait (the site closing its driver), and connect when the router is started late.

Real processes: the site with its simulated arm, the station with a synthetic source, a real
``hmi-router`` started after them on the port they were given.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from experiment.processes import Router, free_port

pytestmark = pytest.mark.slow

BIN = Path(sys.executable).parent
START_S = 60.0  # generous: a loaded machine imports Pinocchio and Zenoh in several seconds
STOP_BOUND_S = 1.0  # the bound from the signal to the process's end
WAITING = "opening zenoh client session"


def _start(name: str, endpoint: str, log: Path, *args: str) -> subprocess.Popen:
    out = open(log, "wb")
    proc = subprocess.Popen([str(BIN / name), "--connect", endpoint, *args], stdout=out, stderr=subprocess.STDOUT)
    out.close()
    return proc


def _wait_log(proc: subprocess.Popen, log: Path, text: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in log.read_text():
        assert proc.poll() is None, f"ended with {proc.returncode} before {text!r}: {log.read_text()[-2000:]}"
        assert time.monotonic() < deadline, f"no {text!r} within {timeout_s} s: {log.read_text()[-2000:]}"
        time.sleep(0.05)


def _stop_time_s(proc: subprocess.Popen, sig: int) -> tuple[float, int]:
    """Send ``sig``; how long until the process ended, and its exit status (killed after 10 s)."""
    sent = time.monotonic()
    proc.send_signal(sig)
    try:
        code = proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return float("inf"), -9
    return time.monotonic() - sent, code


def _site(endpoint: str, tmp_path: Path, *args: str) -> subprocess.Popen:
    return _start("hmi-site", endpoint, tmp_path / "site.log", "--no-camera-stream", "--duration", "120",
                  "--jsonl", str(tmp_path / "site.jsonl"), *args)


def _check_stop(took_s: float, code: int, log: Path) -> str:
    """The process ended within the bound, status 0, without a traceback; its log."""
    text = log.read_text()
    assert took_s <= STOP_BOUND_S and code == 0, (took_s, code, text[-2000:])
    assert "Traceback" not in text
    return text


def _stopped_while_waiting(proc: subprocess.Popen, log: Path, sig: int, logged: str | None = None) -> str:
    """Once ``proc`` waits for its router (and has logged ``logged``), ``sig`` stops it in time; its log."""
    try:
        _wait_log(proc, log, WAITING, START_S)
        if logged is None:
            time.sleep(0.5)
        else:
            _wait_log(proc, log, logged, 10)
        took_s, code = _stop_time_s(proc, sig)
    finally:
        proc.kill()
    text = _check_stop(took_s, code, log)
    assert "stopped before a router answered" in text
    return text


def test_a_site_without_a_router_says_so_and_stops_within_1_s_of_sigterm(tmp_path):
    proc = _site(f"tcp/127.0.0.1:{free_port()}", tmp_path)
    text = _stopped_while_waiting(proc, tmp_path / "site.log", signal.SIGTERM, logged="no router answers at")
    assert "(giving up after 30 s)" in text  # logged every 5 s


def test_a_station_without_a_router_stops_within_1_s_of_sigint(tmp_path):
    log = tmp_path / "station.log"
    proc = _start("hmi-station", f"tcp/127.0.0.1:{free_port()}", log, "--source", "synthetic:wave", "--no-view")
    _stopped_while_waiting(proc, log, signal.SIGINT)


def test_a_site_gives_up_after_its_router_timeout_with_exit_1(tmp_path):
    log = tmp_path / "site.log"
    proc = _site(f"tcp/127.0.0.1:{free_port()}", tmp_path, "--router-timeout-s", "1.5")
    try:
        code = proc.wait(timeout=START_S)
    finally:
        proc.kill()
    text = log.read_text()
    assert code == 1, text[-2000:]
    assert "within 1.5 s: giving up (--router-timeout-s)" in text and "Traceback" not in text


def test_a_site_started_before_its_router_connects_when_it_comes_and_still_stops_at_once(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log, telemetry = tmp_path / "site.log", tmp_path / "site.jsonl"
    proc = _site(endpoint, tmp_path)
    try:
        _wait_log(proc, log, WAITING, START_S)
        time.sleep(1.0)
        with Router(listen=[endpoint], log_file=tmp_path / "router.log"):
            _wait_log(proc, log, "zenoh session", 15)
            deadline = time.monotonic() + 15
            while not (telemetry.exists() and telemetry.read_text().count("\n") >= 5):
                assert time.monotonic() < deadline and proc.poll() is None, log.read_text()[-2000:]
                time.sleep(0.05)
            took_s, code = _stop_time_s(proc, signal.SIGINT)
    finally:
        proc.kill()
    text = _check_stop(took_s, code, log)
    assert json.loads(telemetry.read_text().splitlines()[0])["state"]["mode"] == "HOLD"
    assert "stopped after" in text
