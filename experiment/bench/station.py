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

``--tracker hands`` times the markerless tracker instead, on real frames: a video of hand
photographs (``--photos DIR``, made by ``experiment.bench.hand_video``, or any ``--video FILE``)
read through the station's ``video:`` source as fast as it decodes, with the view off. It reports
the frame → ``HandSample`` time (the pipeline and the encoded message, ms: median, p99), the
sustained frames a second of the station's loop (reading and decoding the file, the pipeline, the
message: frames over the time they took), the process's CPU over that time (% of one core), and the
bare stack in the same run: a second MediaPipe ``HandLandmarker`` alone (VIDEO mode, the same
settings) on each frame right after the station's, so that the shared machine's load falls on both
alike, with the ratio. Targets (this
2-core machine, quiet): 30 fps sustained, frame → sample ≤ 25 ms median. OpenCV keeps its own
thread count here: MediaPipe's inference threads are its own.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import threading
import time
from pathlib import Path

import cv2
import numpy as np

from experiment.bench.stats import percentile, stats_us
from operator_station.config import FILTER_KINDS, StationConfig, TrackerKind
from operator_station.estimate import to_message
from operator_station.pipeline import StationPipeline
from operator_station.sim.scenarios import SCENARIOS
from operator_station.sim.source import FPS, SyntheticSource
from shared import config as shared_config

log = logging.getLogger("hmi.bench.station")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--scenario", choices=sorted(SCENARIOS), default="wave", help="synthetic scenario")
    parser.add_argument("--seed", type=int, default=0, help="scenario, renderer and filter seed")
    parser.add_argument("--frames", type=_positive, default=None,
                        help="frames to time after the warm-up (default: 600 of the scenario; hands: the whole video)")
    parser.add_argument("--warmup", type=int, default=30, help="frames left out at the start")
    parser.add_argument("--filter", choices=FILTER_KINDS, default="pf", help="marker filter")
    parser.add_argument("--station-config", default=None, metavar="TOML", help="station configuration file")
    parser.add_argument("--view", action="store_true",
                        help="also measure with an operator view attached (encoder, web server, one WebSocket "
                             "client) and report both figures and their ratio")
    parser.add_argument("--tracker", choices=tuple(TrackerKind), default=TrackerKind.GLOVE,
                        help="glove: the synthetic scenario through CamShift and markers (default); hands: real frames "
                             "(--photos or --video) through MediaPipe's hand landmarks")
    hands = parser.add_mutually_exclusive_group()
    hands.add_argument("--photos", type=Path, metavar="DIR",
                       help="--tracker hands: a folder of hand photographs (*/*.jpg), made into a video of 20 frames "
                            "each")
    hands.add_argument("--video", type=Path, metavar="FILE", help="--tracker hands: a video file of hands")


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a count ≥ 1, got {value}")
    return value


def run(args: argparse.Namespace) -> dict:
    if args.tracker == TrackerKind.HANDS:
        return _measure_hands(args)
    if args.frames is None:
        args.frames = 600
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
    render, stages, tracked, calls = [], {name: [] for name in (*pipeline.stages, "total")}, 0, []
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
        "pipeline_us": total, "stages_us": {name: stats_us(stages[name], "mean_us") for name in pipeline.stages},
        "renderer_us": renderer,
        "targets": {"pipeline_median_le_1p5ms": total["median_us"] <= 1500.0,
                    "renderer_le_15ms": renderer["median_us"] <= 15000.0},
    }, calls[args.warmup:]


def _measure_hands(args: argparse.Namespace) -> dict:
    """``--tracker hands``: the station on real frames and MediaPipe alone on the same (module docstring)."""
    import tempfile

    from experiment.bench.hand_video import photo_video
    from operator_station.cameras.base import EndOfStream
    from operator_station.cameras.capture import open_video
    from operator_station.trackers.factory import tracker_problem
    from operator_station.trackers.hands.landmarker import Landmarker
    from operator_station.trackers.hands.tracker import model_path

    if (args.photos is None) == (args.video is None):
        raise SystemExit("hmi-bench station --tracker hands: give --photos DIR or --video FILE")
    config = shared_config.load(StationConfig, args.station_config,
                                {"tracker.kind": TrackerKind.HANDS, "filter.kind": args.filter, "filter.seed": args.seed})
    if (problem := tracker_problem(config)) is not None:
        raise SystemExit(f"hmi-bench station --tracker hands: {problem}")
    with tempfile.TemporaryDirectory() as tmp:
        video = args.video
        if video is None:
            video = Path(tmp) / "photos.mp4"
            photo_video(args.photos, video)
        if not video.is_file():
            raise SystemExit(f"hmi-bench station --tracker hands: {video}: no such file")
        log.info("hands benchmark: %s, filter %s", video, args.filter)
        source, pipeline = open_video(str(video), realtime=False), StationPipeline(config)
        bare = Landmarker(config.tracker.hands, model_path(config))
        latency, bare_s, tracked, frames, busy_s, cpu_s = [], [], 0, 0, 0.0, 0.0
        try:
            while args.frames is None or frames < args.warmup + args.frames:
                wall0, cpu0 = time.perf_counter(), time.process_time()
                try:
                    frame = source.read()
                except EndOfStream:
                    break
                t0 = time.perf_counter()
                estimate = pipeline.process(frame)
                to_message(estimate).encode()
                t1 = time.perf_counter()
                busy_s, cpu_s = busy_s + t1 - wall0, cpu_s + time.process_time() - cpu0
                # the bare stack on the same frame, right after: the shared machine's load hits both alike
                bare.detect(frame.color_bgr, frame.t_capture_s)
                t2 = time.perf_counter()
                frames += 1
                if frames > args.warmup:
                    latency.append(t1 - t0)
                    bare_s.append(t2 - t1)
                    tracked += estimate.tracking
        finally:
            bare.close()
            pipeline.close()
            source.close()
    if not latency:
        raise SystemExit(f"hmi-bench station --tracker hands: {video} has no more than --warmup {args.warmup} frames")
    ms, bare_ms = np.asarray(latency) * 1e3, np.asarray(bare_s) * 1e3
    median, fps = percentile(ms, 50), round(frames / busy_s, 2)
    return {
        "tracker": TrackerKind.HANDS, "video": str(args.video or args.photos), "filter": args.filter,
        "frames": len(latency), "image": "640x480", "tracking_pct": round(100.0 * tracked / len(latency), 2),
        "frame_to_sample_median_ms": median, "frame_to_sample_p99_ms": percentile(ms, 99),
        "sustained_fps": fps, "cpu_pct_of_one_core": round(100.0 * cpu_s / busy_s, 1),
        "mediapipe_alone_median_ms": percentile(bare_ms, 50), "mediapipe_alone_p99_ms": percentile(bare_ms, 99),
        "ratio_median_to_mediapipe_alone": round(median / percentile(bare_ms, 50), 3),
        "targets": {"sustained_fps_ge_30": fps >= 30.0, "frame_to_sample_median_le_25ms": median <= 25.0},
    }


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
