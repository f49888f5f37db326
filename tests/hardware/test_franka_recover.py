"""Recovery on request through the secure router to the simulated FR3: the arm's libfranka process
is killed under a hand stream (FAULT), ``hmi-estop --recover`` as the station user is dropped by
the router's access control, as the override identity ``safety`` it restarts the bridge, and the
site holds, then tracks again from the measured joints with no command the driver refused.

All real processes: franky-sim, ``hmi-router`` with ``deploy/router-secure.json5``, ``hmi-site
--driver franka``, ``hmi-station`` with the synthetic wave, ``hmi-estop``. A module of its own so
that only one simulator runs. Prints the time from the request's send to HOLD and to TRACK.
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import time
from pathlib import Path

import pytest

from experiment.franka_sim import FrankySim
from experiment.processes import Process
from tests.support.processes import estop, wait_mode

if importlib.util.find_spec("pylibfranka") is None or importlib.util.find_spec("franky_sim") is None:
    pytest.skip("pylibfranka and franky-sim (the franka and test extras) are needed", allow_module_level=True)

pytestmark = pytest.mark.slow

ROBOT = "arm7"
SIM_TOML = '[driver.franka]\nrealtime = "ignore"\nstate_timeout_s = 0.3\nhand = false\n'


def _lines(telemetry: Path) -> list[dict]:
    return [json.loads(line) for line in telemetry.read_text().splitlines()[:-1]]


def _arm_bridge(site_pid: int) -> int:
    """The pid of the site's libfranka arm process."""
    for pid in Path(f"/proc/{site_pid}/task/{site_pid}/children").read_text().split():
        if b"franka_bridge\0arm" in Path(f"/proc/{pid}/cmdline").read_bytes():
            return int(pid)
    raise AssertionError("no arm bridge under the site")


def _wait(telemetry: Path, after_t: float, mode: str, timeout_s: float) -> dict | None:
    """The first telemetry line stamped after ``after_t`` in ``mode``, waiting up to ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        found = next((d for d in _lines(telemetry) if d["state"]["t"] > after_t and d["state"]["mode"] == mode), None)
        if found is not None:
            return found
        time.sleep(0.05)
    return None


def test_hmi_estop_recover_through_the_secure_router_restarts_the_fr3_from_its_measured_joints(
        secure_router, tmp_path):
    clients = secure_router
    toml = tmp_path / "site.toml"
    toml.write_text(SIM_TOML)
    telemetry = tmp_path / "site.jsonl"

    def send(user: str, source: str, *flags: str):
        return estop("--robot", ROBOT, "--zenoh-config", str(clients[user]), "--source", source, *flags)

    with FrankySim(log_file=tmp_path / "sim.log") as sim:
        site = Process("hmi-site", ["--zenoh-config", str(clients["site"]), "--robot", ROBOT, "--driver",
                                    f"franka:{sim.host}", "--model", "fr3", "--config", str(toml), "--duration", "120",
                                    "--no-camera-stream", "--jsonl", str(telemetry)], log_file=tmp_path / "site.log")
        station = Process("hmi-station", ["--zenoh-config", str(clients["station"]), "--robot", ROBOT, "--source",
                                          "synthetic:wave", "--duration", "90", "--no-view"],
                          log_file=tmp_path / "station.log")
        with site, station:
            assert wait_mode(telemetry, "TRACK", 60), (tmp_path / "site.log").read_text()[-3000:]
            killed_t = time.time()
            os.kill(_arm_bridge(site.proc.pid), signal.SIGKILL)
            fault = _wait(telemetry, killed_t, "FAULT", 10)
            assert fault and "libfranka's process ended" in fault["state"]["reason"], fault
            # the station user has no right on the recovery key: the router drops the put, hides the site
            rc, sent, err = send("station", "station-1", "--recover", "--timeout-s", "1")
            assert rc == 1 and sent["matched"] is False and sent["key"] == f"hmi/{ROBOT}/estop/recover", err
            time.sleep(0.5)
            assert _lines(telemetry)[-1]["state"]["mode"] == "FAULT"
            rc, sent, err = send("safety", "safety-officer", "--recover")
            assert rc == 0 and sent["matched"] is True, err
            sent_t = sent["seq"] / 1e6  # hmi-estop's seq is its clock at the put, in µs
            hold = _wait(telemetry, sent_t, "HOLD", 20)
            assert hold, _lines(telemetry)[-1]["state"]["reason"]
            track = _wait(telemetry, hold["state"]["t"], "TRACK", 20)
            assert track, _lines(telemetry)[-1]["state"]["reason"]
            time.sleep(2.0)  # the wave goes on moving the arm
    lines = _lines(telemetry)
    after = [d for d in lines if d["state"]["t"] >= hold["state"]["t"]]
    print(json.dumps({"recover_send_to_hold_ms": round(1e3 * (hold["state"]["t"] - sent_t), 1),
                      "recover_send_to_track_ms": round(1e3 * (track["state"]["t"] - sent_t), 1)}))
    assert "recovered from FAULT by safety-officer" in hold["state"]["reason"]
    assert "FAULT" not in {d["state"]["mode"] for d in after}  # tracking again, nothing refused by the driver
    assert after[-1]["state"]["violations"] == 0
    assert after[-1]["counters"]["recoveries"] == 1 and after[-1]["counters"]["refused_recoveries"] == 0
    site_log = (tmp_path / "site.log").read_text()
    assert "recovery requested by safety-officer" in site_log and "station-1" not in site_log
