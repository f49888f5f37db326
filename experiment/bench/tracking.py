"""``hmi-bench tracking``: accuracy of the station against rendered ground truth, per filter.

Renders a seeded scenario once and runs one :class:`StationPipeline` per filter (``none``,
``kf``, ``pf``) on the same frames. Per filter (errors over the frames where the filter
reports ``tracking``):

* ``marker_rmse_mm`` of palm, thumb, index; ``hand_position_rmse_mm`` (the palm);
  ``orientation_rmse_deg`` (angle of R_est·R_trueᵀ);
* ``occlusion_max_error_mm``: largest error of a hidden marker during occlusions of at
  most 0.5 s, and ``occlusion_max_error_all_mm`` over all occlusions;
* ``gripper_accuracy_pct``: frames more than 100 ms from a transition of the true gripper
  state (the same hysteresis applied to the true aperture) whose state is right;
* ``tracking_lost_pct``: frames with ``tracking = false``;
* what the marker detector made of the images (in that filter's pipeline, whose predictions
  it uses for continuity): ``detector_missed_pct`` of the visible markers not detected,
  ``detector_false_pct`` of the hidden markers reported, ``detector_swaps_pct`` of the frames
  with both tips detected whose thumb and index are swapped.

``targets`` checks the README's targets ("Benchmarks") for ``pf``.

``--seeds A-B`` runs every seed of the range (``--scenario both``: each scenario, ``--jobs``
in parallel) and reports, per scenario and filter, the ``mean`` and the ``worst`` of every
figure over the seeds (the largest error, the lowest gripper accuracy), and the targets
on those: PF hand RMSE mean ≤ 0.8 × raw and ≤ 0.9 × Kalman, orientation RMSE worst ≤ 2°,
occlusion error worst ≤ 10 mm, gripper worst ≥ 99 %.
"""

from __future__ import annotations

import argparse
import logging
import sys
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from experiment.bench.stats import percentile
from operator_station.config import FILTER_KINDS, StationConfig
from operator_station.pipeline import StationPipeline
from operator_station.pose import INDEX, MARKER_NAMES, THUMB, GripperHysteresis
from operator_station.sim.scenarios import SCENARIOS
from operator_station.sim.source import FPS, SyntheticSource
from shared import config as shared_config
from shared.geometry import rotation_angle_rad

log = logging.getLogger("hmi.bench.tracking")

SHORT_OCCLUSION_S = 0.5
TRANSITION_MARGIN_S = 0.1


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", choices=[*sorted(SCENARIOS), "both"], default="wave",
                        help="synthetic scenario (both: each, with --seeds)")
    parser.add_argument("--seed", type=int, default=0, help="scenario, renderer and filter seed")
    parser.add_argument("--seeds", type=_seed_range, default=None, metavar="A-B",
                        help="every seed from A to B (inclusive): mean and worst over them")
    parser.add_argument("--jobs", type=_positive, default=1, help="seeds run in parallel (with --seeds)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds of the scenario (default: its full 30 s)")
    parser.add_argument("--filters", type=_filter_list, default="none,kf,pf",
                        help=f"comma-separated filters to compare, of {', '.join(FILTER_KINDS)}")
    parser.add_argument("--station-config", default=None, metavar="TOML", help="station configuration file")


def _filter_list(text: str) -> list[str]:
    kinds = [k.strip() for k in text.split(",") if k.strip()]
    bad = [k for k in kinds if k not in FILTER_KINDS]
    if not kinds or bad:
        raise argparse.ArgumentTypeError(f"expected filters of {', '.join(FILTER_KINDS)}, got {text!r}")
    return kinds


def _seed_range(text: str) -> list[int]:
    lo, sep, hi = text.partition("-")
    try:
        seeds = list(range(int(lo), int(hi if sep else lo) + 1))
    except ValueError:
        seeds = []
    if not seeds or int(lo) < 0:
        raise argparse.ArgumentTypeError(f"expected seeds A-B with 0 ≤ A ≤ B, got {text!r}")
    return seeds


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a count ≥ 1, got {value}")
    return value


def _rms(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def _true_grip(apertures: np.ndarray, config: StationConfig) -> np.ndarray:
    hyst = GripperHysteresis(config.gripper)
    return np.array([hyst.update(a) for a in apertures])


def run(args: argparse.Namespace) -> dict:
    if args.seeds is None:
        if args.scenario == "both":
            print("hmi-bench tracking: error: --scenario both needs --seeds A-B", file=sys.stderr)
            raise SystemExit(2)
        return run_one(args.scenario, args.seed, args.filters, args.duration, args.station_config)
    scenarios = sorted(SCENARIOS) if args.scenario == "both" else [args.scenario]
    jobs = [(name, seed, args.filters, args.duration, args.station_config) for name in scenarios for seed in args.seeds]
    log.info("tracking benchmark: %s, seeds %d-%d, %d jobs", ", ".join(scenarios), args.seeds[0], args.seeds[-1],
             args.jobs)
    if args.jobs > 1:
        with ProcessPoolExecutor(args.jobs) as pool:
            results = list(pool.map(_run_job, jobs))
    else:
        results = [_run_job(job) for job in jobs]
    out = {"seeds": f"{args.seeds[0]}-{args.seeds[-1]}", "scenarios": {}}
    for name in scenarios:
        runs = [r for r in results if r["scenario"] == name]
        out["scenarios"][name] = {"filters": {kind: _summary([r["filters"][kind] for r in runs]) for kind in args.filters},
                                  "per_seed": {r["seed"]: {kind: {"hand_position_rmse_mm": f["hand_position_rmse_mm"],
                                                                  "orientation_rmse_deg": f["orientation_rmse_deg"],
                                                                  "occlusion_max_error_mm": f["occlusion_max_error_mm"]}
                                                           for kind, f in r["filters"].items()} for r in runs}}
        out["scenarios"][name]["targets"] = _targets(out["scenarios"][name]["filters"])
    return out


def _run_job(job) -> dict:
    return run_one(*job)


_HIGHER_IS_BETTER = ("gripper_accuracy_pct",)


def _summary(per_seed: list[dict]) -> dict:
    """Mean and worst over the seeds of every figure of a filter (nested dicts kept)."""
    out = {}
    for key, value in per_seed[0].items():
        if isinstance(value, dict):
            out[key] = _summary([f[key] for f in per_seed])
            continue
        values = np.array([f[key] for f in per_seed if f[key] is not None], dtype=float)
        if not values.size:
            out[key] = None
            continue
        worst = values.min() if key in _HIGHER_IS_BETTER else values.max()
        out[key] = {"mean": round(float(values.mean()), 3), "worst": round(float(worst), 3)}
    return out


def _targets(filters: dict) -> dict:
    """The README's targets ("Benchmarks") on the mean / worst over seeds."""
    if "pf" not in filters:
        return {}
    pf, raw, kf = filters["pf"], filters.get("none"), filters.get("kf")
    rmse = pf["hand_position_rmse_mm"]["mean"]
    return {
        "pf_le_0p8_raw": None if raw is None else rmse <= 0.8 * raw["hand_position_rmse_mm"]["mean"],
        "pf_le_0p9_kf": None if kf is None else rmse <= 0.9 * kf["hand_position_rmse_mm"]["mean"],
        "pf_orientation_worst_le_2deg": pf["orientation_rmse_deg"]["worst"] <= 2.0,
        "pf_occlusion_worst_le_10mm": pf["occlusion_max_error_mm"]["worst"] <= 10.0,
        "pf_gripper_worst_ge_99pct": pf["gripper_accuracy_pct"] is not None
        and pf["gripper_accuracy_pct"]["worst"] >= 99.0,
    }


def run_one(scenario: str, seed: int, filters: list[str], duration_s: float | None, station_config) -> dict:
    """The figures of one scenario and seed, per filter (module docstring)."""
    configs = {}
    for kind in filters:
        configs[kind] = shared_config.load(StationConfig, station_config, {"filter.kind": kind, "filter.seed": seed})
    source = SyntheticSource(scenario, seed=seed, intrinsics=configs[filters[0]].camera.color,
                             duration_s=duration_s, t0_s=0.0)
    pipelines = {kind: StationPipeline(cfg) for kind, cfg in configs.items()}
    log.info("tracking benchmark: scenario %s seed %d, %.0f s, filters %s", scenario, seed,
             source.duration_s, ", ".join(filters))
    truth, results = [], {kind: [] for kind in filters}
    while source.index / FPS < source.duration_s:
        frame = source.read()
        truth.append(frame.truth)
        for kind, pipeline in pipelines.items():
            results[kind].append(pipeline.process(frame))
    out = {"scenario": scenario, "seed": seed}
    out.update(figures(truth, results, source.scenario.occlusion_events(source.duration_s), configs[filters[0]]))
    return out


def figures(truth: list, results: dict[str, list], events: list, config: StationConfig) -> dict:
    """The figures (module docstring) of each filter's estimates against the frames' ground truth."""
    filters = list(results)
    t = np.array([tr.t_s for tr in truth])
    true_markers = np.array([tr.markers_m for tr in truth])
    true_R = np.array([tr.state.orientation for tr in truth])
    hidden = np.array([tr.occluded for tr in truth])
    true_grip = _true_grip(np.array([tr.state.aperture_m for tr in truth]), config)
    flips = t[1:][true_grip[1:] != true_grip[:-1]]
    far = np.array([not np.any(np.abs(flips - ti) <= TRANSITION_MARGIN_S) for ti in t])
    short = np.zeros(len(t), bool)
    for start, end, _ in events:
        if end - start <= SHORT_OCCLUSION_S:
            short |= (t >= start) & (t < end)

    true_px = np.array([tr.pixels for tr in truth])
    visible = np.array([tr.visible for tr in truth])
    out = {"frames": len(t), "duration_s": round(len(t) / FPS, 3),
           "occlusion_events": len(events),
           "occlusion_events_up_to_0p5s": sum(1 for s, e, _ in events if e - s <= SHORT_OCCLUSION_S),
           "filters": {}}
    for kind in filters:
        est = results[kind]
        ok = np.array([e.tracking for e in est])
        markers = np.array([e.markers_m for e in est])
        err = np.linalg.norm(markers - true_markers, axis=2)  # (T, 3)
        ang = np.degrees([rotation_angle_rad(e.R, r) for e, r in zip(est, true_R)])
        grip = np.array([e.grip_closed for e in est])
        hidden_err = np.where(hidden & ok[:, None], err, 0.0)
        seen = np.array([e.detected for e in est])
        px = np.array([e.marker_pixels for e in est])
        both = seen[:, THUMB] & seen[:, INDEX]
        swapped = both & (np.linalg.norm(px[:, THUMB] - true_px[:, INDEX], axis=1)
                          < np.linalg.norm(px[:, THUMB] - true_px[:, THUMB], axis=1))
        out["filters"][kind] = {
            "marker_rmse_mm": {name: round(_rms(err[ok, i]) * 1e3, 3) for i, name in enumerate(MARKER_NAMES)},
            "hand_position_rmse_mm": round(_rms(err[ok, 0]) * 1e3, 3),
            "hand_position_p99_mm": percentile(err[ok, 0] * 1e3, 99),
            "orientation_rmse_deg": round(_rms(ang[ok]), 3),
            "orientation_p99_deg": percentile(ang[ok], 99),
            "occlusion_max_error_mm": round(float(hidden_err[short].max(initial=0.0)) * 1e3, 3),
            "occlusion_max_error_all_mm": round(float(hidden_err.max(initial=0.0)) * 1e3, 3),
            "gripper_accuracy_pct": round(100.0 * float(np.mean(grip[far & ok] == true_grip[far & ok])), 3)
            if (far & ok).any() else None,
            "tracking_lost_pct": round(100.0 * float(np.mean(~ok)), 3),
            "detector_missed_pct": round(100.0 * float(np.mean(~seen[visible])), 3) if visible.any() else None,
            "detector_false_pct": round(100.0 * float(np.mean(seen[~visible])), 3) if (~visible).any() else None,
            "detector_swaps_pct": round(100.0 * float(np.mean(swapped[both])), 3) if both.any() else None,
        }
    if "pf" in out["filters"]:
        pf = out["filters"]["pf"]
        raw = out["filters"].get("none")
        out["targets"] = {
            "pf_hand_position_rmse_le_3mm": pf["hand_position_rmse_mm"] <= 3.0,
            "pf_le_0p8_raw": None if raw is None else pf["hand_position_rmse_mm"] <= 0.8 * raw["hand_position_rmse_mm"],
            "pf_orientation_rmse_le_2deg": pf["orientation_rmse_deg"] <= 2.0,
            "pf_occlusion_error_le_10mm": pf["occlusion_max_error_mm"] <= 10.0,
            "pf_gripper_ge_99pct": pf["gripper_accuracy_pct"] is not None and pf["gripper_accuracy_pct"] >= 99.0,
        }
    return out
