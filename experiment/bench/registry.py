"""``hmi-bench``: benchmark commands. Each prints one JSON document on stdout; logs go to stderr.

Every benchmark is a module of :mod:`experiment.bench` with ``configure(parser)`` (its flags) and
``run(args) -> dict``; ``run`` raises ``SystemExit("message")`` for arguments it refuses (exit
status 2). :data:`BENCHMARKS` names them for the command line.
"""

from __future__ import annotations

import argparse
import json
import sys
from types import ModuleType

from experiment.bench import amt_study, calibration, e2e, fleet, flood, fuzz, site, soak, station, tracking, transport
from shared.logs import setup_logging

#: command name → (benchmark module, one-line summary for ``--help``)
BENCHMARKS: dict[str, tuple[ModuleType, str]] = {
    "transport": (transport, "one-way latency of HandSamples through the router vs raw Zenoh bytes"),
    "tracking": (tracking, "station accuracy per filter (none, kf, pf) against rendered ground truth"),
    "station": (station, "station per-stage time per 640x480 frame"),
    "site": (site, "site control-cycle compute time and deadline misses"),
    "e2e": (e2e, "frame capture to first joint command through the router"),
    "soak": (soak, "station, router and site for N minutes with link dropouts"),
    "fuzz": (fuzz, "100,000 random and mutated payloads at a running site, a station interleaved"),
    "flood": (flood, "20,000 hand samples per second at a running site through the capping router: misses, newest only, RSS"),
    "fleet": (fleet, "N station/site pairs (30 Hz hand, 50 Hz state each) through one router"),
    "calibration": (calibration, "gloves of other colours: default thresholds against colour calibration"),
    "amt-study": (amt_study, "AMT design study on the training seeds 100-139: Pareto front of time against error"),
}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hmi-bench", description=__doc__.splitlines()[0])
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])
    sub = p.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name, (module, summary) in BENCHMARKS.items():
        sp = sub.add_parser(name, help=summary, description=summary)
        sp.set_defaults(_module=module)
        module.configure(sp)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    setup_logging(args.log_level)
    try:
        result = args._module.run(args)
    except SystemExit as exc:  # a benchmark refusing its arguments (or a run it cannot carry out)
        if not isinstance(exc.code, str):
            raise
        print(exc.code, file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
