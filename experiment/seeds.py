"""``hmi-test-seeds``: the experiment on the test seeds, written where the README reads it.

The test seeds 1–20 were never used for tuning (the AMT design study uses 100–139, the tracking
benchmarks 1000–1009). This command runs every method on each of them in lock-step (the same
trials as ``hmi-demo --lockstep --trials 20 --mapping all --max-trial-s 150``, ``--jobs`` at a
time) and writes, in ``--out`` (default ``docs/test-seeds``): ``results.json`` in hmi-demo's
format, every trial without its time series; ``table.md``, the table of means with their
intervals; and the figures. ``--readme`` puts the same table into the README between its
``<!-- test-seeds table -->`` markers. ``--from FILE`` writes the summary, table and figures
again from a results file's trials without running them (the figures then have no paths).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from experiment import figures, report, trial
from shared.logs import setup_logging

log = logging.getLogger("hmi.test_seeds")

SEEDS = range(1, 21)
MAX_TRIAL_S = 150.0
COMMAND = "hmi-test-seeds"


def _run(job: tuple[str, int]) -> trial.TrialResult:
    from experiment import lockstep

    mapping, seed = job
    r = lockstep.run_trial(mapping, seed, max_time_s=MAX_TRIAL_S)
    log.info("%s seed %d: %.1f s, x %.2f mm, y %.2f mm, %.2f deg%s", mapping, seed, r.time_s, r.error_x_mm,
             r.error_y_mm, r.error_rotation_deg, "" if r.completed else " (NOT COMPLETED)")
    return r


def run(jobs: int, seeds=SEEDS) -> list[trial.TrialResult]:
    """Every method on every seed, lock-step, ``jobs`` trials at a time, in (seed, method) order."""
    work = [(mapping, seed) for seed in seeds for mapping in trial.MAPPINGS]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        return list(pool.map(_run, work))


def _cpu_time_s() -> float:
    """CPU time of this process and of its finished children (the trials' processes)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def replace_table(readme: Path, table_md: str) -> None:
    """Put ``table_md`` between the README's test-seeds markers (both must be there, once)."""
    text = readme.read_text()
    begin, end = report.TABLE_BEGIN, report.TABLE_END
    if text.count(begin) != 1 or text.count(end) != 1 or text.index(begin) > text.index(end):
        raise ValueError(f"{readme}: needs one {begin} line before one {end} line")
    head, rest = text.split(begin)
    _, tail = rest.split(end)
    readme.write_text(f"{head}{begin}\n{table_md}{end}{tail}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=COMMAND, description=__doc__.split("\n\n")[0],
                                epilog="Example: hmi-test-seeds --jobs 2 --readme README.md")
    p.add_argument("--out", type=Path, default=Path("docs/test-seeds"),
                   help="where results.json, table.md and the figures go (default docs/test-seeds)")
    p.add_argument("--readme", type=Path, help="also put the table into this README, between its markers")
    p.add_argument("--jobs", type=int, default=2, help="trials run at a time, one process each (default 2)")
    p.add_argument("--from", dest="source", type=Path, metavar="FILE",
                   help="re-summarise this results.json's trials instead of running them")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not 1 <= args.jobs <= 64:
        parser.error("--jobs must be within 1..64")
    if args.readme is not None and not args.readme.is_file():
        parser.error(f"--readme {args.readme}: no such file")
    setup_logging(args.log_level)
    start = time.perf_counter()
    if args.source is not None:
        try:
            doc = json.loads(args.source.read_text())
            results = [report.trial_from_dict(t) for t in doc["trials"]]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            parser.error(f"--from {args.source}: not a results file ({exc})")
        extra = {k: v for k, v in doc.items() if k not in ("summary", "trials")}
    else:
        results = run(args.jobs)
        extra = {"runner": "lockstep", "world": "kinematic", "seeds": list(SEEDS), "command": COMMAND,
                 "run_time_s": round(time.perf_counter() - start, 1),
                 "cpu_time_s": round(_cpu_time_s(), 1), "recordings": []}
    summary = report.write(results, args.out, extra=extra, traces=False)
    figures.draw(results, args.out)
    table_md = report.markdown_table(summary)
    (args.out / "table.md").write_text(table_md)
    if args.readme is not None:
        try:
            replace_table(args.readme, table_md)
        except ValueError as exc:
            parser.error(str(exc))
    print(report.table(summary))
    print(f"results, table.md and figures in {args.out}/" + (f"; the table in {args.readme}" if args.readme else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
