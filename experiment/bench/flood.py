"""``hmi-bench flood``: ≥ 20,000 hand samples per second for 10 s at a running ``hmi-site`` through a
real router (``experiment.hardening.flood``).

Router and site (simulated arm) run as subprocesses on a free loopback port, the router with the
shipped ``deploy/router.json5``, which caps the hand stream at 50 samples a second from each station
(``--uncapped``: the same router without the cap, to measure the site's own intake against the
whole flood; ``--flooder-nice 19``: the flooding thread yields the CPU to the rest, to tell what the
sender's own CPU costs the site on a small machine). The JSON has the rate achieved, the cap (``cap_hz``, null without) and the rate of
hand samples that reached the site (``site_received_hz``, from its own counters), the site's
deadline misses during the flood and during a 30 Hz baseline against a bare loop's in the same run
(and their ratios), how many samples it accepted, superseded and actually stepped with, how far
the sample it used lagged the newest one that could reach it (median, p99, first and last second;
and behind the newest one sent), the e-stop latency, the CPU of the site, the router and the
flooder, the site's and router's RSS every second and their growth, and ``failures`` against the
targets (≤ 1 % misses and ≤ 2 × the idle loop's, e-stop ≤ 20 ms, lag p99 ≤ 10 ms, TRACK
throughout, no memory growth beyond 5 %).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from experiment.hardening import flood
from experiment.live import LiveSite


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rate", type=float, default=20_000.0, help="hand samples per second (default 20000)")
    parser.add_argument("--seconds", type=float, default=10.0, help="flood duration (default 10 s)")
    parser.add_argument("--baseline", type=float, default=3.0, help="30 Hz baseline before the flood (default 3 s)")
    parser.add_argument("--rt-priority", type=int, default=0, metavar="N",
                        help="the site's (and the idle loop's) SCHED_FIFO priority, hmi-site --rt-priority "
                        "(default 0: the normal scheduler)")
    parser.add_argument("--flooder-nice", type=int, default=0, metavar="N",
                        help="nice value of the flooding thread during the flood (default 0; 19: the site, the "
                        "router and the idle loop get the CPU first), to tell the sender's own CPU from the rest")
    parser.add_argument("--uncapped", action="store_true",
                        help="run the router without the shipped cap on the hand stream (the whole flood reaches the site)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="keep the site's and router's logs and telemetry in DIR (default: a temporary directory)")


def run(args: argparse.Namespace) -> dict:
    if not 30.0 <= args.rate <= 200_000.0 or not 1.0 <= args.seconds <= 3600.0 or not 0.0 < args.baseline <= 600.0 \
            or not 0 <= args.rt_priority <= 99 or not 0 <= args.flooder_nice <= 19:
        raise SystemExit("hmi-bench flood: --rate within 30..200000, --seconds within 1..3600, --baseline within (0, 600], "
                         "--rt-priority within 0..99, --flooder-nice within 0..19")
    with tempfile.TemporaryDirectory(prefix="hmi-flood-") as tmp:
        out = Path(args.out or tmp)
        with LiveSite(out, "flood0", ["--rt-priority", str(args.rt_priority)], capped=not args.uncapped) as live:
            result = flood.run_flood(live, flood.FloodConfig(args.rate, args.seconds, args.baseline,
                                                             rt_priority=args.rt_priority,
                                                             flooder_nice=args.flooder_nice))
        result["failures"] = flood.failures(result)
        result["passed"] = not result["failures"]
        result["targets"] = {"deadline_miss_pct_max": flood.MAX_MISS_PCT, "rss_growth_pct_max": flood.MAX_RSS_GROWTH_PCT,
                             "used_sample_lag_p99_ms_max": flood.MAX_LAG_P99_MS,
                             "estop_latency_ms_max": flood.MAX_ESTOP_LATENCY_MS,
                             "deadline_miss_to_idle_ratio_max": flood.MAX_MISS_TO_IDLE}
        result["logs"] = str(out) if args.out else "(temporary, removed)"
    return result
