"""Faults: a camera that goes away mid-stream, a driver fault, a control cycle that
raises, and bad configuration files of ``hmi-site``, ``hmi-station`` and ``hmi-router``.

The camera test runs the real ``hmi-station --source kinect`` on the real libfreenect through
fakenect, replaying a recording with a 4 s stall in it (what an unplugged or hung Kinect looks
like to the driver), through a real router; the driver-fault test runs a real ``hmi-site`` with
its drill setting, through a real router, with a station streaming.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from experiment.hardening.flood import Flooder
from experiment.live import LiveSite
from operator_station.config import StationConfig
from operator_station.pipeline import to_message
from operator_station.cameras.recorder import Recorder
from operator_station.cameras.retrying import NotTrackingReporter, RetryingSource
from operator_station.cameras.base import EndOfStream, SourceError
from operator_station.sim.source import SyntheticSource
from robot_site.cli import main as site_main
from robot_site.drivers.sim import SimDriver
from shared import keys, session
from shared.messages import HandSample, Mode, decode

FAKENECT_DIR = Path("/usr/lib/x86_64-linux-gnu/fakenect")
needs_fakenect = pytest.mark.skipif(not (FAKENECT_DIR / "libfreenect.so.0.5").exists(),
                                    reason="libfreenect0.5 (with fakenect) is not installed")
STALL_AFTER_FRAMES, STALL_S = 30, 4.0


# -- the camera goes away ---------------------------------------------------------------------------
class FlakyCamera:
    """A source that delivers ``frames`` frames, then fails like an unplugged camera."""

    def __init__(self, frames: int):
        self.inner = SyntheticSource("wave", seed=1)
        self.left = frames
        self.closed = False

    def read(self):
        if self.left == 0:
            raise SourceError("kinect: freenect_process_events failed (device unplugged?)")
        self.left -= 1
        return self.inner.read()

    def close(self) -> None:
        self.closed = True


def test_retrying_source_reports_backs_off_and_resumes_with_continuous_frame_indices():
    opened, fail_opens = [], 3

    def open_camera():
        nonlocal fail_opens
        if opened and fail_opens:
            fail_opens -= 1
            raise SourceError("kinect: no Kinect found (0 device(s) on USB)")
        opened.append(FlakyCamera(2))
        return opened[-1]

    source = RetryingSource(open_camera, initial_s=0.01, max_s=0.03)
    published = []
    reporter = NotTrackingReporter(published.append)
    source.on_outage.append(reporter.report)
    t0 = time.monotonic()
    frames = [source.read() for _ in range(4)]  # 2 frames, the outage (3 failed opens), 2 frames
    waited = time.monotonic() - t0
    assert [f.index for f in frames] == [0, 1, 2, 3]
    assert len(opened) == 2 and opened[0].closed
    # reported at the loss and after each failed attempt, each time as "not tracking", now
    assert len(published) == 1 + 3 and not any(e.tracking for e in published)
    assert "unplugged" in published[0].error and "no Kinect" in published[-1].error
    assert waited >= 0.01 + 0.02 + 0.03 + 0.03  # back-off doubles up to max_s
    stop = threading.Event()
    source.stop = stop
    stop.set()
    with pytest.raises(EndOfStream, match="stopped while the camera was away"):
        source.read()  # the second camera is lost after its two frames; the wait sees the stop


def _stalled_recording(directory: Path) -> Path:
    """A fakenect recording whose frames after STALL_AFTER_FRAMES come STALL_S late."""
    source = SyntheticSource("wave", seed=6)
    recorder = Recorder(directory, StationConfig().camera)
    for _ in range(STALL_AFTER_FRAMES + 10):
        recorder.write(source.read())
    recorder.close()
    lines = (directory / "INDEX.txt").read_text().split()
    t_stall = float(lines[3 * STALL_AFTER_FRAMES].split("-")[1])
    renamed = []
    for name in lines:
        kind, t, rest = name.split("-", 2)
        if float(t) >= t_stall:
            new = f"{kind}-{float(t) + STALL_S:.6f}-{rest}"
            (directory / name).rename(directory / new)
            name = new
        renamed.append(name)
    (directory / "INDEX.txt").write_text("".join(n + "\n" for n in renamed))
    return directory


@needs_fakenect
@pytest.mark.slow
def test_station_reports_a_stalled_kinect_publishes_not_tracking_and_recovers(router_endpoint, tmp_path):
    recording = _stalled_recording(tmp_path / "stall")
    robot = "cam0"
    zs = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    samples: list[HandSample] = []
    sub = zs.declare_subscriber(keys.hand(robot), lambda s: samples.append(decode(s.payload.to_bytes(), HandSample)))
    log_path = tmp_path / "station.log"
    with open(log_path, "wb") as log:
        station = subprocess.Popen(
            [sys.executable, "-c", "import sys; from operator_station.cli import main; sys.exit(main())",
             "--source", "kinect", "--no-view", "--robot", robot, "--connect", router_endpoint],
            env={**os.environ, "LD_LIBRARY_PATH": str(FAKENECT_DIR), "FAKENECT_PATH": str(recording)},
            stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        def tracking_pattern() -> str:
            return "".join("T" if s.tracking else "f" for s in list(samples))

        deadline = time.monotonic() + 40.0
        while not re.search(r"T+f+T", tracking_pattern()) and time.monotonic() < deadline:
            assert station.poll() is None, log_path.read_text()
            time.sleep(0.1)
        pattern = tracking_pattern()
        assert re.search(r"T+f+T", pattern), f"{pattern}\n{log_path.read_text()}"
    finally:
        station.send_signal(signal.SIGTERM)
        try:
            code = station.wait(timeout=STALL_S + 10.0)
        finally:
            station.kill()
            sub.undeclare()
            zs.close()
    text = log_path.read_text()
    assert code == 0, text
    assert "camera lost (outage 1): kinect: no frames for 3 s" in text and "camera back after" in text
    seqs = [s.seq for s in samples]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)  # one stream, the site follows it on
    lost = pattern.index("f")
    assert samples[lost].t_capture > samples[lost - 1].t_capture + 2.5  # stamped when the camera was found gone
    print(f"hand samples: {pattern}")


# -- the driver reports a fault --------------------------------------------------------------------
@pytest.mark.slow
def test_driver_fault_stops_the_site_safely_and_says_why(tmp_path):
    toml = tmp_path / "site.toml"
    toml.write_text("[driver.world]\ndrive_fault_after_s = 3.0\n")
    with LiveSite(tmp_path, "drv0", ["--config", str(toml)]) as live:
        station = Flooder(live.session, live.robot)
        try:
            station.stream(time.time(), 4.5)
            tel = live.telemetry
            fault = tel.wait_for(lambda s: s.mode == Mode.FAULT, 0.0, start=0)
            assert fault is not None, live.site_log()[-2000:]
            assert "driver: simulated drive fault (drill) after 3 s" in fault.reason
            states = tel.since(0)
            i = states.index(fault)
            assert any(s.mode == Mode.TRACK for s in states[:i]), "the site was not tracking before the fault"
            after = [s for s in states[i:] if s.t > fault.t + 0.1]
            assert len(after) >= 10 and all(s.mode == Mode.FAULT for s in after)
            assert all(s.q_rad == after[0].q_rad for s in after), "the arm moved after the fault"
            assert all(s.violations == 0 for s in states)
            assert live.site.alive()
        finally:
            station.close()
        counters = live.counters()
        assert live.stop_site() == 0
    assert counters["commands"] == round(3.0 * 500)  # not one command after the fault
    assert "-> FAULT: driver: simulated drive fault (drill) after 3 s of commands" in live.site_log()


@pytest.fixture
def restore_signals():
    """``hmi-site``'s main installs SIGINT/SIGTERM handlers; put pytest's back afterwards."""
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    yield
    for sig, handler in handlers.items():
        signal.signal(sig, handler)


def test_a_control_cycle_that_raises_latches_fault_and_the_site_keeps_reporting(router_endpoint, tmp_path,
                                                                                 monkeypatch, caplog, restore_signals):
    command = SimDriver.command

    def failing_command(self, q, dq, gripper_closed):
        if self.commands == 100:
            raise OSError("drive bus timeout")
        command(self, q, dq, gripper_closed)

    monkeypatch.setattr(SimDriver, "command", failing_command)
    jsonl = tmp_path / "site.jsonl"
    assert site_main(["--connect", router_endpoint, "--robot", "exc0", "--duration", "1.0", "--jsonl", str(jsonl)]) == 0
    lines = [json.loads(line) for line in jsonl.read_text().splitlines()]
    assert lines[-1]["state"]["mode"] == Mode.FAULT
    assert lines[-1]["state"]["reason"] == "control cycle failed: OSError: drive bus timeout"
    assert lines[-1]["counters"]["commands"] == 100 and lines[-1]["counters"]["cycles"] > 300  # it ran on
    assert caplog.text.count("Traceback") == 1 and "HOLD -> FAULT: control cycle failed" in caplog.text  # once


# -- bad configuration files ------------------------------------------------------------------------
@pytest.mark.parametrize("text, names", [
    ("[control]\nrate_hz = \"fast\"\n", "key 'control.rate_hz': expected float"),
    ("[driver.world]\ndrive_fault_after_s = -1.0\n", "driver.world.drive_fault_after_s: -1.0 must be >= 0"),
    ("[world]\nkind = \"mujoco\"\n", "section [world] has moved to [driver.world] (the same keys): rename it"),
    ("[link]\ntimeout_s = 0.0\n", "link.timeout_s: must be > 0"),
])
def test_site_bad_config_file_names_file_and_key_and_exits_2(tmp_path, caplog, text, names):
    bad = tmp_path / "site.toml"
    bad.write_text(text)
    assert site_main(["--config", str(bad)]) == 2
    assert f"{bad}: {names}" in caplog.text, caplog.text


def test_station_bad_config_file_names_file_and_key_and_exits_2(tmp_path, caplog):
    from operator_station.cli import main as station_main

    bad = tmp_path / "station.toml"
    bad.write_text("[filter]\nn_particles = \"many\"\n")
    assert station_main(["--config", str(bad), "--no-publish", "--no-view"]) == 2
    assert f"{bad}: key 'filter.n_particles': expected int" in caplog.text


@pytest.mark.parametrize("text, key", [
    ('{ mode: "router", listen: { endpoints: 5 } }', "listen/endpoints"),
    ('{ mode: "router", lisen: { endpoints: ["tcp/127.0.0.1:0"] } }', "lisen"),
    ('{ mode: "router", scouting: { multicast: { enabled: "yes" } } }', "scouting/multicast/enabled"),
])
def test_router_bad_config_file_names_file_and_key_and_exits_2(tmp_path, text, key):
    bad = tmp_path / "router.json5"
    bad.write_text(text)
    result = subprocess.run([sys.executable, "-c", "import sys; from shared.router import main; sys.exit(main())",
                             "--config", str(bad)], capture_output=True, text=True, timeout=30)
    assert result.returncode == 2, result.stderr
    assert f"{bad}: not a usable Zenoh config (key '{key}')" in result.stderr


def test_a_zenoh_config_with_a_bad_value_is_named_for_the_site_too(tmp_path, caplog, restore_signals):
    bad = tmp_path / "site-zenoh.json5"
    bad.write_text('{ mode: "client", connect: { endpoints: "tcp/127.0.0.1:7447" } }')
    assert site_main(["--config", str(bad)]) == 2
    assert f"{bad}: not a usable Zenoh config (key 'connect/endpoints')" in caplog.text


def test_hand_samples_of_the_not_tracking_report_are_valid_messages():
    published = []
    NotTrackingReporter(published.append).report("camera gone")  # before any frame: the neutral estimate
    assert decode(to_message(published[0], seq=0, t=time.time()).encode(), HandSample).tracking is False
