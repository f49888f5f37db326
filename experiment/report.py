"""The experiment's report: the summary with its intervals, a table beside the paper's numbers,
``results.json`` (the figures: ``experiment.figures``).

Completion time is compared as the paper's Table 2 does, AMT's mean time over a baseline's, here
over the same seeds (each seed places block and target alike for every method), with a paired
percentile-bootstrap interval (resampling seeds). A comparison is called met or not met only when
its whole interval is on one side of the target; an interval that straddles the target does not
decide, and one pair of trials has no interval at all.
"""

from __future__ import annotations

import json
import statistics
from dataclasses import asdict, fields
from enum import StrEnum
from pathlib import Path

from experiment.trial import Trace, TrialResult

#: The paper's results (§6.2, Fig. 8, Table 2): "ours" is AMT, the baseline is position control
#: (the method that "controls the position and orientation of robot manipulators directly").
PAPER = {
    "amt": {"error_x_mm": 3.02, "error_y_mm": 3.20, "error_rotation_deg": 0.91, "time_s": 131.0},
    "position": {"error_x_mm": 5.77, "error_y_mm": 4.54, "error_rotation_deg": 2.44, "time_s": 165.66},
}
PAPER_TIME_RATIO = round(PAPER["amt"]["time_s"] / PAPER["position"]["time_s"], 3)
#: The target of the time comparison: AMT takes at most 0.8 of a baseline's time (the paper's
#: Table 2 gives 131 / 165.66 = 0.79 against position control).
TIME_RATIO_TARGET = 0.8
METRICS = ("error_x_mm", "error_y_mm", "error_rotation_deg", "time_s", "path_length_m", "corrections", "clutches")
#: metrics given a 95 % bootstrap interval of their mean
INTERVAL_METRICS = ("error_x_mm", "error_y_mm", "error_rotation_deg", "time_s")
#: how loaded the machine was in a distributed trial (``TrialResult.load``), averaged per method
LOAD_METRICS = ("site_deadline_miss_pct", "station_fps")
BOOTSTRAP_RESAMPLES = 10_000
BASELINES = ("direct", "position")
LABELS = {"amt": "AMT", "direct": "direct", "position": "position (the paper's baseline)"}
#: the README's table sits between these lines (``hmi-test-seeds --readme``)
TABLE_BEGIN, TABLE_END = "<!-- test-seeds table -->", "<!-- end of test-seeds table -->"


class Verdict(StrEnum):
    """What an interval says about a target."""

    MET = "met"
    NOT_MET = "not met"
    UNDECIDED = "undecided"  # the interval straddles the target
    ONE_TRIAL = "one trial"  # no interval: one pair of trials


def verdict(ci: list[float] | None, target: float) -> Verdict:
    """Met when the whole interval is at or below ``target``, not met when it is wholly above."""
    if ci is None:
        return Verdict.ONE_TRIAL
    if ci[1] <= target:
        return Verdict.MET
    return Verdict.NOT_MET if ci[0] > target else Verdict.UNDECIDED


def _bootstrap(samples: tuple[list[float], ...], statistic, confidence: float) -> list[float]:
    """Percentile bootstrap (Efron & Tibshirani 1993; ``scipy.stats.bootstrap``, seeded: the same
    trials give the same interval), resampling the trials, paired across ``samples``."""
    from scipy import stats  # imported here, not at the top: it is most of hmi-demo's start-up (~1 s)

    if all(min(s) == max(s) for s in samples):
        value = statistic(*samples)
        return [round(value, 3)] * 2
    ci = stats.bootstrap(samples, statistic, paired=True, confidence_level=confidence, vectorized=False,
                         n_resamples=BOOTSTRAP_RESAMPLES, method="percentile", random_state=0).confidence_interval
    return [round(float(ci.low), 3), round(float(ci.high), 3)]


def mean_interval(values: list[float], confidence: float = 0.95) -> list[float] | None:
    """The bootstrap interval of the mean; None for a single trial."""
    return None if len(values) < 2 else _bootstrap((values,), statistics.fmean, confidence)


def paired_time_ratio(results: list[TrialResult], method: str, baseline: str, confidence: float = 0.95) -> dict:
    """AMT's (``method``'s) mean time over ``baseline``'s on the seeds both ran, the paired
    bootstrap interval of that ratio (None for one pair) and its :class:`Verdict` on
    ``TIME_RATIO_TARGET``."""
    times = {(r.mapping, r.seed): r.time_s for r in results}
    seeds = sorted(s for m, s in times if m == method and (baseline, s) in times)
    a, b = [times[method, s] for s in seeds], [times[baseline, s] for s in seeds]
    ratio = statistics.fmean(a) / statistics.fmean(b)
    ci = None if len(seeds) < 2 else _bootstrap((a, b), lambda x, y: statistics.fmean(x) / statistics.fmean(y),
                                                confidence)
    return {"ratio": round(ratio, 3), "ci95": ci, "pairs": len(seeds),
            "verdict": verdict(ci, TIME_RATIO_TARGET).value}


def summarise(results: list[TrialResult]) -> dict:
    """Per method: mean, min, max of every metric over its trials, the 95 % bootstrap interval of
    the mean time and errors (``<metric>_ci95``, None for one trial), the load of distributed
    trials; then AMT's paired time ratio to each baseline run (``time_ratio_amt_to_<baseline>``
    with ``_ci95``, ``_pairs`` and ``_verdict``) and to the faster of them."""
    out: dict = {"methods": {}}
    for mapping in sorted({r.mapping for r in results}):
        rs = [r for r in results if r.mapping == mapping]
        loads = [r.load for r in rs if r.load]
        out["methods"][mapping] = {
            "trials": len(rs),
            "completed": sum(r.completed for r in rs),
            **{f"{m}_mean": round(statistics.fmean(getattr(r, m) for r in rs), 3) for m in METRICS},
            **{f"{m}_range": [round(min(getattr(r, m) for r in rs), 3), round(max(getattr(r, m) for r in rs), 3)]
               for m in METRICS},
            **{f"{m}_ci95": mean_interval([getattr(r, m) for r in rs]) for m in INTERVAL_METRICS},
            **({f"{m}_mean": round(statistics.fmean(x[m] for x in loads), 2) for m in LOAD_METRICS} if loads else {}),
            "paper": PAPER.get(mapping),
        }
    methods = out["methods"]
    baselines = [b for b in BASELINES if b in methods]
    if "amt" in methods and baselines:
        for b in baselines:
            ratio = paired_time_ratio(results, "amt", b)
            out[f"time_ratio_amt_to_{b}"] = ratio["ratio"]
            out.update({f"time_ratio_amt_to_{b}_{k}": ratio[k] for k in ("ci95", "pairs", "verdict")})
        faster = min(baselines, key=lambda b: methods[b]["time_s_mean"])
        out["faster_baseline"] = faster
        out["time_ratio_amt_to_faster_baseline"] = out[f"time_ratio_amt_to_{faster}"]
        out["paper_time_ratio_amt_to_position"] = PAPER_TIME_RATIO
        out["time_ratio_target"] = TIME_RATIO_TARGET
    return out


def ratio_sentence(summary: dict, baseline: str) -> str:
    """The time comparison in words: the ratio, its interval and what the interval decides."""
    key = f"time_ratio_amt_to_{baseline}"
    ratio, ci, pairs = summary[key], summary[f"{key}_ci95"], summary[f"{key}_pairs"]
    paper = f" (the paper: {PAPER_TIME_RATIO:.2f})" if baseline == "position" else ""
    head = f"time AMT / {baseline}: {ratio:.3f}"
    if ci is None:
        return (f"{head} from ONE trial of each{paper}. One trial is not the comparison: a real-time trial "
                "varies from run to run by more than the difference; run more trials (--trials N).")
    where = f"{head}, 95 % paired interval {ci[0]:.2f}–{ci[1]:.2f} over {pairs} seeds{paper}"
    decided = {
        Verdict.MET: f"AMT takes at most {TIME_RATIO_TARGET} of {baseline}'s time (target met)",
        Verdict.NOT_MET: f"AMT takes more than {TIME_RATIO_TARGET} of {baseline}'s time (target not met)",
        Verdict.UNDECIDED: f"these trials do not decide whether AMT takes at most {TIME_RATIO_TARGET} of "
                           f"{baseline}'s time (the interval spans {TIME_RATIO_TARGET})",
    }[Verdict(summary[f"{key}_verdict"])]
    if ci[1] < 1.0:
        faster = "AMT is faster"
    elif ci[0] > 1.0:
        faster = f"AMT is slower than {baseline}"
    else:
        faster = "they do not tell which method is faster"
    return f"{where}: {decided}; {faster}."


def table(summary: dict) -> str:
    """A plain-text table: our means beside the paper's, the intervals, the load, the comparison."""
    head = f"{'method':8} {'x err mm':>16} {'y err mm':>16} {'rot err deg':>16} {'time s':>18} {'corr.':>6} {'done':>5}"
    lines = [head, "-" * len(head)]
    for mapping, m in summary["methods"].items():
        paper = m["paper"] or {}

        def cell(key: str, width: int) -> str:
            ours = f"{m[key + '_mean']:.2f}"
            ref = f" ({paper[key]:.2f})" if key in paper else ""
            return f"{ours + ref:>{width}}"

        lines.append(f"{mapping:8} {cell('error_x_mm', 16)} {cell('error_y_mm', 16)} "
                     f"{cell('error_rotation_deg', 16)} {cell('time_s', 18)} {m['corrections_mean']:6.1f} "
                     f"{m['completed']:>2}/{m['trials']:<2}")
    single = all(m["trials"] == 1 for m in summary["methods"].values())
    lines.append(("ONE trial per method, not means; " if single else "means over trials; ")
                 + "the paper's in parentheses (Du et al. 2014, Fig. 8 and Table 2; its baseline is position control)")
    for mapping, m in summary["methods"].items():
        if m["time_s_ci95"] is not None:
            intervals = (f"{key} {m[key + '_ci95'][0]:.2f}–{m[key + '_ci95'][1]:.2f}" for key in INTERVAL_METRICS)
            lines.append(f"95 % bootstrap interval of the mean, {mapping}: " + ", ".join(intervals))
        if "station_fps_mean" in m:
            lines.append(f"load during {mapping}'s trials (real time): site missed {m['site_deadline_miss_pct_mean']:.1f} % "
                         f"of its control deadlines, station ran at {m['station_fps_mean']:.1f} fps of 30")
    lines += [ratio_sentence(summary, b) for b in BASELINES if f"time_ratio_amt_to_{b}" in summary]
    return "\n".join(lines)


def markdown_table(summary: dict) -> str:
    """The README's table: means over the trials, the 95 % interval of each mean in brackets, the
    paper's figures in parentheses; then the paired time ratios in words."""
    def cell(m: dict, key: str, digits: int) -> str:
        text = f"{m[key + '_mean']:.{digits}f}"
        if m[key + "_ci95"] is not None:
            lo, hi = m[key + "_ci95"]
            text += f" [{lo:.{digits}f}–{hi:.{digits}f}]"
        paper = (m["paper"] or {}).get(key)
        return text + (f" ({paper:.{digits}f})" if paper is not None else "")

    lines = ["| method | x error mm | y error mm | rotation error deg | time s | corrections | completed |",
             "|---|---|---|---|---|---|---|"]
    for mapping in ("amt", "position", "direct"):
        if (m := summary["methods"].get(mapping)) is not None:
            lines.append(f"| {LABELS[mapping]} | {cell(m, 'error_x_mm', 2)} | {cell(m, 'error_y_mm', 2)} | "
                         f"{cell(m, 'error_rotation_deg', 2)} | {cell(m, 'time_s', 1)} | "
                         f"{m['corrections_mean']:.1f} | {m['completed']}/{m['trials']} |")
    lines.append("")
    lines += [f"- {ratio_sentence(summary, b)}" for b in ("position", "direct") if f"time_ratio_amt_to_{b}" in summary]
    return "\n".join(lines) + "\n"


def trial_from_dict(d: dict) -> TrialResult:
    """A trial of a results file (its trace, when the file has none, empty)."""
    names = {f.name for f in fields(TrialResult)}
    trace = Trace(**d["trace"]) if d.get("trace") else Trace()
    return TrialResult(**{k: v for k, v in d.items() if k in names and k != "trace"}, trace=trace)


def write(results: list[TrialResult], out_dir: Path, extra: dict | None = None, traces: bool = True) -> dict:
    """Write ``results.json`` (summary + every trial, with its trace unless ``traces`` is false);
    return the summary. The figures are :func:`experiment.figures.draw`'s."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarise(results)
    trials = [asdict(r) if traces else r.summary() for r in results]
    doc = {"summary": summary, **(extra or {}), "trials": trials}
    (out_dir / "results.json").write_text(json.dumps(doc, indent=1))
    return summary
