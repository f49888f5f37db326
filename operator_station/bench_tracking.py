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
* ``tracking_lost_pct``: frames with ``tracking = false``.

``targets`` checks the issue's targets for ``pf``.
"""

from __future__ import annotations

import argparse
import logging

import numpy as np

from operator_station.config import FILTER_KINDS, StationConfig
from operator_station.pipeline import StationPipeline
from operator_station.pose import MARKER_NAMES, GripperHysteresis
from operator_station.synthetic import FPS, SCENARIOS, SyntheticSource
from shared import config as shared_config
from shared.geometry import rotation_angle_rad

log = logging.getLogger("hmi.bench.tracking")

SHORT_OCCLUSION_S = 0.5
TRANSITION_MARGIN_S = 0.1


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", choices=sorted(SCENARIOS), default="wave", help="synthetic scenario")
    parser.add_argument("--seed", type=int, default=0, help="scenario, renderer and filter seed")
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


def _rms(x: np.ndarray) -> float:
    x = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")


def _true_grip(apertures: np.ndarray, config: StationConfig) -> np.ndarray:
    hyst = GripperHysteresis(config.gripper)
    return np.array([hyst.update(a) for a in apertures])


def run(args: argparse.Namespace) -> dict:
    filters = args.filters
    configs = {}
    for kind in filters:
        configs[kind] = shared_config.load(StationConfig, args.station_config,
                                           {"filter.kind": kind, "filter.seed": args.seed})
    source = SyntheticSource(args.scenario, seed=args.seed, intrinsics=configs[filters[0]].camera.color,
                             duration_s=args.duration, t0_s=0.0)
    pipelines = {kind: StationPipeline(cfg) for kind, cfg in configs.items()}
    log.info("tracking benchmark: scenario %s seed %d, %.0f s, filters %s", args.scenario, args.seed,
             source.duration_s, ", ".join(filters))
    truth, results = [], {kind: [] for kind in filters}
    while source.index / FPS < source.duration_s:
        frame = source.read()
        truth.append(frame.truth)
        for kind, pipeline in pipelines.items():
            results[kind].append(pipeline.process(frame))
    t = np.array([tr.t_s for tr in truth])
    true_markers = np.array([tr.markers_m for tr in truth])
    true_R = np.array([tr.state.orientation for tr in truth])
    hidden = np.array([tr.occluded for tr in truth])
    true_grip = _true_grip(np.array([tr.state.aperture_m for tr in truth]), configs[filters[0]])
    flips = t[1:][true_grip[1:] != true_grip[:-1]]
    far = np.array([not np.any(np.abs(flips - ti) <= TRANSITION_MARGIN_S) for ti in t])
    events = source.scenario.occlusion_events(source.duration_s)
    short = np.zeros(len(t), bool)
    for start, end, _ in events:
        if end - start <= SHORT_OCCLUSION_S:
            short |= (t >= start) & (t < end)

    out = {"scenario": args.scenario, "seed": args.seed, "frames": len(t), "duration_s": round(len(t) / FPS, 3),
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
        out["filters"][kind] = {
            "marker_rmse_mm": {name: round(_rms(err[ok, i]) * 1e3, 3) for i, name in enumerate(MARKER_NAMES)},
            "hand_position_rmse_mm": round(_rms(err[ok, 0]) * 1e3, 3),
            "hand_position_p99_mm": round(float(np.percentile(err[ok, 0], 99)) * 1e3, 3) if ok.any() else None,
            "orientation_rmse_deg": round(_rms(ang[ok]), 3),
            "orientation_p99_deg": round(float(np.percentile(ang[ok], 99)), 3) if ok.any() else None,
            "occlusion_max_error_mm": round(float(hidden_err[short].max(initial=0.0)) * 1e3, 3),
            "occlusion_max_error_all_mm": round(float(hidden_err.max(initial=0.0)) * 1e3, 3),
            "gripper_accuracy_pct": round(100.0 * float(np.mean(grip[far & ok] == true_grip[far & ok])), 3)
            if (far & ok).any() else None,
            "tracking_lost_pct": round(100.0 * float(np.mean(~ok)), 3),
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
