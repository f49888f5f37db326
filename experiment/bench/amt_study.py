"""``hmi-bench amt-study``: a design study of the AMT interface's parameters (paper §5.1, §6).

Lock-step trials of the pick-and-place task (``experiment.lockstep``) with the frozen simulated
operator, on the **training seeds 100–139 only** (the README's seeds 1–5 and every other seed stay
for testing). Only the interface is searched, never the operator or the task:

1. **Screening**: every candidate of :data:`CANDIDATES` (a designed grid over the shape of K(d):
   fine and coarse scales, where K changes between them, K when the marker is unseen, and the
   rotation scales with them) and both baselines (``direct``: velocity, K = 1; ``position``: the
   paper's baseline) on the screening seeds (default 100–104).
2. **Confirmation**: the ``--confirm`` best candidates of the screening (feasible ones first, then
   by mean time) and both baselines on all ``--seeds`` (default 100–139).

A candidate is *feasible* on a set of seeds when its mean x, y and rotation errors are each no
worse than those of the faster baseline on the same seeds; the objective is its mean time. The
chosen candidate is the feasible confirmed one with the least mean time (if none is feasible: the
confirmed one with the least mean time, reported as infeasible). The dead bands, the saturation
and the velocity window are not searched: direct mapping shares them (it is AMT with K = 1), so
changing them would change the baseline it is compared with.

Outputs: one JSON document on stdout (every candidate's means on the screening and, if
confirmed, on all seeds; the baselines; the Pareto front of mean time against mean translation
error ``(x + y) / 2``; the chosen settings), the same written to ``--out``/``amt_study.json``,
and the front as ``--out``/``amt_study_front.png``. Every trial's summary is appended to
``--cache`` (JSON lines) as it finishes; a run with the same cache reuses them (the study can be
stopped and continued).
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

log = logging.getLogger("hmi.bench.amt_study")

TRAINING_SEEDS = range(100, 140)
BASELINES = ("direct", "position")
ERRORS = ("error_x_mm", "error_y_mm", "error_rotation_deg")


def _candidate(far_m: float, fine: float, coarse: float, neutral: float) -> dict:
    """AMT settings (dotted keys) of one grid point: K from ``fine`` at ``d ≤ 0.13 m`` (the TCP at
    the object) to ``coarse`` at ``d ≥ far_m``; K_rot from min(fine, 0.7) to min(coarse, 1.5); unseen: ``neutral``
    (and K_rot coarse if ``neutral`` is the coarse scale, else 1)."""
    rot_coarse = min(coarse, 1.5)
    return {"amt.scale_fine": fine, "amt.scale_coarse": coarse, "amt.scale_neutral": neutral,
            "amt.distance_near_m": 0.13, "amt.distance_far_m": far_m,
            "amt.rot_scale_fine": min(0.7, fine), "amt.rot_scale_coarse": rot_coarse,
            "amt.rot_scale_neutral": rot_coarse if neutral == coarse else 1.0}


#: The searched candidates: the shipped configuration before the study (``c00``), then a grid.
#: The EE camera sees its marker at d = 0.12–0.14 m with the TCP at the object and 0.20–0.25 m at
#: the travel height (0.06 m above the block), never further; it does not see it for a third of
#: the approach and the transport and during the lift (the held block hides the target).
CANDIDATES: dict[str, dict] = {
    "c00": {"amt.scale_fine": 0.3, "amt.scale_coarse": 2.5, "amt.scale_neutral": 1.0, "amt.distance_near_m": 0.15,
            "amt.distance_far_m": 0.45, "amt.rot_scale_fine": 0.5, "amt.rot_scale_coarse": 1.0,
            "amt.rot_scale_neutral": 1.0},
    **{f"c{i + 1:02d}": _candidate(*point) for i, point in enumerate(
        (far, fine, coarse, neutral) for far in (0.20, 0.25) for fine in (0.5, 1.0)
        for coarse, neutral in ((1.5, 1.5), (2.5, 2.5), (2.5, 1.0)))},
    # a second round, added after the first screening trials of c00-c03 (K ranging over 3-8x
    # lost the operator in several trials): a gentle K(d) and a constant scale
    "c13": _candidate(0.20, 0.8, 1.25, 1.25),
    "c14": _candidate(0.20, 1.5, 1.5, 1.5),
    # a third round, once the velocity mappings kept every movement (no saturation at a brisk
    # reach, the lead over the arm kept): the coarse gains again, up to 4
    "c15": _candidate(0.20, 1.0, 2.0, 2.0),
    "c16": _candidate(0.20, 1.0, 3.0, 3.0),
    "c17": _candidate(0.20, 0.8, 4.0, 4.0),
    "c18": _candidate(0.20, 2.0, 2.0, 2.0),
}


def _seeds(text: str) -> list[int]:
    try:
        lo, _, hi = text.partition("-")
        seeds = list(range(int(lo), int(hi or lo) + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seeds as FIRST-LAST, got {text!r}") from None
    if not seeds:
        raise argparse.ArgumentTypeError(f"empty seed range {text!r}")
    return seeds


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--screen-seeds", type=_seeds, default=_seeds("100-104"),
                        help="screening seeds, FIRST-LAST within 100-139 (default 100-104)")
    parser.add_argument("--seeds", type=_seeds, default=_seeds("100-139"),
                        help="confirmation seeds, FIRST-LAST within 100-139 (default 100-139)")
    parser.add_argument("--confirm", type=int, default=2, help="candidates confirmed on all --seeds (default 2)")
    parser.add_argument("--jobs", type=int, default=2, help="trials run in parallel, 1-2 (default 2)")
    parser.add_argument("--candidates", default="", metavar="NAMES",
                        help=f"comma-separated subset of the candidates ({', '.join(CANDIDATES)}; default all)")
    parser.add_argument("--max-trial-s", type=float, default=240.0, help="a trial's time limit (default 240 s)")
    parser.add_argument("--cache", type=Path, default=Path("out/amt-study/trials.jsonl"),
                        help="trial summaries, JSON lines, reused (default out/amt-study/trials.jsonl)")
    parser.add_argument("--out", type=Path, default=Path("out/amt-study"),
                        help="directory for amt_study.json and amt_study_front.png (default out/amt-study)")


def _trial(job: tuple[str, str, dict, int, float]) -> dict:
    from experiment import lockstep

    name, mapping, settings, seed, max_time_s = job
    summary = lockstep.run_trial(mapping, seed, max_time_s=max_time_s, settings=settings).summary()
    return {"name": name, "seed": seed, **summary}


def _key(name: str, seed: int) -> str:
    return f"{name}@{seed}"


def _means(records: dict[str, dict], name: str, seeds: list[int]) -> dict | None:
    rows = [records.get(_key(name, s)) for s in seeds]
    if any(r is None for r in rows):
        return None
    out = {m: round(statistics.fmean(r[m] for r in rows), 3) for m in (*ERRORS, "time_s", "clutches", "corrections")}
    out["translation_error_mm"] = round((out["error_x_mm"] + out["error_y_mm"]) / 2, 3)
    out["completed"] = sum(r["completed"] for r in rows)
    out["trials"] = len(rows)
    if name not in BASELINES:
        out["scale_fraction"] = {band: round(statistics.fmean(r["scale_fraction"][band] for r in rows), 3)
                                 for band in rows[0]["scale_fraction"]}
    return out


def _feasible(m: dict, baseline: dict) -> bool:
    return all(m[e] <= baseline[e] for e in ERRORS)


class _Runner:
    """Runs the trials that the cache does not hold, ``jobs`` at a time, appending each to it."""

    def __init__(self, cache: Path, jobs: int, max_time_s: float):
        self.cache, self.jobs, self.max_time_s = cache, jobs, max_time_s
        self.records: dict[str, dict] = {}
        if cache.exists():
            for line in cache.read_text().splitlines():
                if line.strip():
                    r = json.loads(line)
                    self.records[_key(r["name"], r["seed"])] = r
        cache.parent.mkdir(parents=True, exist_ok=True)

    def run(self, names: list[str], seeds: list[int]) -> None:
        jobs = []
        for name in names:
            mapping, settings = (name, {}) if name in BASELINES else ("amt", CANDIDATES[name])
            jobs += [(name, mapping, settings, s, self.max_time_s) for s in seeds
                     if _key(name, s) not in self.records]
        if not jobs:
            return
        log.warning("running %d trials (%d already in %s)", len(jobs), len(self.records), self.cache)
        with ProcessPoolExecutor(max_workers=self.jobs) as pool, self.cache.open("a") as f:
            for future in as_completed([pool.submit(_trial, j) for j in jobs]):
                r = future.result()
                self.records[_key(r["name"], r["seed"])] = r
                f.write(json.dumps(r) + "\n")
                f.flush()
                log.warning("%s seed %d: %.1f s, x %.2f y %.2f mm, %.2f deg", r["name"], r["seed"], r["time_s"],
                            r["error_x_mm"], r["error_y_mm"], r["error_rotation_deg"])


def _stage(runner: _Runner, names: list[str], seeds: list[int]) -> tuple[dict, str, dict]:
    """Means of ``names`` and the baselines on ``seeds``; the faster baseline and its means."""
    runner.run(["direct", *names], seeds)
    runner.run(["position"], seeds)  # the slowest trials last
    means = {n: _means(runner.records, n, seeds) for n in (*BASELINES, *names)}
    faster = min(BASELINES, key=lambda b: means[b]["time_s"])
    for n in names:
        means[n]["feasible"] = _feasible(means[n], means[faster])
    return means, faster, means[faster]


def pareto_front(points: dict[str, dict]) -> list[str]:
    """Names of the points not dominated in (time_s, translation_error_mm), by increasing time."""
    def dominated(a: dict) -> bool:
        return any(b["time_s"] <= a["time_s"] and b["translation_error_mm"] <= a["translation_error_mm"]
                   and (b["time_s"], b["translation_error_mm"]) != (a["time_s"], a["translation_error_mm"])
                   for b in points.values())
    return sorted((n for n, p in points.items() if not dominated(p)), key=lambda n: points[n]["time_s"])


def run(args: argparse.Namespace) -> dict:
    seeds, screen = args.seeds, args.screen_seeds
    if not set(seeds) | set(screen) <= set(TRAINING_SEEDS):
        raise SystemExit("amt-study: seeds must be training seeds within 100-139 (the others are for testing)")
    if not 1 <= args.jobs <= 2:
        raise SystemExit("amt-study: --jobs must be 1 or 2 (a 2-core machine shared with others)")
    names = [n for n in args.candidates.split(",") if n] or list(CANDIDATES)
    unknown = sorted(set(names) - set(CANDIDATES))
    if unknown:
        raise SystemExit(f"amt-study: unknown candidates {', '.join(unknown)} (known: {', '.join(CANDIDATES)})")
    if not 0 <= args.confirm <= len(names):
        raise SystemExit(f"amt-study: --confirm must be within 0..{len(names)}")
    if args.max_trial_s <= 0:
        raise SystemExit("amt-study: --max-trial-s must be > 0")
    runner = _Runner(args.cache, args.jobs, args.max_trial_s)
    screening, screen_faster, _ = _stage(runner, names, screen)
    ranked = sorted(names, key=lambda n: (not screening[n]["feasible"], screening[n]["time_s"]))
    confirmed, faster, baseline = _stage(runner, ranked[:args.confirm], seeds) if args.confirm else ({}, None, None)
    chosen = None
    if args.confirm:
        chosen = min(ranked[:args.confirm], key=lambda n: (not confirmed[n]["feasible"], confirmed[n]["time_s"]))
    points = {n: screening[n] for n in (*BASELINES, *names)}
    doc = {
        "training_seeds": {"screening": [screen[0], screen[-1]], "confirmation": [seeds[0], seeds[-1]]},
        "objective": "mean time_s, with mean x, y and rotation errors each <= the faster baseline's on the same seeds",
        "candidates": {n: CANDIDATES[n] for n in names},
        "screening": {"faster_baseline": screen_faster, "means": screening,
                      "pareto_front_time_vs_translation_error": pareto_front(points)},
        "confirmation": {"faster_baseline": faster, "means": confirmed,
                         "pareto_front_time_vs_translation_error": pareto_front(confirmed) if confirmed else []},
        "chosen": None if chosen is None else {"name": chosen, "settings": CANDIDATES[chosen],
                                               "feasible": confirmed[chosen]["feasible"],
                                               "time_ratio_to_faster_baseline": round(
                                                   confirmed[chosen]["time_s"] / baseline["time_s"], 3)},
        "trials_run": len(runner.records),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "amt_study.json").write_text(json.dumps(doc, indent=1))
    _figure(doc, args.out / "amt_study_front.png")
    return doc


def _figure(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for stage, marker in (("screening", "o"), ("confirmation", "s")):
        means, front = doc[stage]["means"], doc[stage]["pareto_front_time_vs_translation_error"]
        if not means:
            continue
        seeds = doc["training_seeds"][stage]
        for n, m in means.items():
            colour = ("tab:blue" if n == "direct" else "tab:green" if n == "position"
                      else "tab:red" if m.get("feasible") else "tab:grey")
            ax.scatter(m["time_s"], m["translation_error_mm"], marker=marker, color=colour,
                       edgecolor="black" if n in front else "none", zorder=3)
            ax.annotate(n, (m["time_s"], m["translation_error_mm"]), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
        pts = sorted((means[n]["time_s"], means[n]["translation_error_mm"]) for n in front)
        ax.step(*zip(*pts), where="post", lw=0.8, ls="-" if marker == "s" else ":", color="black",
                label=f"front, {stage} seeds {seeds[0]}–{seeds[1]}")
    ax.set_xlabel("mean time (s)")
    ax.set_yscale("log")  # failed trials (the block left 0.1 m or more off) dominate some means
    ax.set_ylabel("mean translation error (x + y)/2 (mm)")
    ax.set_title("AMT design study: red feasible, grey not; blue direct, green position", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

