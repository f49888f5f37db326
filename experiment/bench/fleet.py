"""``hmi-bench fleet``: N station/site pairs through one router.

For each N of ``--robots`` (default 1,5,20,50) one real ``hmi-router`` on loopback carries N
robots' traffic (without the shipped cap on the hand stream: the lightweight stations are one
thread that puts every robot's samples on a schedule, and when it falls behind it catches up by
putting a robot's next sample less than 20 ms after the last, which the cap would drop and this
benchmark count as lost): per robot a ``HandSample`` stream at 30 Hz (station → site, the hand QoS, the
station's liveliness token) and a ``RobotState`` stream at 50 Hz (site → station). The first
``--real-sites`` robots (default 2) are driven by real ``hmi-site`` processes (simulated arm,
500 Hz loop, their own telemetry; no camera stream); every other robot's site is a lightweight
real-Zenoh subscriber/publisher (``experiment/hardening/fleet.py``), and all stations are. Every session
is its own Zenoh client of the router, as N operators and N platforms would be.

Measured per N over ``--duration-s``: the hand samples' one-way latency (send stamp → decoded at
a lightweight subscriber on the site side, for every robot, pooled), p50 and p99; the share of
hand samples sent that never arrived (``lost_pct``); the share of the expected state messages
that reached the stations; the router process's CPU (user + system, % of one core). The bare
stack, in the same run: the same measurement with one robot, no state stream and no real site
(``bare_stack``), and each N's p99 against it. Targets: p99 at 20 robots ≤ 1.5 × p99 at 1, router
CPU growing no faster than linearly (``router_cpu_exponent``, the slope of log CPU against log N,
≤ 1.1 allowing for noise). ``--repeats`` passes over the sizes, alternating their order, so that
the machine's other load hits every size alike; each figure is the median over the passes.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from experiment.bench.stats import percentile
from experiment.processes import Process, Router, free_port
from shared import keys, session

log = logging.getLogger("hmi.bench.fleet")

MAX_ROBOTS = 200
SITE_READY_TIMEOUT_S = 60.0
DECLARE_S = 0.5  # for the subscriptions to reach the publishers through the router
#: "no faster than linearly": the fitted exponent of router CPU against N, with this much noise allowed
LINEAR_EXPONENT_MAX = 1.1


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", default="1,5,20,50", help="comma-separated fleet sizes (default 1,5,20,50)")
    parser.add_argument("--real-sites", type=int, default=2,
                        help="robots per run driven by a real hmi-site process (default 2; the rest lightweight)")
    parser.add_argument("--duration-s", type=float, default=10.0, help="measurement per fleet size (default 10)")
    parser.add_argument("--repeats", type=int, default=1,
                        help="passes over the sizes, every other one in reverse order; figures are the medians "
                             "over the passes (default 1)")


def _sizes(text: str) -> list[int]:
    try:
        sizes = [int(x) for x in text.split(",")]
    except ValueError:
        raise SystemExit(f"hmi-bench fleet: --robots: expected comma-separated integers, got {text!r}") from None
    if not sizes or any(not 1 <= n <= MAX_ROBOTS for n in sizes):
        raise SystemExit(f"hmi-bench fleet: --robots: each size must be 1..{MAX_ROBOTS}, got {text!r}")
    return sizes


def _cpu_s(pid: int) -> float:
    """User + system CPU seconds of process ``pid`` so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class _Worker:
    """One ``experiment.hardening.fleet`` process: ready → go → (stop) → its JSON result."""

    def __init__(self, role: str, endpoint: str, robots: list[str], duration_s: float, log_file: Path,
                 publish_state: list[str] = ()):
        args = [sys.executable, "-m", "experiment.hardening.fleet", role, "--endpoint", endpoint,
                "--robots", ",".join(robots), "--duration-s", str(duration_s), "--publish-state", ",".join(publish_state)]
        with open(log_file, "ab") as err:
            self.proc = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=err, text=True)

    def line(self) -> dict:
        raw = self.proc.stdout.readline()
        if not raw:
            raise SystemExit(f"hmi-bench fleet: a {self.proc.args[3]} worker exited ({self.proc.wait()})")
        return json.loads(raw)

    def send(self, word: str) -> None:
        self.proc.stdin.write(word + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


def _wait_for_state(endpoint: str, robots: list[str]) -> None:
    """Block until every robot in ``robots`` (real sites) has published its telemetry."""
    if not robots:
        return
    seen: set[str] = set()
    done = threading.Event()

    def on_state(sample) -> None:
        seen.add(str(sample.key_expr).split("/")[1])
        if seen >= set(robots):
            done.set()

    zs = session.open_session(session.ZenohSettings(connect=[endpoint]))
    sub = zs.declare_subscriber(f"{keys.PREFIX}/*/state", on_state)
    try:
        if not done.wait(SITE_READY_TIMEOUT_S):
            raise SystemExit(f"hmi-bench fleet: no telemetry from the real sites {sorted(set(robots) - seen)}")
    finally:
        sub.undeclare()
        zs.close()


def measure(router: Router, endpoint: str, n: int, real: int, duration_s: float, state: bool, tmp: Path) -> dict:
    """One fleet of ``n`` robots, the first ``real`` of them with a real hmi-site."""
    robots = [f"fleet{i}" for i in range(n)]
    real_robots = robots[:real]
    sites = [Process("hmi-site", ["--robot", r, "--connect", endpoint, "--no-camera-stream"],
                     log_file=tmp / f"site-{r}.log").start() for r in real_robots]
    workers = []
    try:
        _wait_for_state(endpoint, real_robots)
        light_state = [r for r in robots if r not in real_robots] if state else []
        workers = [_Worker("site", endpoint, robots, duration_s, tmp / "fleet.log", light_state),
                   _Worker("station", endpoint, robots, duration_s, tmp / "fleet.log")]
        for w in workers:
            assert w.line().get("ready"), "a fleet worker did not start"
        time.sleep(DECLARE_S)
        cpu0, t0 = _cpu_s(router.proc.pid), time.monotonic()
        for w in workers:
            w.send("go")
        station = workers[1].line()
        cpu1, t1 = _cpu_s(router.proc.pid), time.monotonic()
        workers[0].send("stop")
        site = workers[0].line()
    finally:
        for w in workers:
            w.close()
        for s in sites:
            s.stop()
    latencies = np.concatenate([np.asarray(v, float) for v in site["latency_ms"].values()])
    sent, received = sum(station["sent"].values()), sum(site["received"].values())
    expected_states = n * 50.0 * duration_s if state else 0.0
    cpu_pct = 100.0 * (cpu1 - cpu0) / (t1 - t0)
    return {
        "robots": n, "real_sites": real,
        "hand_latency_p50_ms": percentile(latencies, 50),
        "hand_latency_p99_ms": percentile(latencies, 99),
        "router_cpu_pct": round(cpu_pct, 1),
        "router_cpu_pct_per_robot": round(cpu_pct / n, 2),
        "lost_pct": round(100.0 * max(0, sent - received) / sent, 3),
        "hand_sent": sent,
        "state_received_pct": round(100.0 * sum(station["states"].values()) / expected_states, 1) if state else None,
    }


def _median_rows(rows: list[dict]) -> dict:
    """One fleet size's figures: the median of each over the passes (runs of p99 listed)."""
    out = {k: (rows[0][k] if k in ("robots", "real_sites") or rows[0][k] is None
               else percentile([r[k] for r in rows], 50)) for k in rows[0]}
    return out | {"hand_latency_p99_ms_runs": [r["hand_latency_p99_ms"] for r in rows]}


def run(args: argparse.Namespace) -> dict:
    sizes = _sizes(args.robots)
    if args.real_sites < 0 or not 1.0 <= args.duration_s <= 600.0 or not 1 <= args.repeats <= 20:
        raise SystemExit("hmi-bench fleet: --real-sites must be ≥ 0, --duration-s 1..600, --repeats 1..20")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    runs: dict[int, list[dict]] = {n: [] for n in sizes}
    bare_runs = []
    with tempfile.TemporaryDirectory(prefix="hmi-fleet-") as tmp, \
            Router(listen=[endpoint], log_file=Path(tmp) / "router.log", capped=False) as router:
        for i in range(args.repeats):
            bare_runs.append(measure(router, endpoint, 1, 0, args.duration_s, False, Path(tmp)))
            log.info("bare stack: %s", bare_runs[-1])
            for n in (sizes if i % 2 == 0 else sizes[::-1]):
                runs[n].append(measure(router, endpoint, n, min(args.real_sites, n), args.duration_s, True, Path(tmp)))
                log.info("%s", runs[n][-1])
    bare = _median_rows(bare_runs)
    per_n = [_median_rows(runs[n]) for n in sizes]
    for row in per_n:
        row["p99_ratio_to_bare"] = round(row["hand_latency_p99_ms"] / bare["hand_latency_p99_ms"], 2)
    by_n = {row["robots"]: row for row in per_n}
    exponent = None
    if len(sizes) >= 2:
        exponent = round(float(np.polyfit(np.log(sizes), np.log([max(r["router_cpu_pct"], 0.05) for r in per_n]), 1)[0]), 2)
    return {
        "what": f"per robot 30 Hz HandSample and 50 Hz RobotState through one hmi-router; the first "
                f"{args.real_sites} robots of each run drive real hmi-site processes, the other sites and all "
                "stations are lightweight real-Zenoh publishers/subscribers (experiment/hardening/fleet.py), one Zenoh "
                "session each; hand latency at a lightweight subscriber on the site side of every robot",
        "duration_s": args.duration_s,
        "repeats": args.repeats,
        "bare_stack": {k: bare[k] for k in ("hand_latency_p50_ms", "hand_latency_p99_ms", "router_cpu_pct", "lost_pct")}
        | {"what": "one robot, hand stream only, no state, no real site"},
        "per_n": per_n,
        "p99_ratio_20_to_1": (round(by_n[20]["hand_latency_p99_ms"] / by_n[1]["hand_latency_p99_ms"], 2)
                              if 1 in by_n and 20 in by_n else None),
        "target_p99_ratio_20_to_1": 1.5,
        "router_cpu_exponent": exponent,
        "router_cpu_at_most_linear": exponent is not None and exponent <= LINEAR_EXPONENT_MAX,
        "load_1min": round(os.getloadavg()[0], 2),
    }
