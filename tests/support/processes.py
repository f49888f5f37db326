"""The system's processes as the tests start and read them: inside a network namespace
(:func:`start_router`, :func:`tool`, :func:`connect_error`) and on loopback (``hmi-estop``:
:func:`estop`; a site's JSON-lines telemetry: :func:`wait_mode`)."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from tests.support.deployment import Deployment
from tests.support.json_lines import JsonLines
from tests.support.namespaces import Topology

TOOLS = Path(__file__).resolve().parents[1] / "tools"
VENV_BIN = Path(sys.executable).parent
TLS_PORT = 7448  # deploy/router-secure.json5: tls/[::]:7448 and quic/[::]:7448
TCP_PORT = 7447  # deploy/router-secure.json5: tcp/127.0.0.1:7447
TIMEOUT_S = 60.0  # generous: a slow machine imports Zenoh in a few seconds


# ---------------------------------------------------------------------------
# Inside a network namespace
# ---------------------------------------------------------------------------
def start_router(topo: Topology, deployment: Deployment, log: Path, timeout_s: float = 10.0,
                 ns: str | None = None, config: Path | None = None, probe_ip: str | None = None,
                 extra: tuple[str, ...] = ()) -> subprocess.Popen:
    """``hmi-router --config <config> <extra>`` in namespace ``ns``, once it listens on TLS at
    ``probe_ip`` (default: the deployment's router config in the router namespace, probed at the
    station's side)."""
    ns, config = ns or topo.router, config or deployment.router_config
    with open(log, "ab") as out:
        proc = topo.popen(ns, str(VENV_BIN / "hmi-router"), "--config", str(config), *extra,
                          stdout=out, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"hmi-router exited with {proc.returncode}: {log.read_text()[-2000:]}")
        if connect_error(topo, ns, probe_ip or topo.router_station_ip, TLS_PORT) == "ok":
            return proc
        time.sleep(0.1)
    raise TimeoutError(f"hmi-router not listening on TLS port {TLS_PORT} after {timeout_s} s")


def tool(topo: Topology, ns: str, name: str, *args: str, log: Path | None = None) -> tuple[subprocess.Popen, JsonLines]:
    """Run ``tests/tools/<name>.py`` inside ``ns``; its JSON stdout lines are collected."""
    err = open(log, "ab") if log else subprocess.DEVNULL
    proc = topo.popen(ns, sys.executable, str(TOOLS / f"{name}.py"), *args,
                      stdout=subprocess.PIPE, stderr=err, text=True)
    if log:
        err.close()
    return proc, JsonLines(proc)


def connect_error(topo: Topology, ns: str, host: str, port: int) -> str:
    """Try a TCP connection from ``ns``: ``"ok"`` or the errno name (ENETUNREACH, ECONNREFUSED...)."""
    probe = (
        "import errno, socket, sys\n"
        "try:\n"
        f"    socket.create_connection(({host!r}, {port}), timeout=2).close(); print('ok')\n"
        "except OSError as e:\n"
        "    print(errno.errorcode.get(e.errno, 'timeout') if e.errno else 'timeout')\n"
    )
    return topo.run(ns, sys.executable, "-c", probe).stdout.strip()


# ---------------------------------------------------------------------------
# On loopback: hmi-estop and a site's telemetry
# ---------------------------------------------------------------------------
def estop(*args: str) -> tuple[int, dict | None, str]:
    """Run ``hmi-estop <args>`` to its end: (exit status, its last JSON line or None, its stderr)."""
    done = subprocess.run([str(VENV_BIN / "hmi-estop"), *args], capture_output=True, text=True, timeout=TIMEOUT_S)
    lines = [json.loads(line) for line in done.stdout.splitlines() if line.startswith("{")]
    return done.returncode, (lines[-1] if lines else None), done.stderr


def wait_mode(telemetry: Path, mode: str, timeout_s: float) -> dict | None:
    """The first telemetry state in ``mode`` (from the start of the log), waiting up to ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if telemetry.exists():
            for line in telemetry.read_text().splitlines():
                try:
                    state = json.loads(line)["state"]
                except (ValueError, KeyError):
                    continue  # a line being written
                if state["mode"] == mode:
                    return state
        time.sleep(0.05)
    return None
