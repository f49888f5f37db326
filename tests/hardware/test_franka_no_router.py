"""``hmi-site --driver franka:HOST`` with no router: its arm's bridge processes are running by the
time it opens Zenoh, and every way out closes the driver (its shared-memory file removed, the
bridges ended) -- giving up after ``--router-timeout-s``
(exit 1) and SIGINT while it waits (within 1 s). Real processes: franky-sim, the site, its bridges.
"""

from __future__ import annotations

import importlib.util
import signal
import subprocess
import time
from pathlib import Path

import pytest

from experiment.franka_sim import FrankySim
from experiment.processes import free_port
from tests.process.test_no_router import STOP_BOUND_S, WAITING, _site, _stop_time_s, _wait_log

if importlib.util.find_spec("pylibfranka") is None or importlib.util.find_spec("franky_sim") is None:
    pytest.skip("pylibfranka and franky-sim (the franka and test extras) are needed", allow_module_level=True)

pytestmark = pytest.mark.slow

SIM_TOML = '[driver.franka]\nrealtime = "ignore"\nstate_timeout_s = 0.3\nhand = false\n'


def _children(pid: int) -> list[int]:
    found = subprocess.run(["pgrep", "-P", str(pid)], capture_output=True, text=True).stdout.split()
    return [int(p) for p in found]


def _shm_file(pid: int) -> Path:
    """The shared-memory file a bridge process was given (its ``--shm`` argument)."""
    argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    return Path(argv[argv.index(b"--shm") + 1].decode())


def _gone(pids: list[int], timeout_s: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while any(Path(f"/proc/{p}").exists() for p in pids):
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


@pytest.mark.parametrize("way_out", ["give up", "SIGINT"])
def test_the_arms_bridges_are_closed_on_every_way_out_before_a_router_answers(way_out, tmp_path):
    toml = tmp_path / "site.toml"
    toml.write_text(SIM_TOML)
    log = tmp_path / "site.log"
    with FrankySim(log_file=tmp_path / "sim.log") as sim:
        proc = _site(f"tcp/127.0.0.1:{free_port()}", tmp_path, "--driver", f"franka:{sim.host}", "--model", "fr3",
                     "--config", str(toml), "--router-timeout-s", "4" if way_out == "give up" else "0")
        try:
            _wait_log(proc, log, WAITING, 60)
            bridges = _children(proc.pid)
            assert bridges, "the FR3 driver's bridge process was not running"
            shm = _shm_file(bridges[0])
            assert shm.exists()
            if way_out == "give up":
                code = proc.wait(timeout=30)
                assert code == 1 and "giving up (--router-timeout-s)" in log.read_text()
            else:
                time.sleep(0.5)
                took_s, code = _stop_time_s(proc, signal.SIGINT)
                assert took_s <= STOP_BOUND_S and code == 0, (took_s, code, log.read_text()[-2000:])
        finally:
            proc.kill()
        assert _gone(bridges), f"bridge processes {bridges} outlived the site"
        assert not shm.exists(), "the driver was not closed: its shared-memory file is left"
    assert "Traceback" not in log.read_text()
