"""The router is closed by default: ``hmi-router`` without a config listens on the loopback only.

In the namespaces of tests/support/namespaces.py the real ``hmi-router`` runs in the router namespace as a
user would start it (no arguments, then ``--listen`` on every interface); a real Zenoh client in
the station namespace tries to reach it across the veth link. Listening on another address
without client authentication is refused unless ``--insecure-no-auth`` is given, and then the
router warns at start.
"""

from __future__ import annotations

import subprocess
import time

import pytest

from tests.support.processes import VENV_BIN, connect_error, tool


pytestmark = pytest.mark.netns

PORT = 7447  # hmi-router's default (deploy/router.json5)


def _router(topo, log, *args: str) -> subprocess.Popen:
    """``hmi-router ARGS`` in the router namespace, once it listens on its loopback (or has exited)."""
    out = open(log, "ab")
    proc = topo.popen(topo.router, str(VENV_BIN / "hmi-router"), *args, stdout=out, stderr=subprocess.STDOUT)
    out.close()
    deadline = time.monotonic() + 10
    while proc.poll() is None and connect_error(topo, topo.router, "127.0.0.1", PORT) != "ok":
        assert time.monotonic() < deadline, f"hmi-router did not listen: {log.read_text()[-2000:]}"
        time.sleep(0.1)
    return proc


def _client_opens(topo) -> dict:
    """A plain Zenoh client (no login) in the station namespace connecting to the router's address."""
    proc, lines = tool(topo, topo.station, "zenoh_listen", "--connect", f"tcp/{topo.router_station_ip}:{PORT}",
                       "--liveliness", "hmi/none/alive/*", "--open-timeout-s", "2")
    first = lines.wait_for(lambda doc: "ready" in doc, timeout_s=15)
    topo.stop(proc)
    return first


def test_default_router_cannot_be_reached_from_another_host(topology, tmp_path):
    t = topology
    proc = _router(t, tmp_path / "router.log")
    try:
        assert proc.poll() is None, (tmp_path / "router.log").read_text()
        assert connect_error(t, t.station, t.router_station_ip, PORT) == "ECONNREFUSED"
        refused = _client_opens(t)
        assert refused["ready"] is False, refused
    finally:
        t.stop(proc)


def test_listening_on_every_interface_without_authentication_needs_the_insecure_opt_in(topology, tmp_path):
    t = topology
    log = tmp_path / "router.log"
    refused = _router(t, log, "--listen", f"tcp/0.0.0.0:{PORT}")
    assert refused.wait(timeout=10) == 2
    assert f"listening on tcp/0.0.0.0:{PORT} without authenticating clients" in log.read_text()
    assert "--insecure-no-auth" in log.read_text()
    assert connect_error(t, t.station, t.router_station_ip, PORT) == "ECONNREFUSED"

    opened = _router(t, log, "--listen", f"tcp/0.0.0.0:{PORT}", "--insecure-no-auth")
    try:
        assert opened.poll() is None, log.read_text()
        assert f"WARNING hmi.router: INSECURE (--insecure-no-auth): listening on tcp/0.0.0.0:{PORT}" in log.read_text()
        reached = _client_opens(t)
        assert reached["ready"] is True, reached
    finally:
        t.stop(opened)
