"""``hmi-demo``: the paper's pick-and-place experiment, AMT against the baselines (§6).

By default the distributed run: for each trial, a router, the robot site and the operator
station start as separate processes on loopback, and the simulated operator does the task
through the whole pipeline; three seeds of AMT and of position control (the paper's baseline),
so that AMT's time over position control's comes with a paired interval (``experiment.report``),
and the machine's load beside the times (the site's missed deadlines, the station's frame rate). ``--lockstep`` runs the same code in one process on a simulated
clock (deterministic, faster than real time). Results go to ``--out``: ``results.json``,
figures like the paper's Fig. 7 and Fig. 8 and Table 2, the process logs and, for a distributed
run, an MCAP recording of each trial (``<mapping>-<seed>.mcap``, see ``hmi-record``: open it in
Foxglove, or drive a site with ``hmi-replay``); a table of means beside the paper's and the
comparison in words are printed at the end.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from experiment import figures, report, trial
from robot_site.drivers.sim_config import WORLD_KINDS
from shared.logs import setup_logging

log = logging.getLogger("hmi.demo")

#: the --mapping choices that run several methods
GROUPS = {"paper": ["amt", "position"], "both": ["amt", "direct"], "all": list(trial.MAPPINGS)}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hmi-demo", description=__doc__.split("\n\n")[0],
                                epilog="Example: hmi-demo --lockstep --trials 5 --mapping all --out out/exp")
    p.add_argument("--trials", type=int, default=3,
                   help="trials (seeds) per method (default 3; one trial gives no interval)")
    p.add_argument("--mapping", choices=[*trial.MAPPINGS, *GROUPS], default="paper",
                   help="amt, direct (velocity, scale 1), position (the paper's baseline), paper (amt and "
                   "position: the default), both (amt and direct) or all three")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output directory (default out/demo)")
    p.add_argument("--lockstep", action="store_true",
                   help="one process, simulated clock, deterministic (default: separate processes, real time)")
    p.add_argument("--world", choices=WORLD_KINDS, default="kinematic",
                   help="the site's simulated world: kinematic (default, faster) or mujoco (physics)")
    p.add_argument("--seed", type=int, default=1, help="seed of the first trial; trial i uses seed+i (default 1)")
    p.add_argument("--max-trial-s", type=float, default=trial.MAX_TRIAL_S,
                   help=f"stop a trial that has not finished after this long (default {trial.MAX_TRIAL_S:g} s)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    return p


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not 1 <= args.trials <= 100:
        parser.error("--trials must be within 1..100")
    if args.max_trial_s <= 0:
        parser.error("--max-trial-s must be > 0")
    if args.seed < 0:
        parser.error("--seed must be >= 0")
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        parser.error(f"--out {args.out}: {exc.strerror}")
    setup_logging(args.log_level)
    mappings = GROUPS.get(args.mapping, [args.mapping])
    runner = "lockstep" if args.lockstep else "distributed"
    results, recordings = [], []
    start, start_cpu = time.perf_counter(), time.process_time()
    for i in range(args.trials):
        for mapping in mappings:
            seed = args.seed + i
            log.info("trial %d/%d, %s, seed %d (%s, %s world)", i + 1, args.trials, mapping, seed, runner, args.world)
            if args.lockstep:
                from experiment import lockstep

                r = lockstep.run_trial(mapping, seed, max_time_s=args.max_trial_s, world=args.world)
            else:
                from experiment import distributed

                recording = args.out / f"{mapping}-{seed}.mcap"
                r = distributed.run_trial(mapping, seed, args.out / "logs", max_time_s=args.max_trial_s,
                                          world=args.world, mcap=recording)
                recordings.append(recording.name)
            load = "" if r.load is None else (f"; load: site missed {r.load['site_deadline_miss_pct']:.1f} % of "
                                              f"its deadlines, station {r.load['station_fps']:.1f} fps")
            log.info("  %s: x %.2f mm, y %.2f mm, rotation %.2f deg, %.1f s, %d corrections%s%s",
                     mapping, r.error_x_mm, r.error_y_mm, r.error_rotation_deg, r.time_s, r.corrections,
                     "" if r.completed else " (NOT COMPLETED)", load)
            results.append(r)
    run_time_s, cpu_time_s = time.perf_counter() - start, time.process_time() - start_cpu
    command = " ".join(["hmi-demo", *(sys.argv[1:] if argv is None else argv)])
    summary = report.write(results, args.out, extra={
        "runner": runner, "world": args.world, "seeds": [args.seed + i for i in range(args.trials)],
        "command": command, "run_time_s": round(run_time_s, 1), "cpu_time_s": round(cpu_time_s, 1),
        "recordings": recordings})
    figures.draw(results, args.out)
    print(report.table(summary))
    print(f"{len(results)} trials ({runner}, {args.world} world) in {run_time_s:.1f} s of wall-clock time, "
          f"{cpu_time_s:.1f} s of this process's CPU time")
    print(f"results and figures in {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
