"""Starting and stopping the system's processes (router, site, station) as real subprocesses.

Used by the demo, the benchmarks and the integration tests: every process is the installed
console script, started with ``python -m``-equivalent entry points of this interpreter.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

log = logging.getLogger("hmi.processes")

ENTRY_POINTS = {
    "hmi-router": "shared.router",
    "hmi-estop": "shared.estop",
    "hmi-site": "robot_site.cli",
    "hmi-station": "operator_station.cli",
    "hmi-record": "recording.record",
    "hmi-replay": "recording.replay",
}


def free_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for_port(port: int, timeout_s: float = 10.0, host: str = "127.0.0.1") -> None:
    """Block until something accepts TCP connections on ``host:port``."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            with socket.create_connection((host, port), timeout=0.2):
                return
        except OSError:
            time.sleep(0.05)
    raise TimeoutError(f"nothing listening on {host}:{port} after {timeout_s} s")


class Process:
    """One console script of this package as a subprocess; a context manager that stops it."""

    def __init__(self, script: str, args: list[str], log_file: Path | None = None,
                 env: dict[str, str] | None = None, prefix: list[str] | None = None):
        module = ENTRY_POINTS[script]
        self.name = script
        self.args = args
        self.argv = [*(prefix or []), sys.executable, "-c",
                     f"import sys; from {module} import main; sys.exit(main())", *args]
        self.log_file = log_file
        self.env = {**os.environ, **(env or {})}
        self.proc: subprocess.Popen | None = None

    def start(self) -> "Process":
        out = open(self.log_file, "ab") if self.log_file else subprocess.DEVNULL
        log.info("starting %s %s", self.name, " ".join(self.args))
        self.proc = subprocess.Popen(self.argv, stdout=out, stderr=subprocess.STDOUT, env=self.env,
                                     start_new_session=True)
        if out is not subprocess.DEVNULL:
            out.close()
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, then SIGKILL after ``timeout_s``; returns the exit code."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def kill(self) -> None:
        """SIGKILL at once: a crash, as far as the others can tell."""
        if self.alive():
            self.proc.kill()
            self.proc.wait()

    def __enter__(self) -> "Process":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


class Router(Process):
    """``hmi-router`` listening on the given endpoints; ``start`` waits until the first TCP one accepts.

    With its default config, the shipped ``deploy/router.json5``, which caps the hand stream (50
    samples a second from each station); ``capped=False``: the same file without its
    ``downsampling``, for the runs that send hand samples faster than that on purpose (the fuzz,
    the site's intake tests, the transport benchmark, ``hmi-bench flood --uncapped``)."""

    def __init__(self, listen: list[str], log_file: Path | None = None, extra: list[str] | None = None,
                 capped: bool = True):
        args = [a for e in listen for a in ("--listen", e)] + (extra or [])
        super().__init__("hmi-router", args, log_file)
        self.listen = listen
        self.capped = capped
        self._argv = self.argv
        self._plain_config: Path | None = None

    def start(self) -> "Router":
        if not self.capped:
            self._plain_config = _plain_router_config()
            self.argv = [*self._argv, "--config", str(self._plain_config)]
        super().start()
        tcp = [e for e in self.listen if e.startswith("tcp/127.0.0.1:")]
        if tcp:
            try:
                wait_for_port(int(tcp[0].rsplit(":", 1)[1]))
            except TimeoutError:
                self.stop()
                raise
        return self

    def stop(self, timeout_s: float = 5.0) -> int | None:
        code = super().stop(timeout_s)
        if self._plain_config is not None:
            self._plain_config.unlink(missing_ok=True)
            self._plain_config = None
        return code


def _plain_router_config() -> Path:
    """``deploy/router.json5`` without its ``downsampling``, in a temporary file."""
    import json5

    from shared.router import DEFAULT_CONFIG

    config = json5.loads(DEFAULT_CONFIG.read_text())
    config.pop("downsampling", None)
    fd, path = tempfile.mkstemp(prefix="hmi-router-uncapped-", suffix=".json5")
    with os.fdopen(fd, "w") as f:
        json.dump(config, f)
    return Path(path)
