"""The live system under test of the hardening runs: a real ``hmi-router`` and a real
``hmi-site`` as subprocesses on a free loopback port, watched from this process over Zenoh.

``with LiveSite(out_dir, robot, site_args) as live:`` starts both (the router with the shipped
``deploy/router.json5``, which caps the hand stream; ``capped=False``: without the cap), opens
this process's own Zenoh client session (``live.session``), records every ``RobotState`` the site publishes
(:class:`Telemetry`) and gives the site's own counters (the ``counters`` object of its ``--jsonl``
log: cycles, overruns, payloads received per key, accepted, superseded, unexamined, rejected
per reason, driver commands and limit violations) and the resident memory of each process (``VmRSS`` of ``/proc/<pid>/status``).
The fuzz, flood and fault runs, their tests and the soak benchmark share it.
"""

from __future__ import annotations

import json
import os
import threading
import time
from pathlib import Path
from typing import Callable

from experiment.processes import Process, Router, free_port
from shared import keys, messages, session
from shared.router import DEFAULT_CONFIG, downsampling_caps, tightest_cap_hz

#: how long a site may take to publish its first telemetry (imports, Pinocchio model, session)
SITE_START_TIMEOUT_S = 60.0


def rss_kib(pid: int, field: str = "VmRSS") -> int | None:
    """Resident memory (KiB) of process ``pid`` from ``/proc/<pid>/status``: ``VmRSS`` (all),
    or one of its parts ``RssAnon``, ``RssFile``, ``RssShmem`` (Zenoh maps a shared-memory pool
    of its own, ``/dev/shm/*.zenoh``, once payloads of a few KiB arrive on loopback); None if
    the process is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


def cpu_s(pid: int) -> float | None:
    """User + system CPU time (s) of process ``pid`` so far (``/proc/<pid>/stat``); None if gone."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Telemetry:
    """Every ``RobotState`` of ``hmi/<robot>/state``, in arrival order."""

    def __init__(self, zs, robot: str):
        self.states: list[messages.RobotState] = []
        self.bad = 0
        self._lock = threading.Lock()
        self._sub = zs.declare_subscriber(keys.state(robot), self._on_state)

    def _on_state(self, sample) -> None:
        try:
            state = messages.decode(sample.payload.to_bytes(), messages.RobotState)
        except messages.ProtocolError:
            self.bad += 1
            return
        with self._lock:
            self.states.append(state)

    def latest(self) -> messages.RobotState | None:
        with self._lock:
            return self.states[-1] if self.states else None

    def count(self) -> int:
        with self._lock:
            return len(self.states)

    def since(self, index: int) -> list[messages.RobotState]:
        """The states received after the first ``index`` ones."""
        with self._lock:
            return self.states[index:]

    def between(self, t0: float, t1: float, received_before: int | None = None) -> list[messages.RobotState]:
        """States stamped (site clock, UNIX s) within ``[t0, t1]``, of the first ``received_before``
        received (None: of all)."""
        with self._lock:
            return [s for s in self.states[:received_before] if t0 <= s.t <= t1]

    def wait_for(self, predicate: Callable[[messages.RobotState], bool], timeout_s: float,
                 start: int | None = None) -> messages.RobotState | None:
        """The first state (from index ``start``, default: the ones still to come) that satisfies
        ``predicate``, or None after ``timeout_s``."""
        seen = self.count() if start is None else start
        deadline = time.monotonic() + timeout_s
        while True:
            new = self.since(seen)
            for state in new:
                if predicate(state):
                    return state
            seen += len(new)
            if time.monotonic() >= deadline:
                return None
            time.sleep(0.005)

    def close(self) -> None:
        self._sub.undeclare()


class LiveSite:
    """Router and site subprocesses plus a watching Zenoh session (module docstring)."""

    def __init__(self, out_dir: Path, robot: str = "hard0", site_args: list[str] | None = None,
                 rate_hz: float = 500.0, capped: bool = True):
        self.out_dir = Path(out_dir)
        self.rate_hz = rate_hz
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.robot = robot
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.jsonl = self.out_dir / "site.jsonl"
        self.router = Router(listen=[self.endpoint], log_file=self.out_dir / "router.log", capped=capped)
        #: the router's cap on this robot's hand stream (samples a second; None: uncapped)
        self.cap_hz = tightest_cap_hz(downsampling_caps(DEFAULT_CONFIG), keys.hand(robot)) if capped else None
        self.site = Process("hmi-site", ["--connect", self.endpoint, "--robot", robot, "--jsonl", str(self.jsonl),
                                         "--rate", str(rate_hz), *(site_args or [])], log_file=self.out_dir / "site.log")
        self.session = None
        self.telemetry: Telemetry | None = None
        self.site_exit_code: int | None = None

    def start(self) -> "LiveSite":
        try:
            self.router.start()
            self.session = session.open_session(session.ZenohSettings(connect=[self.endpoint]))
            self.telemetry = Telemetry(self.session, self.robot)
            self.site.start()
            if self.telemetry.wait_for(lambda s: True, SITE_START_TIMEOUT_S, start=0) is None:
                raise RuntimeError(f"hmi-site published no telemetry in {SITE_START_TIMEOUT_S:.0f} s:\n"
                                   + self.site_log()[-3000:])
        except BaseException:
            self.close()
            raise
        return self

    def rss_kib(self) -> dict[str, int | None]:
        return {"router": rss_kib(self.router.proc.pid) if self.router.alive() else None,
                "site": rss_kib(self.site.proc.pid) if self.site.alive() else None}

    def counters(self) -> dict:
        """The site's counters from the newest complete line of its ``--jsonl`` log ({} before one)."""
        try:
            with open(self.jsonl, "rb") as f:
                f.seek(0, os.SEEK_END)
                f.seek(max(0, f.tell() - 65536))
                tail = f.read()
        except FileNotFoundError:
            return {}
        lines = tail.split(b"\n")[:-1]  # the last piece is incomplete (or empty)
        return json.loads(lines[-1])["counters"] if lines and lines[-1].startswith(b"{") else {}

    def jsonl_records(self) -> list[dict]:
        """Every complete line of the site's ``--jsonl`` log."""
        text = self.jsonl.read_text() if self.jsonl.is_file() else ""
        return [json.loads(line) for line in text.split("\n")[:-1] if line]

    def site_log(self) -> str:
        path = self.out_dir / "site.log"
        return path.read_text(errors="replace") if path.is_file() else ""

    def stop_site(self) -> int | None:
        """SIGTERM the site (a clean stop); its exit code."""
        if self.site_exit_code is None and self.site.proc is not None:
            self.site_exit_code = self.site.stop()
        return self.site_exit_code

    def close(self) -> None:
        self.stop_site()
        if self.telemetry is not None:
            self.telemetry.close()
            self.telemetry = None
        if self.session is not None:
            self.session.close()
            self.session = None
        self.router.stop()

    def __enter__(self) -> "LiveSite":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()


class Checklist:
    """The checks a run failed, in words: ``need(ok, what)``; ``site_survived(result)`` adds the
    ones every run against a live site makes (alive at the end, clean exit, no limit violation)."""

    def __init__(self):
        self.failed: list[str] = []

    def need(self, ok: bool, what: str) -> None:
        if not ok:
            self.failed.append(what)

    def site_survived(self, result: dict) -> None:
        alive, code = result["site_alive_at_end"], result["site_exit_code"]
        self.need(alive and code == 0, f"site died or failed (alive {alive}, exit code {code})")
        self.need(result["violations"] == 0, f"{result['violations']} commands beyond the limits")
