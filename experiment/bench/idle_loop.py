"""The bare-stack baseline of the control loop's deadline misses: ``hmi-site``'s own
:class:`~robot_site.control.runtime.FixedRateLoop` with an empty body, as a process of its own, so that a
benchmark runs it beside the site under the same load and prints the ratio of the two.

``python -m experiment.bench.idle_loop --rate 500 --seconds 10`` prints one JSON document
``{"rate_hz", "rt_priority", "cycles", "overruns", "miss_pct"}`` (``rt_priority`` as granted: 0 when
SCHED_FIFO was refused).
"""

from __future__ import annotations

import argparse
import json
import threading

from robot_site.control.runtime import FixedRateLoop


def run(rate_hz: float, seconds: float, rt_priority: int = 0) -> dict:
    loop = FixedRateLoop(rate_hz, rt_priority)
    loop.run(lambda: None, threading.Event(), seconds)
    return {"rate_hz": rate_hz, "rt_priority": loop.rt_priority, "cycles": loop.cycles, "overruns": loop.overruns,
            "miss_pct": round(100.0 * loop.overruns / max(1, loop.cycles), 3)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m experiment.bench.idle_loop", description=__doc__.split("\n\n")[0])
    p.add_argument("--rate", type=float, default=500.0, help="loop rate (Hz, default 500)")
    p.add_argument("--seconds", type=float, default=10.0, help="how long (s, default 10)")
    p.add_argument("--rt-priority", type=int, default=0, metavar="N",
                   help="SCHED_FIFO priority as hmi-site's --rt-priority (default 0: the normal scheduler)")
    args = p.parse_args(argv)
    if not 10.0 <= args.rate <= 10000.0 or not 0.0 < args.seconds <= 3600.0 or not 0 <= args.rt_priority <= 99:
        p.error("--rate within [10, 10000], --seconds within (0, 3600], --rt-priority within [0, 99]")
    print(json.dumps(run(args.rate, args.seconds, args.rt_priority)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
