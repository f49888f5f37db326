"""``hmi-bench station``: per-frame time of the station pipeline at 640×480 on one thread.

Renders a synthetic scenario (the renderer's own time per frame is reported separately;
the source is not part of the pipeline's time), runs ``StationPipeline.process`` on each
frame with OpenCV limited to one thread, and reports median and p99 per stage (tracker,
markers, filter, pose + gripper) and in total, in µs. The first ``--warmup`` frames
(acquisition, caches) are left out.

``--view`` runs the same measurement a second time with an operator view attached as a
consumer (``operator_station.view.server``: its encoder thread drawing and JPEG-encoding at ≤ 15 fps,
its web server pushing to one browser-less WebSocket client) and reports, under ``"view"``, the
pipeline's time with the view, the time of the consumer call on the pipeline's thread, what
the encoder and the client did, and the ratios to the run without the view (target: within
10 %).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import threading
import time

import cv2
import numpy as np

from experiment.bench.stats import percentile, stats_us
from operator_station.config import FILTER_KINDS, StationConfig
from operator_station.pipeline import STAGES, StationPipeline
from operator_station.sim.scenarios import SCENARIOS
from operator_station.sim.source import FPS, SyntheticSource
from shared import config as shared_config

log = logging.getLogger("hmi.bench.station")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", choices=sorted(SCENARIOS), default="wave", help="synthetic scenario")
    parser.add_argument("--seed", type=int, default=0, help="scenario, renderer and filter seed")
    parser.add_argument("--frames", type=_positive, default=600, help="frames to time (after the warm-up)")
    parser.add_argument("--warmup", type=int, default=30, help="frames left out at the start")
    parser.add_argument("--filter", choices=FILTER_KINDS, default="pf", help="marker filter")
    parser.add_argument("--station-config", default=None, metavar="TOML", help="station configuration file")
    parser.add_argument("--view", action="store_true",
                        help="also measure with an operator view attached (encoder, web server, one WebSocket "
                             "client) and report both figures and their ratio")


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a count ≥ 1, got {value}")
    return value


def run(args: argparse.Namespace) -> dict:
    cv2.setNumThreads(1)
    config = shared_config.load(StationConfig, args.station_config,
                                {"filter.kind": args.filter, "filter.seed": args.seed})
    log.info("station benchmark: %d frames of %s, filter %s, one OpenCV thread", args.frames, args.scenario,
             args.filter)
    result, _ = _measure(args, config)
    if args.view:
        result["view"] = _measure_with_view(args, config, result["pipeline_us"])
    return result


def _measure(args: argparse.Namespace, config: StationConfig, consumer=None) -> tuple[dict, list[float]]:
    """The benchmark's figures, and the times (s) of the ``consumer`` calls after each frame."""
    total_frames = args.warmup + args.frames
    source = SyntheticSource(args.scenario, seed=args.seed, intrinsics=config.camera.color,
                             duration_s=total_frames / FPS + 1.0, t0_s=0.0)
    pipeline = StationPipeline(config)
    render, stages, tracked, calls = [], {name: [] for name in (*STAGES, "total")}, 0, []
    for i in range(total_frames):
        t0 = time.perf_counter()
        frame = source.read()
        t1 = time.perf_counter()
        estimate = pipeline.process(frame)
        if consumer is not None:
            t2 = time.perf_counter()
            consumer(frame, estimate)
            calls.append(time.perf_counter() - t2)
        if i < args.warmup:
            continue
        render.append(t1 - t0)
        tracked += estimate.tracking
        for name in stages:
            stages[name].append(estimate.timings_s[name])
    total, renderer = stats_us(stages["total"], "mean_us"), stats_us(render, "mean_us")
    return {
        "scenario": args.scenario, "filter": args.filter, "frames": args.frames, "image": "640x480",
        "opencv_threads": cv2.getNumThreads(), "tracking_pct": round(100.0 * tracked / args.frames, 2),
        "pipeline_us": total, "stages_us": {name: stats_us(stages[name], "mean_us") for name in STAGES},
        "renderer_us": renderer,
        "targets": {"pipeline_median_le_1p5ms": total["median_us"] <= 1500.0,
                    "renderer_le_15ms": renderer["median_us"] <= 15000.0},
    }, calls[args.warmup:]


def _measure_with_view(args: argparse.Namespace, config: StationConfig, without_us: dict) -> dict:
    from operator_station.view.server import OperatorView

    view = OperatorView("127.0.0.1", 0, None, config.robot, config.camera.color)
    if not view.start():
        raise SystemExit("hmi-bench station --view: the operator view could not listen on 127.0.0.1")
    client = _ViewClient(view.url + "ws")
    try:
        t0 = time.monotonic()
        with_view, calls = _measure(args, config, view)
        elapsed_s = time.monotonic() - t0
    finally:
        client.close()
        view.close()
    pipeline = with_view["pipeline_us"]
    encode = np.asarray(view.encode_s) * 1e3
    call = stats_us(calls, "mean_us")
    fps = (view.frames_encoded - 1) / elapsed_s  # n frames span at least (n - 1) periods
    return {
        "pipeline_us": pipeline, "stages_us": with_view["stages_us"], "view_call_us": call,
        "encoder": {"frames_offered": view.frames_in, "frames_encoded": view.frames_encoded,
                    "frames_dropped": view.frames_dropped, "fps": round(fps, 2),
                    "max_fps": view.config.max_fps,
                    "draw_and_jpeg_median_ms": percentile(encode, 50),
                    "draw_and_jpeg_p99_ms": percentile(encode, 99)},
        "client_frames_received": client.frames, "client_bytes_received": client.bytes,
        "ratio_median": round(pipeline["median_us"] / without_us["median_us"], 3),
        "ratio_p99": round(pipeline["p99_us"] / without_us["p99_us"], 3),
        "ratio_median_with_call": round((pipeline["median_us"] + call["median_us"]) / without_us["median_us"], 3),
        "targets": {"pipeline_median_within_10pct": pipeline["median_us"] <= 1.10 * without_us["median_us"],
                    "encoder_within_max_fps": fps <= view.config.max_fps},
    }


class _ViewClient:
    """A browser-less WebSocket client of the operator view, in its own thread: counts frames."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.frames = self.bytes = 0
        self.connected = threading.Event()
        self._stop = threading.Event()
        self.thread = threading.Thread(target=lambda: asyncio.run(self._receive()), name="bench-view-client")
        self.thread.start()
        if not self.connected.wait(10.0):
            raise SystemExit(f"hmi-bench station --view: no WebSocket connection to {url}")

    async def _receive(self) -> None:
        import aiohttp

        async with aiohttp.ClientSession() as session, session.ws_connect(self.url) as ws:
            self.connected.set()
            while not self._stop.is_set():
                try:
                    msg = await ws.receive(timeout=0.2)
                except asyncio.TimeoutError:
                    continue
                if msg.type == aiohttp.WSMsgType.BINARY:
                    self.frames += 1
                    self.bytes += len(msg.data)
                elif msg.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED, aiohttp.WSMsgType.ERROR):
                    return

    def close(self) -> None:
        self._stop.set()
        self.thread.join()
