"""``hmi-estop`` against a real ``hmi-site`` through a real ``hmi-router``.

The command a hardware e-stop button's script runs: it engages the site's ESTOP, releases it,
and says by its exit status whether a subscriber (the site) was there and a router reachable.
Bad arguments (exit 2, before Zenoh) are in ``tests/process/test_cli_arguments.py``; the e-stop on the
site's own network while the routers' link is cut is in ``tests/network/test_netns_linked_routers.py``.
"""

from __future__ import annotations

import json
import time

import pytest

from experiment.processes import Process, free_port
from tests.support.processes import TIMEOUT_S, estop, wait_mode


@pytest.mark.slow
def test_estop_engages_and_releases_a_real_site(router_endpoint, tmp_path):
    telemetry = tmp_path / "site.jsonl"
    with Process("hmi-site", ["--connect", router_endpoint, "--robot", "arm7", "--duration", "60",
                              "--jsonl", str(telemetry)], log_file=tmp_path / "site.log"):
        assert wait_mode(telemetry, "HOLD", TIMEOUT_S), (tmp_path / "site.log").read_text()[-3000:]
        rc, sent, err = estop("--robot", "arm7", "--connect", router_endpoint, "--source", "button-1",
                              "--reason", "pressed")
        assert rc == 0, err
        assert sent["engage"] is True and sent["matched"] is True and sent["key"] == "hmi/arm7/estop"
        engaged = wait_mode(telemetry, "ESTOP", 10)
        assert engaged and engaged["reason"] == "e-stop by button-1: pressed"
        rc, released, err = estop("--robot", "arm7", "--connect", router_endpoint, "--source", "button-1",
                                  "--release")
        assert rc == 0, err
        assert released["engage"] is False and released["seq"] > sent["seq"]
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            modes = [json.loads(line)["state"]["mode"] for line in telemetry.read_text().splitlines()[:-1]]
            if modes[modes.index("ESTOP"):][-1] == "HOLD":
                break
            time.sleep(0.05)
        assert modes[modes.index("ESTOP"):][-1] == "HOLD", "the release did not bring the site to HOLD"

def test_estop_without_a_site_or_a_router_exits_1(router_endpoint):
    # A router but no site: the e-stop is put after the timeout (generous: opening the session is in it).
    rc, sent, err = estop("--robot", "nobody", "--connect", router_endpoint, "--timeout-s", "3")
    assert rc == 1 and sent is not None and sent["matched"] is False, err
    assert "no subscriber" in err
    rc, sent, err = estop("--robot", "arm0", "--connect", f"tcp/127.0.0.1:{free_port()}", "--timeout-s", "0.5")
    assert rc == 1 and sent is None
    assert "no e-stop sent" in err and "Traceback" not in err
