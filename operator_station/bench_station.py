"""``hmi-bench station``: per-frame time of the station pipeline at 640×480 on one thread.

Renders a synthetic scenario (the renderer's own time per frame is reported separately;
the source is not part of the pipeline's time), runs ``StationPipeline.process`` on each
frame with OpenCV limited to one thread, and reports median and p99 per stage (tracker,
markers, filter, pose + gripper) and in total, in µs. The first ``--warmup`` frames
(acquisition, caches) are left out.
"""

from __future__ import annotations

import argparse
import logging
import time

import cv2
import numpy as np

from operator_station.config import FILTER_KINDS, StationConfig
from operator_station.pipeline import STAGES, StationPipeline
from operator_station.synthetic import FPS, SCENARIOS, SyntheticSource
from shared import config as shared_config

log = logging.getLogger("hmi.bench.station")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", choices=sorted(SCENARIOS), default="wave", help="synthetic scenario")
    parser.add_argument("--seed", type=int, default=0, help="scenario, renderer and filter seed")
    parser.add_argument("--frames", type=_positive, default=600, help="frames to time (after the warm-up)")
    parser.add_argument("--warmup", type=int, default=30, help="frames left out at the start")
    parser.add_argument("--filter", choices=FILTER_KINDS, default="pf", help="marker filter")
    parser.add_argument("--station-config", default=None, metavar="TOML", help="station configuration file")


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a count ≥ 1, got {value}")
    return value


def _stats_us(values) -> dict:
    v = np.asarray(values) * 1e6
    return {"median_us": round(float(np.median(v)), 1), "p99_us": round(float(np.percentile(v, 99)), 1),
            "mean_us": round(float(np.mean(v)), 1)}


def run(args: argparse.Namespace) -> dict:
    cv2.setNumThreads(1)
    config = shared_config.load(StationConfig, args.station_config,
                                {"filter.kind": args.filter, "filter.seed": args.seed})
    total_frames = args.warmup + args.frames
    source = SyntheticSource(args.scenario, seed=args.seed, intrinsics=config.camera.color,
                             duration_s=total_frames / FPS + 1.0, t0_s=0.0)
    pipeline = StationPipeline(config)
    log.info("station benchmark: %d frames of %s, filter %s, one OpenCV thread", args.frames, args.scenario,
             args.filter)
    render, stages, tracked = [], {name: [] for name in (*STAGES, "total")}, 0
    for i in range(total_frames):
        t0 = time.perf_counter()
        frame = source.read()
        t1 = time.perf_counter()
        estimate = pipeline.process(frame)
        if i < args.warmup:
            continue
        render.append(t1 - t0)
        tracked += estimate.tracking
        for name in stages:
            stages[name].append(estimate.timings_s[name])
    total = _stats_us(stages["total"])
    return {
        "scenario": args.scenario, "filter": args.filter, "frames": args.frames, "image": "640x480",
        "opencv_threads": cv2.getNumThreads(), "tracking_pct": round(100.0 * tracked / args.frames, 2),
        "pipeline_us": total, "stages_us": {name: _stats_us(stages[name]) for name in STAGES},
        "renderer_us": _stats_us(render),
        "targets": {"pipeline_median_le_1p5ms": total["median_us"] <= 1500.0,
                    "renderer_le_15ms": _stats_us(render)["median_us"] <= 15000.0},
    }
