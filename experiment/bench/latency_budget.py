"""``hmi-bench latency``'s budget: the stages a hand motion passes on its way to the arm, their
figures, the physical limit they are held against, and the waterfall picture.

A move's stamps (:data:`STAGES`, in the order of the path, seconds after the hand's onset, one
clock: this machine's UNIX time) are when the first frame captured after the onset was

* ``capture``: captured (its ``t_capture``); ``published``: stamped by the station as it is sent
  (its ``t``); ``intake``: taken by the site's link (:meth:`robot_site.intake.link.HandLink.take`);
* ``mapping``: the first control cycle whose virtual pose (the mapping's integrated output)
  moved (:data:`MOVED_M`); ``ruckig_start``: the first whose Ruckig command (the set-point the
  driver is given) moved the TCP; ``command_at_d``: the first whose command puts the TCP ``d``
  along;
* ``libfranka_at_d`` (the FR3 only): the first cycle at which the position libfranka commands
  the arm (its ``q_d``) puts the TCP ``d`` along; ``arm_at_d``: the first at which the arm's
  *measured* joints do (the kinematic driver's are its command).

"Along" is along the move's direction in the base frame, from where the pose was in the last
cycle before the onset; a site stage is looked for from the cycle its stage ahead was stamped on
(so the IK's null-space drift of a 7-joint arm at rest is not taken for the start). The first
three come from two processes' clocks and the link: nothing orders them but the path itself.

The physical limit (:func:`earliest_time_s`): the earliest the TCP can be ``d`` along from rest,
moving in the move's direction with the orientation held, at the arm's joint velocity,
acceleration and jerk limits, as Ruckig plans it; plus half a camera frame (the mean wait from the
hand's onset to the next frame's capture).
"""

from __future__ import annotations

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

from experiment.bench.stats import percentile

#: the stages of a move, in the order of the path (module docstring)
STAGES = ("capture", "published", "intake", "mapping", "ruckig_start", "command_at_d", "libfranka_at_d", "arm_at_d")
#: what a virtual pose or a command must move to count as moved (m)
MOVED_M = 1e-6


def path_limits(model, q: np.ndarray, direction: np.ndarray) -> tuple[float, float, float]:
    """The TCP's speed, acceleration and jerk limits (m/s, m/s², m/s³) along the unit
    ``direction`` (base frame) at ``q`` with the orientation held: the joints move along
    ``s = J⁺[u; 0]``, so each limit is ``min_i limit_i / |s_i|`` (the ``J̇ q̇`` term neglected,
    as :func:`robot_site.mapping.lead.cartesian_limits` does for its slowest direction)."""
    s = np.abs(np.linalg.pinv(model.jacobian(q)) @ np.concatenate((direction, np.zeros(3)))) + 1e-12
    v, a, j = (float(np.min(limit / s)) for limit in (model.dq_max, model.ddq_max, model.dddq_max))
    return v, a, j


def earliest_time_s(model, q: np.ndarray, direction: np.ndarray, distance_m: float) -> float:
    """The earliest time (s) the TCP can be ``distance_m`` along ``direction`` from rest at ``q``:
    Ruckig's time-optimal jerk-limited start toward the path's speed limit (velocity interface),
    and the first time its position reaches ``distance_m``."""
    v, a, j = path_limits(model, q, np.asarray(direction, float) / np.linalg.norm(direction))
    inp = InputParameter(1)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
    inp.target_velocity, inp.target_acceleration = [v], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [a], [j]
    trajectory = Trajectory(1)
    if Ruckig(1).calculate(inp, trajectory) not in (Result.Working, Result.Finished):
        raise ValueError(f"Ruckig could not plan the start (limits {v}, {a}, {j})")
    t = trajectory.get_first_time_at_position(0, distance_m)
    if t is None:  # at full speed after the start: beyond the profile's end
        t = trajectory.duration + (distance_m - trajectory.at_time(trajectory.duration)[0][0]) / v
    return float(t)


def limit_s(model, q: np.ndarray, direction: np.ndarray, distance_m: float, camera_hz: float) -> float:
    """The physical limit of one move (s): :func:`earliest_time_s` plus half a camera frame."""
    return earliest_time_s(model, q, direction, distance_m) + 0.5 / camera_hz


def ordered(stamps: dict[str, float]) -> bool:
    """True if a move's stamps (seconds after the onset) follow the path: none before the onset,
    none before the stage ahead of it (stages a driver has not are absent)."""
    times = [stamps[name] for name in STAGES if name in stamps]
    return bool(times) and times[0] >= 0.0 and all(b >= a for a, b in zip(times, times[1:]))


def summary(moves: list[dict]) -> dict:
    """The figures of the moves that reached the arm: the latency (``arm_at_d``) and the limit,
    median and p95 (ms), their ratio, and each stage's median and p95 (ms after the onset).
    A move is ``{"stamps": {stage: s}, "limit_s": s}``; one without ``arm_at_d`` is missed."""
    done = [m for m in moves if "arm_at_d" in m["stamps"]]
    latency = [1e3 * m["stamps"]["arm_at_d"] for m in done]
    limit = [1e3 * m["limit_s"] for m in done]
    median, limit_ms = percentile(latency, 50, 1), percentile(limit, 50, 1)
    stages = {}
    for name in STAGES:
        ms = [1e3 * m["stamps"][name] for m in done if name in m["stamps"]]
        if ms:
            stages[name] = {"median_ms": percentile(ms, 50, 1), "p95_ms": percentile(ms, 95, 1)}
    return {"median_ms": median, "p95_ms": percentile(latency, 95, 1), "limit_ms": limit_ms,
            "latency_over_limit": None if median is None else round(median / limit_ms, 2),
            "stages": stages, "moves": len(done), "missed": len(moves) - len(done),
            "out_of_order": sum(not ordered(m["stamps"]) for m in done)}


def waterfall(results: dict[str, dict], title: str, path: str) -> None:
    """One horizontal bar per stage, from the stage ahead's median to its own (the median's
    share), a thin bar on to its p95, a dashed line at the limit; one panel per driver."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(6.0 * len(results), 3.6), sharex=True, squeeze=False)
    top = max(s["p95_ms"] for r in results.values() for s in r["stages"].values())
    for ax, (driver, r) in zip(axes[0], results.items()):
        names = [n for n in STAGES if n in r["stages"]]
        start = 0.0
        for row, name in enumerate(names):
            s = r["stages"][name]
            ax.barh(row, s["median_ms"] - start, left=start, color="tab:blue", height=0.6)
            ax.barh(row, max(0.0, s["p95_ms"] - s["median_ms"]), left=s["median_ms"], color="tab:blue", alpha=0.3,
                    height=0.25)
            ax.text(s["p95_ms"] + 0.01 * top, row, f"{s['median_ms']:.1f} ms", va="center", fontsize=8)
            start = s["median_ms"]
        ax.axvline(r["limit_ms"], color="tab:red", linestyle="--")
        ax.text(r["limit_ms"], -0.6, f" physical limit {r['limit_ms']:.1f} ms", color="tab:red", fontsize=8)
        ax.set_yticks(range(len(names)), names)
        ax.set_ylim(len(names) - 0.5, -0.9)
        ax.set_xlim(0.0, 1.15 * top)
        ax.set_xlabel("time after the hand starts moving (ms): median, light to p95")
        factor = r.get("simulator_real_time_factor")
        ax.set_title(f"{driver}: {r['median_ms']:.0f} ms, {r['latency_over_limit']:.2f}x the limit"
                     + ("" if factor is None else f" (franky-sim at {factor:.2f}x real time)"), fontsize=10)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
