"""``hmi-bench``: benchmark commands. Each prints one JSON document on stdout; logs go to stderr.

Every benchmark is a module of :mod:`experiment.bench` with ``configure(parser)`` (its flags) and
``run(args) -> dict``; ``run`` raises ``SystemExit("message")`` for arguments it refuses (exit
status 2). :data:`BENCHMARKS` names them for the command line; a benchmark's module is imported
only when the command line chooses it, so that ``hmi-bench --help`` imports none and a benchmark
only what it needs.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys

from shared.logs import setup_logging

#: command name → (its benchmark module's name, one-line summary for ``--help``)
BENCHMARKS: dict[str, tuple[str, str]] = {
    "transport": ("experiment.bench.transport", "one-way latency of HandSamples through the router vs raw Zenoh bytes"),
    "tracking": ("experiment.bench.tracking",
                 "station accuracy per filter (none, kf, pf) against rendered ground truth"),
    "station": ("experiment.bench.station", "station per-stage time per 640x480 frame"),
    "site": ("experiment.bench.site", "site control-cycle compute time and deadline misses"),
    "e2e": ("experiment.bench.e2e", "frame capture to first joint command through the router"),
    "latency": ("experiment.bench.latency",
                "hand onset to arm moving, stage by stage, against the arm's physical limit (kinematic and FR3)"),
    "soak": ("experiment.bench.soak", "station, router and site for N minutes with link dropouts"),
    "fuzz": ("experiment.bench.fuzz", "100,000 random and mutated payloads at a running site, a station interleaved"),
    "flood": ("experiment.bench.flood",
              "20,000 hand samples per second at a running site through the capping router: misses, newest only, RSS"),
    "fleet": ("experiment.bench.fleet", "N station/site pairs (30 Hz hand, 50 Hz state each) through one router"),
    "calibration": ("experiment.bench.calibration",
                    "gloves of other colours: default thresholds against colour calibration"),
    "amt-study": ("experiment.bench.amt_study",
                  "AMT design study on the training seeds 100-139: Pareto front of time against error"),
}


class _BenchmarkParser(argparse.ArgumentParser):
    """A benchmark's sub-command: imports the benchmark's module and adds its flags
    (``configure``) when it parses, that is when the command line chooses this benchmark."""

    def __init__(self, *args, module: str, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._module_name: str | None = module

    def parse_known_args(self, args=None, namespace=None):
        if self._module_name is not None:
            module = importlib.import_module(self._module_name)
            self._module_name = None
            self.set_defaults(_module=module)
            module.configure(self)
        return super().parse_known_args(args, namespace)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hmi-bench", description=__doc__.splitlines()[0])
    p.add_argument("--log-level", default="warning", choices=["debug", "info", "warning", "error"])
    sub = p.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True, parser_class=_BenchmarkParser)
    for name, (module, summary) in BENCHMARKS.items():
        sub.add_parser(name, help=summary, description=summary, module=module)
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
