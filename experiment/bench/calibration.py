"""``hmi-bench calibration``: a glove of other colours, tracked with the default thresholds and after
colour calibration (:mod:`operator_station.calibration`, ``hmi-station --calibrate``).

Per seed of the ``wave`` scenario, renders ``--duration`` s of a glove in ``--palette`` under the
sensor model's lighting (``operator_station.sim.kinect_model``, its parameters fixed), then runs the
station (default filter) on the frames after the first 3 s twice: with the default thresholds and with
those :func:`~operator_station.calibration.calibrate` learnt from the first 3 s. Per run:
``tracked_pct`` and ``palm_rmse_mm`` (over the tracked frames, against the rendered truth). A refused
calibration is reported with its reason. ``targets``: the default thresholds track a non-default
palette in 0 % of the frames; calibrated, every seed ≥ 95 % tracked with the palm RMSE ≤ 3 mm (the
bound of ``hmi-bench tracking``).
"""

from __future__ import annotations

import argparse

import numpy as np

from experiment.bench.tracking import _seed_range
from operator_station.calibration import CalibrationError, calibrate, describe
from operator_station.config import StationConfig
from operator_station.pipeline import StationPipeline
from operator_station.sim.glove import GlovePalette
from operator_station.sim.source import FPS, SyntheticSource

CAPTURE_S = 3.0
PALM_RMSE_BOUND_MM = 3.0
#: BGR albedos; ``green``: sRGB green (40, 170, 60) glove, orange (235, 120, 30) palm, purple (130, 40, 160) tips;
#: ``blue``: sRGB blue (40, 90, 200) glove, yellow (235, 200, 40) palm, red (205, 40, 40) tips — the rendered
#: room has a blue object larger than the glove, which the tracker would take: the calibration's check refuses it
PALETTES = {"default": GlovePalette(),
            "green": GlovePalette(glove=(60.0, 170.0, 40.0), palm=(30.0, 120.0, 235.0), tips=(160.0, 40.0, 130.0)),
            "blue": GlovePalette(glove=(200.0, 90.0, 40.0), palm=(40.0, 200.0, 235.0), tips=(40.0, 40.0, 205.0))}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--palette", choices=sorted(PALETTES), default="green", help="colours of glove and markers")
    parser.add_argument("--seeds", type=_seed_range, default=_seed_range("0-3"), metavar="A-B",
                        help="wave scenario seeds, A to B inclusive (default 0-3)")
    parser.add_argument("--duration", type=float, default=15.0, metavar="S",
                        help="seconds rendered per seed, the first 3 s for calibration (default 15)")


def _track(config: StationConfig, frames) -> dict:
    pipeline = StationPipeline(config)
    errors = [np.linalg.norm(e.position_m - f.truth.markers_m[0])
              for f in frames if (e := pipeline.process(f)).tracking]
    return {"tracked_pct": round(100.0 * len(errors) / len(frames), 1),
            "palm_rmse_mm": round(1e3 * float(np.sqrt(np.mean(np.square(errors)))), 3) if errors else None}


def _one(seed: int, palette: GlovePalette, duration_s: float) -> dict:
    source = SyntheticSource("wave", seed=seed, palette=palette, duration_s=duration_s)
    frames = [source.read() for _ in range(int(round(duration_s * FPS)))]
    split = int(round(CAPTURE_S * FPS))
    config = StationConfig()
    out = {"seed": seed, "default": _track(config, frames[split:])}
    try:
        learnt = calibrate(frames[:split], config)
    except CalibrationError as exc:
        out["refused"] = str(exc)
        return out
    out["calibrated"] = _track(learnt.apply(config), frames[split:])
    out["thresholds"] = describe(learnt)
    return out


def run(args: argparse.Namespace) -> dict:
    if not CAPTURE_S < args.duration <= 3600:
        raise SystemExit(f"--duration: expected more than {CAPTURE_S:g} s (the capture) and at most 3600 s")
    per_seed = [_one(seed, PALETTES[args.palette], args.duration) for seed in args.seeds]
    calibrated = [r.get("calibrated") for r in per_seed]
    ok = all(c is not None for c in calibrated)
    return {"palette": args.palette, "duration_s": args.duration, "capture_s": CAPTURE_S, "per_seed": per_seed,
            "targets": {
                "default_tracks_0_pct": None if args.palette == "default" else
                all(r["default"]["tracked_pct"] == 0.0 for r in per_seed),
                "calibrated_ge_95_pct": ok and all(c["tracked_pct"] >= 95.0 for c in calibrated),
                "calibrated_palm_rmse_le_3mm": ok and all(c["palm_rmse_mm"] is not None
                                                          and c["palm_rmse_mm"] <= PALM_RMSE_BOUND_MM
                                                          for c in calibrated)}}
