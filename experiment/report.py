"""The experiment's report: JSON, a table beside the paper's numbers, and the paper's figures.

Figures (PNG, matplotlib): ``fig7_path.png`` 3D EE paths of one trial per method (paper Fig.
7a), ``fig7_series.png`` translation, orientation and the scale K over time (Fig. 7b–g),
``fig8_errors.png`` errors per trial for every method (Fig. 8), ``table2_times.png`` completion
times (Table 2).
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import asdict
from pathlib import Path

from experiment.trial import TrialResult

#: The paper's results (§6.2, Fig. 8, Table 2): "ours" is AMT, the baseline is position control
#: (the method that "controls the position and orientation of robot manipulators directly").
PAPER = {
    "amt": {"error_x_mm": 3.02, "error_y_mm": 3.20, "error_rotation_deg": 0.91, "time_s": 131.0},
    "position": {"error_x_mm": 5.77, "error_y_mm": 4.54, "error_rotation_deg": 2.44, "time_s": 165.66},
}
METRICS = ("error_x_mm", "error_y_mm", "error_rotation_deg", "time_s", "path_length_m", "corrections", "clutches")
#: metrics given a 95 % bootstrap interval of their mean
INTERVAL_METRICS = ("error_x_mm", "error_y_mm", "error_rotation_deg", "time_s")
BOOTSTRAP_RESAMPLES = 10_000
BASELINES = ("direct", "position")
COLOURS = {"amt": "tab:red", "direct": "tab:blue", "position": "tab:green"}
STYLES = {"amt": "-", "direct": ":", "position": "--"}


def mean_interval(values: list[float], confidence: float = 0.95) -> list[float]:
    """Percentile bootstrap interval of the mean (Efron & Tibshirani 1993; ``scipy.stats.bootstrap``,
    ``BOOTSTRAP_RESAMPLES`` resamples, seeded: the same trials give the same interval)."""
    from scipy import stats  # imported here, not at the top: it is most of hmi-demo's start-up (~1 s)

    if len(values) < 2 or min(values) == max(values):
        return [round(statistics.fmean(values), 3)] * 2
    ci = stats.bootstrap((values,), statistics.fmean, confidence_level=confidence, vectorized=False,
                         n_resamples=BOOTSTRAP_RESAMPLES, method="percentile", random_state=0).confidence_interval
    return [round(float(ci.low), 3), round(float(ci.high), 3)]


def summarise(results: list[TrialResult]) -> dict:
    """Per method: mean, min, max of every metric over its trials, the 95 % bootstrap interval of
    the mean time and errors (``<metric>_ci95``); plus AMT's time ratio to each baseline run
    (``time_ratio_amt_to_<baseline>``) and to the faster of them."""
    out: dict = {"methods": {}}
    for mapping in sorted({r.mapping for r in results}):
        rs = [r for r in results if r.mapping == mapping]
        out["methods"][mapping] = {
            "trials": len(rs),
            "completed": sum(r.completed for r in rs),
            **{f"{m}_mean": round(statistics.fmean(getattr(r, m) for r in rs), 3) for m in METRICS},
            **{f"{m}_range": [round(min(getattr(r, m) for r in rs), 3), round(max(getattr(r, m) for r in rs), 3)]
               for m in METRICS},
            **{f"{m}_ci95": mean_interval([getattr(r, m) for r in rs]) for m in INTERVAL_METRICS},
            "paper": PAPER.get(mapping),
        }
    methods = out["methods"]
    baselines = [b for b in BASELINES if b in methods]
    if "amt" in methods and baselines:
        for b in baselines:
            out[f"time_ratio_amt_to_{b}"] = round(methods["amt"]["time_s_mean"] / methods[b]["time_s_mean"], 3)
        faster = min(baselines, key=lambda b: methods[b]["time_s_mean"])
        out["faster_baseline"] = faster
        out["time_ratio_amt_to_faster_baseline"] = out[f"time_ratio_amt_to_{faster}"]
        out["paper_time_ratio_amt_to_position"] = round(PAPER["amt"]["time_s"] / PAPER["position"]["time_s"], 3)
    return out


def table(summary: dict) -> str:
    """A plain-text table: our means beside the paper's."""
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
    lines.append("means over trials; the paper's in parentheses (Du et al. 2014, Fig. 8 and Table 2; "
                 "its baseline is position control)")
    for mapping, m in summary["methods"].items():
        intervals = (f"{key} {m[key + '_ci95'][0]:.2f}–{m[key + '_ci95'][1]:.2f}" for key in INTERVAL_METRICS)
        lines.append(f"95 % bootstrap interval of the mean, {mapping}: " + ", ".join(intervals))
    for b in BASELINES:
        if f"time_ratio_amt_to_{b}" in summary:
            paper = f" (paper {summary['paper_time_ratio_amt_to_position']:.3f})" if b == "position" else ""
            lines.append(f"time ratio AMT/{b}: {summary[f'time_ratio_amt_to_{b}']:.3f}{paper}")
    return "\n".join(lines)


def write(results: list[TrialResult], out_dir: Path, extra: dict | None = None) -> dict:
    """Write ``results.json`` (summary + every trial with its trace) and the figures; return the summary."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarise(results)
    doc = {"summary": summary, **(extra or {}), "trials": [asdict(r) for r in results]}
    (out_dir / "results.json").write_text(json.dumps(doc, indent=1))
    _figures(results, out_dir)
    return summary


def _figures(results: list[TrialResult], out_dir: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours, styles = COLOURS, STYLES
    first = {}
    for r in results:
        first.setdefault(r.mapping, r)

    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    for mapping, r in first.items():
        p = list(zip(*r.trace.ee_m))
        if p:
            ax.plot(*p, styles[mapping], color=colours[mapping], label=f"{mapping} (seed {r.seed})")
    ax.set_xlabel("x (m)"), ax.set_ylabel("y (m)"), ax.set_zlabel("z (m)")
    ax.set_title("End-effector path (cf. paper Fig. 7a)")
    ax.legend()
    fig.savefig(out_dir / "fig7_path.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(5, 1, figsize=(8, 11), sharex=True)
    for mapping, r in first.items():
        t = r.trace.t_s
        for i, name in enumerate("xyz"):
            axes[i].plot(t, [p[i] * 1e3 for p in r.trace.ee_m], styles[mapping], color=colours[mapping], label=mapping)
            axes[i].set_ylabel(f"EE {name} (mm)")
        axes[3].plot(t, r.trace.ee_yaw_deg, styles[mapping], color=colours[mapping], label=mapping)
        axes[4].plot(t, [math.nan if k is None else k for k in r.trace.amt_scale], styles[mapping],
                     color=colours[mapping], label=mapping)
    axes[3].set_ylabel("EE yaw (deg)")
    axes[4].set_ylabel("scale K")
    for k in (0.8, 1.5):
        axes[4].axhline(k, color="grey", lw=0.5)
    axes[4].set_xlabel("time (s)")
    axes[0].legend()
    axes[0].set_title("Translation, orientation and scale K over time (cf. paper Fig. 7b–g)")
    fig.tight_layout()
    fig.savefig(out_dir / "fig7_series.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 3, figsize=(12, 3.5))
    for ax, key, label in zip(axes, ("error_x_mm", "error_y_mm", "error_rotation_deg"),
                              ("translation error x (mm)", "translation error y (mm)", "rotation error (deg)")):
        for mapping in first:
            rs = [r for r in results if r.mapping == mapping]
            ax.plot(range(1, len(rs) + 1), [getattr(r, key) for r in rs], "o" + styles[mapping],
                    color=colours[mapping], label=f"{mapping} (ours)")
            if mapping in PAPER:
                ax.axhline(PAPER[mapping][key], color=colours[mapping], alpha=0.4, lw=3, label=f"{mapping} (paper mean)")
        ax.set_xlabel("trial")
        ax.set_title(label)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "fig8_errors.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 3.5))
    width = 0.8 / max(1, len(first))
    for k, mapping in enumerate(first):
        rs = [r for r in results if r.mapping == mapping]
        paper = f" (paper mean {PAPER[mapping]['time_s']} s)" if mapping in PAPER else ""
        ax.bar([i + k * width for i in range(len(rs))], [r.time_s for r in rs], width, color=colours[mapping],
               label=mapping + paper)
    ax.set_xlabel("trial")
    ax.set_ylabel("completion time (s)")
    ax.set_title("Completion times (cf. paper Table 2)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out_dir / "table2_times.png", dpi=110)
    plt.close(fig)
