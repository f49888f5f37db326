"""The experiment's figures (PNG, matplotlib), drawn by ``draw`` after ``report.write``.

``fig7_path.png``: the 3D EE path of one trial per method (paper Fig. 7a); ``fig7_series.png``:
translation, orientation and the scale K over time (Fig. 7b–g); ``fig8_errors.png``: the errors
(Fig. 8) and ``table2_times.png``: the completion times (Table 2), each as one point per trial
on a categorical axis of the methods, the mean with its 95 % bootstrap interval beside them
(the mean alone for one trial), and the paper's means as reference lines.
"""

from __future__ import annotations

import math

from experiment.report import PAPER, mean_interval
from experiment.trial import TrialResult

COLOURS = {"amt": "tab:red", "direct": "tab:blue", "position": "tab:green"}
STYLES = {"amt": "-", "direct": ":", "position": "--"}
ORDER = ("amt", "position", "direct")


def draw(results: list[TrialResult], out_dir) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    methods = [m for m in ORDER if any(r.mapping == m for r in results)]
    first = {m: next(r for r in results if r.mapping == m) for m in methods}
    if any(r.trace.t_s for r in first.values()):
        _paths(plt, first, out_dir)
        _series(plt, first, out_dir)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8))
    for ax, key, label in zip(axes, ("error_x_mm", "error_y_mm", "error_rotation_deg"),
                              ("translation error x (mm)", "translation error y (mm)", "rotation error (deg)")):
        _per_method(ax, results, methods, key, label)
    axes[0].legend(fontsize=7)
    fig.suptitle("Placement errors per trial (cf. paper Fig. 8)")
    fig.tight_layout()
    fig.savefig(out_dir / "fig8_errors.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    _per_method(ax, results, methods, "time_s", "completion time (s)")
    ax.set_title("Completion times (cf. paper Table 2)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "table2_times.png", dpi=110)
    plt.close(fig)


def _per_method(ax, results: list[TrialResult], methods: list[str], key: str, label: str) -> None:
    """One column per method: its trials as points (spread sideways so that equal values show),
    the mean as a bar with its interval to the right, and the paper's mean as a reference line."""
    for i, mapping in enumerate(methods):
        values = [getattr(r, key) for r in results if r.mapping == mapping]
        n = len(values)
        xs = [i - 0.25 + 0.3 * (k + 0.5) / n for k in range(n)]
        colour = COLOURS[mapping]
        ax.plot(xs, values, "o", color=colour, alpha=0.55, ms=4, label=f"{mapping}: {n} trial{'s' * (n > 1)}")
        mean = sum(values) / n
        ci = mean_interval(values)
        if ci is None:
            ax.plot([i + 0.15], [mean], "_", color=colour, ms=16, mew=2)
        else:
            ax.errorbar([i + 0.15], [mean], yerr=[[mean - ci[0]], [ci[1] - mean]], fmt="_", color=colour,
                        ms=16, mew=2, capsize=4, elinewidth=1.5)
        if mapping in PAPER:
            ax.axhline(PAPER[mapping][key], color=colour, ls=STYLES[mapping], lw=1, alpha=0.8,
                       label=f"{mapping}: paper's mean {PAPER[mapping][key]:g}")
    ax.set_xticks(range(len(methods)), methods)
    ax.set_xlim(-0.6, len(methods) - 0.4)
    ax.set_ylabel(label)
    ax.set_title(label, fontsize=9)


def _paths(plt, first: dict[str, TrialResult], out_dir) -> None:
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    for mapping, r in first.items():
        p = list(zip(*r.trace.ee_m))
        if p:
            ax.plot(*p, STYLES[mapping], color=COLOURS[mapping], label=f"{mapping} (seed {r.seed})")
    ax.set_xlabel("x (m)"), ax.set_ylabel("y (m)"), ax.set_zlabel("z (m)")
    ax.set_title("End-effector path (cf. paper Fig. 7a)")
    ax.legend()
    fig.savefig(out_dir / "fig7_path.png", dpi=110)
    plt.close(fig)


def _series(plt, first: dict[str, TrialResult], out_dir) -> None:
    fig, axes = plt.subplots(5, 1, figsize=(8, 11), sharex=True)
    for mapping, r in first.items():
        t, style, colour = r.trace.t_s, STYLES[mapping], COLOURS[mapping]
        for i, name in enumerate("xyz"):
            axes[i].plot(t, [p[i] * 1e3 for p in r.trace.ee_m], style, color=colour, label=mapping)
            axes[i].set_ylabel(f"EE {name} (mm)")
        axes[3].plot(t, r.trace.ee_yaw_deg, style, color=colour, label=mapping)
        axes[4].plot(t, [math.nan if k is None else k for k in r.trace.amt_scale], style, color=colour, label=mapping)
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
