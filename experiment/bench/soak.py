"""``hmi-bench soak --minutes N``: station, router and site for N minutes with random link dropouts.

The three run as real processes on loopback: a router, ``hmi-site`` (simulated arm, AMT, its
``--jsonl`` log kept) and ``hmi-station --source synthetic:operator`` (the simulated operator
doing the pick-and-place task through the whole pipeline; ``--source synthetic:wave`` also
works). A station that ends (the operator is done with the task, or the scenario is over) is
started again with the next seed: the next shift. Dropouts come at random (seeded; exponential
gaps of mean ``--dropout-every`` s, at least 5 s apart, none in the first 20 s and the last 10 s),
half of each kind, each lasting 0.3–2 s:

* ``station_stopped``: the station process is frozen (SIGSTOP … SIGCONT): its stream stops, its
  liveliness token stays (the session's lease is longer); afterwards it sends the frames it fell
  behind with, which the site rejects as stale until it has caught up;
* ``router_restarted``: the router is killed (SIGKILL) and started again on the same port; both
  clients reconnect by themselves (``shared.session``'s retry) and declare their tokens again.

Figures, from the site's 50 Hz telemetry log (which the router restarts do not interrupt):

* ``holds_entered``: TRACK → HOLD transitions (``holds_from_dropouts`` began during a dropout or
  within 3 s of its end; the others are listed by reason), ``dropouts_recovered``: dropouts after
  which the site tracked again within 15 s;
* ``max_ee_jump_on_resume_mm``: for each HOLD → TRACK transition, the distance between the EE in
  the first TRACK state and where the last two states before it extrapolate it to (constant
  velocity, 20 ms). A resume re-references the hand: the first sample after the gap gives a zero
  twist, so this is what resuming itself adds; chasing where the hand went during the gap would
  add up to ``v_max`` · 20 ms (8 mm) at once. ``max_ee_travel_first_100ms_after_resume_mm`` is the
  EE's whole travel in the 100 ms after the resume, for scale;
* ``violations`` (the sim driver's refused commands), ``deadline_misses`` and their share
  of the control cycles, payloads rejected per reason;
* RSS of every process (each router and station incarnation too) at its start (20 s after it
  started, when it is warm), once a minute and at its end, and the growth; targets for 10
  minutes: 0 violations, 0 jumps > 1 mm, RSS growth ≤ 5 %.
"""

from __future__ import annotations

import argparse
import collections
import logging
import os
import random
import signal
import tempfile
import time
from pathlib import Path

import numpy as np

from experiment.bench.stats import percentile
from experiment.live import Checklist, LiveSite, rss_kib
from experiment.processes import Process
from shared.messages import Mode

log = logging.getLogger("hmi.bench.soak")

ROBOT = "soak0"
WARMUP_S, QUIET_END_S, MIN_GAP_S = 20.0, 10.0, 5.0
DOWN_S = (0.3, 2.0)
RSS_EVERY_S = 5.0
#: an incarnation's RSS counts as "start" once it has run this long (imports, first frames, caches)
RSS_WARM_S = 20.0
MAX_JUMP_MM, MAX_RSS_GROWTH_PCT = 1.0, 5.0
KINDS = ("station_stopped", "router_restarted")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--minutes", type=float, default=10.0, help="soak duration (default 10 minutes)")
    parser.add_argument("--source", default="synthetic:operator",
                        help="station source (default synthetic:operator; synthetic:wave also works)")
    parser.add_argument("--dropout-every", type=float, default=15.0, metavar="S",
                        help="mean time between dropouts (default 15 s)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the dropouts and the first station (default 0)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="keep the logs and the site's telemetry in DIR (default: a temporary directory)")


class Incarnations:
    """RSS samples of each process incarnation: name → list of {started, samples[(t, kib)]}."""

    def __init__(self):
        self.runs: dict[str, list[dict]] = collections.defaultdict(list)

    def started(self, name: str, pid: int) -> None:
        self.runs[name].append({"pid": pid, "t0": time.monotonic(), "samples": []})

    def sample(self, name: str) -> None:
        run = self.runs[name][-1]
        kib = rss_kib(run["pid"])
        if kib is not None:
            run["samples"].append((time.monotonic() - run["t0"], kib))

    def summary(self) -> dict:
        out = {}
        for name, runs in self.runs.items():
            rows = []
            for run in runs:
                warm = [kib for t, kib in run["samples"] if t >= RSS_WARM_S]
                rows.append({"lived_s": round(run["samples"][-1][0], 1) if run["samples"] else 0.0,
                             "rss_start_kib": warm[0] if warm else None, "rss_end_kib": warm[-1] if warm else None,
                             "rss_growth_pct": round(100.0 * (warm[-1] - warm[0]) / warm[0], 2) if len(warm) >= 2
                             else None,
                             "rss_kib_each_minute": [kib for t, kib in run["samples"] if t >= 60.0 and t % 60.0 < RSS_EVERY_S]})
            out[name] = rows
        return out


def run(args: argparse.Namespace) -> dict:
    if not 0.5 <= args.minutes <= 24 * 60 or not args.dropout_every >= MIN_GAP_S:
        raise SystemExit(f"hmi-bench soak: --minutes within 0.5..1440, --dropout-every >= {MIN_GAP_S:g} s")
    with tempfile.TemporaryDirectory(prefix="hmi-soak-") as tmp:
        out = Path(args.out or tmp)
        result = _soak(args, out)
        result["logs"] = str(out) if args.out else "(temporary, removed)"
    return result


def _station(live: LiveSite, source: str, seed: int, out: Path) -> Process:
    return Process("hmi-station", ["--source", source, "--seed", str(seed), "--robot", ROBOT, "--no-view",
                                   "--connect", live.endpoint], log_file=out / "station.log").start()


def _soak(args: argparse.Namespace, out: Path) -> dict:
    rng = random.Random(args.seed)
    rss = Incarnations()
    dropouts: list[dict] = []
    seed = args.seed
    with LiveSite(out, ROBOT) as live:
        rss.started("site", live.site.proc.pid)
        rss.started("router", live.router.proc.pid)
        station = _station(live, args.source, seed, out)
        rss.started("station", station.proc.pid)
        shifts = 1
        t_start = time.monotonic()
        t_end = t_start + 60.0 * args.minutes
        next_dropout = t_start + WARMUP_S + rng.expovariate(1.0 / args.dropout_every)
        next_rss = t_start
        try:
            while (now := time.monotonic()) < t_end:
                if not station.alive():  # the operator is done: the next shift
                    log.info("station ended (exit %s); shift %d", station.proc.returncode, shifts + 1)
                    seed += 1
                    station = _station(live, args.source, seed, out)
                    rss.started("station", station.proc.pid)
                    shifts += 1
                if now >= next_rss:
                    for name in ("site", "router", "station"):
                        rss.sample(name)
                    next_rss += RSS_EVERY_S
                if now >= next_dropout and now < t_end - QUIET_END_S:
                    dropouts.append(_inject(rng.choice(KINDS), rng.uniform(*DOWN_S), live, station, rss))
                    next_dropout = time.monotonic() + max(MIN_GAP_S, rng.expovariate(1.0 / args.dropout_every))
                time.sleep(0.1)
            for name in ("site", "router", "station"):
                rss.sample(name)
            t_soak_end = time.time()  # what follows (the station stopping) is not the soak's
        finally:
            station.stop()
        code = live.stop_site()
        records = [r for r in live.jsonl_records() if r["state"]["t"] <= t_soak_end]
    result = _analyse(records, dropouts)
    result.update({
        "config": {"minutes": args.minutes, "source": args.source, "dropout_every_s": args.dropout_every,
                   "seed": args.seed},
        "station_shifts": shifts,
        "site_alive_at_end": code == 0,  # it ran to the end and stopped cleanly on SIGTERM
        "site_exit_code": code,
        "rss": rss.summary(),
    })
    result["failures"] = _failures(result)
    result["passed"] = not result["failures"]
    result["targets"] = {"violations": 0, "ee_jump_on_resume_mm_max": MAX_JUMP_MM,
                         "rss_growth_pct_max": MAX_RSS_GROWTH_PCT}
    return result


def _inject(kind: str, down_s: float, live: LiveSite, station: Process, rss: Incarnations) -> dict:
    """One dropout of ``kind`` for ``down_s``; its wall-clock span (UNIX s, the telemetry's clock)."""
    log.info("dropout: %s for %.2f s", kind, down_s)
    t0 = time.time()
    if kind == "station_stopped":
        os.kill(station.proc.pid, signal.SIGSTOP)
        time.sleep(down_s)
        os.kill(station.proc.pid, signal.SIGCONT)
    else:
        rss.sample("router")
        live.router.kill()
        time.sleep(down_s)
        live.router.start()
        rss.started("router", live.router.proc.pid)
    return {"kind": kind, "t0": t0, "t1": time.time(), "down_s": round(down_s, 3)}


def _analyse(records: list[dict], dropouts: list[dict]) -> dict:
    states = [r["state"] for r in records]
    t = np.array([s["t"] for s in states])
    ee = np.array([s["ee_position_m"] for s in states])
    tracking = np.array([s["mode"] == Mode.TRACK for s in states])
    holds = [i for i in range(1, len(states)) if tracking[i - 1] and states[i]["mode"] == Mode.HOLD]
    resumes = [i for i in range(2, len(states)) if tracking[i] and not tracking[i - 1]]
    jumps, travels = [], []
    for i in resumes:
        extrapolated = ee[i - 1] + (ee[i - 1] - ee[i - 2]) * (t[i] - t[i - 1]) / max(t[i - 1] - t[i - 2], 1e-6)
        jumps.append(float(np.linalg.norm(ee[i] - extrapolated)) * 1e3)
        window = ee[(t >= t[i]) & (t <= t[i] + 0.1)]
        travels.append(float(np.max(np.linalg.norm(window - ee[i - 1], axis=1))) * 1e3)

    def during_dropout(time_s: float) -> bool:
        return any(d["t0"] <= time_s <= d["t1"] + 3.0 for d in dropouts)

    other_holds = collections.Counter(states[i]["reason"] for i in holds if not during_dropout(t[i]))
    recovered = sum(bool(np.any(tracking[(t > d["t1"]) & (t <= d["t1"] + 15.0)])) for d in dropouts)
    counters = records[-1]["counters"] if records else {}
    cycles = counters.get("cycles") or 0
    return {
        "duration_s": round(float(t[-1] - t[0]), 1) if len(t) else 0.0,
        "dropouts_injected": len(dropouts),
        "dropouts_by_kind": dict(collections.Counter(d["kind"] for d in dropouts)),
        "dropout_down_s_total": round(sum(d["down_s"] for d in dropouts), 2),
        "dropouts_recovered": recovered,
        "holds_entered": len(holds),
        "holds_from_dropouts": len(holds) - sum(other_holds.values()),
        "other_holds_by_reason": dict(other_holds),
        "resumes": len(resumes),
        "max_ee_jump_on_resume_mm": round(max(jumps), 4) if jumps else None,
        "ee_jumps_over_1mm": sum(j > MAX_JUMP_MM for j in jumps),
        "median_ee_jump_on_resume_mm": percentile(jumps, 50, 4),
        "max_ee_travel_first_100ms_after_resume_mm": round(max(travels), 3) if travels else None,
        "tracking_share_pct": round(100.0 * float(np.mean(tracking)), 1) if len(tracking) else 0.0,
        "violations": max((s.get("violations") or 0) for s in states) if states else None,
        "fault_states": sum(s["mode"] == Mode.FAULT for s in states),
        "deadline_misses": counters.get("overruns"),
        "deadline_miss_pct": round(100.0 * counters.get("overruns", 0) / cycles, 4) if cycles else None,
        "control_cycles": cycles,
        "hand_samples_accepted": counters.get("accepted"),
        "rejected_by_reason": counters.get("rejected_by_reason"),
    }


def _failures(r: dict) -> list[str]:
    checks = Checklist()
    checks.site_survived(r)
    checks.need(r["fault_states"] == 0, f"{r['fault_states']} FAULT states")
    checks.need(r["ee_jumps_over_1mm"] == 0, f"{r['ee_jumps_over_1mm']} EE jumps > {MAX_JUMP_MM} mm on resume "
                                              f"(max {r['max_ee_jump_on_resume_mm']})")
    checks.need(r["dropouts_recovered"] == r["dropouts_injected"],
                f"only {r['dropouts_recovered']} of {r['dropouts_injected']} dropouts recovered")
    for name, runs in r["rss"].items():
        for k, run in enumerate(runs):
            growth = run["rss_growth_pct"]
            checks.need(growth is None or growth <= MAX_RSS_GROWTH_PCT, f"{name} #{k + 1} RSS grew {growth} %")
    checks.need(r["rss"]["site"][0]["rss_growth_pct"] is not None, "site RSS not measured")
    return checks.failed
