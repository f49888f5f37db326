"""``hmi-bench transport``: one-way latency of HandSamples through a real router on loopback.

Two client sessions talk through an ``hmi-router`` subprocess, without the shipped cap on the
hand stream (the streams run at 500 a second by default). Two streams are interleaved in one run,
so machine noise hits both alike:

- ``hand``: a ``HandSample`` encoded at send time (validation + msgpack), put with the hand QoS,
  decoded and validated in the subscriber's callback;
- ``raw``: bytes of the same size, put with the same QoS, not decoded.

Latency = time from just before encoding the message (or putting, for raw) to the end of the
subscriber's callback, on the same monotonic clock. The ratio hand/raw is the codec's and schema's overhead.

``--with-video`` runs the hand stream in ``VIDEO_BLOCKS`` alternating blocks with the
EE camera stream off and on, in the same run: a :class:`~robot_site.camera.stream.CameraStreamer`
on the subscribing (site) session sends its worst case, frames of noise that JPEG cannot shrink,
at the default cap (2 Mbit/s, ≤ 15 fps) through the same router to the publishing (station)
session, where the operator view's :class:`~operator_station.view.remote_site.RemoteSite` receives and
checks them. Reported under ``"with_video"``: the hand sample's median and p99 with the video off
and on, their ratios (target: p99 on ≤ 1.1 × off), what the stream sent, and the station
pipeline's time per frame (``StationPipeline.process`` on rendered frames, on this thread) with
the video off and on, also in alternating blocks (target: within ±5 %), and the site's 500 Hz
loop (``hmi-bench site``'s deadline run, ``SITE_LOOP_S`` per block) with its own simulated EE
camera stream off and on (rendered and encoded on the stream's thread, the loop handing over
snapshots): its deadline misses. The top-level keys are then those of the video-off blocks.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import numpy as np

from experiment.bench.samples import hand_now
from experiment.bench.site_loop import SimulatedSite, deadline_misses
from experiment.bench.stats import stats_us
from experiment.processes import Router, free_port
from shared import keys, messages, session

log = logging.getLogger("hmi.bench.transport")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--samples", type=int, default=5000, help="messages per stream (default 5000)")
    parser.add_argument("--rate", type=float, default=500.0, help="messages per second per stream (default 500)")
    parser.add_argument("--with-video", action="store_true",
                        help="alternate blocks with the EE camera stream off and on (2 Mbit/s of JPEG the other way) "
                             "and compare the hand latency, the station pipeline's time and the site loop's misses")


def _latency_stats(ns: list[int]) -> dict:
    """Median, p99 (µs) and count of one-way latencies given in ns."""
    return stats_us(np.asarray(ns, dtype=float) / 1e9, "count")


def run(args: argparse.Namespace) -> dict:
    if args.samples < 10 or args.rate <= 0:
        raise SystemExit("hmi-bench transport: --samples must be ≥ 10 and --rate > 0")
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with Router(listen=[endpoint], capped=False):
        settings = session.ZenohSettings(connect=[endpoint])
        pub_session = session.open_session(settings)
        sub_session = session.open_session(settings)
        try:
            if args.with_video:
                result = _measure_with_video(pub_session, sub_session, args.samples, args.rate)
            else:
                result = _measure(pub_session, sub_session, args.samples, args.rate)
            return {**result, "codec": codec_cost()}
        finally:
            pub_session.close()
            sub_session.close()


def codec_cost(repeats: int = 20_000) -> dict:
    """The codec alone, without the machine's scheduling noise of the latency run: encode (with its
    validation) and decode (with full validation) of one HandSample against the bare stack,
    ``msgpack.packb`` + ``unpackb`` of the same map, best of 5 runs of ``repeats``."""
    import timeit

    import msgpack

    sample = hand_now(1)
    payload = sample.encode()
    body = msgpack.unpackb(payload)

    def best_us(fn) -> float:
        return round(min(timeit.repeat(fn, number=repeats, repeat=5)) / repeats * 1e6, 2)

    encode_us = best_us(sample.encode)
    decode_us = best_us(lambda: messages.decode(payload, messages.HandSample))
    bare_us = best_us(lambda: msgpack.unpackb(msgpack.packb(body)))
    return {"encode_us": encode_us, "decode_us": decode_us, "msgpack_pack_unpack_us": bare_us,
            "ratio_to_msgpack": round((encode_us + decode_us) / bare_us, 2)}


def _measure(pub_session, sub_session, n: int, rate_hz: float) -> dict:
    return _summary(_latencies(pub_session, sub_session, n, rate_hz), n, rate_hz)


def _latencies(pub_session, sub_session, n: int, rate_hz: float) -> dict[str, list[int]]:
    """One-way latencies (ns) of ``n`` messages per stream, ``hand`` and ``raw``."""
    hand_key, raw_key = keys.hand("bench"), "hmi/bench/raw"
    size = len(hand_now(0).encode())
    sent = {"hand": [0] * n, "raw": [0] * n}
    got = {"hand": [0] * n, "raw": [0] * n}
    done = threading.Event()
    remaining = [2 * n]

    def mark(stream: str, seq: int) -> None:
        if got[stream][seq] == 0:
            got[stream][seq] = time.perf_counter_ns()
            remaining[0] -= 1
            if remaining[0] == 0:
                done.set()

    def on_hand(sample) -> None:
        msg = messages.decode(sample.payload.to_bytes(), messages.HandSample)
        if msg.seq < n:
            mark("hand", msg.seq)

    def on_raw(sample) -> None:
        seq = int.from_bytes(sample.payload.to_bytes()[:8], "little")
        if seq < n:
            mark("raw", seq)

    subs = [sub_session.declare_subscriber(hand_key, on_hand), sub_session.declare_subscriber(raw_key, on_raw)]
    hand_pub = session.declare_publisher(pub_session, hand_key, messages.HandSample)
    raw_pub = session.declare_publisher(pub_session, raw_key, messages.HandSample)
    time.sleep(0.5)  # let the declarations propagate through the router
    padding = bytes(size - 8)
    period = 1.0 / rate_hz
    t_next = time.perf_counter()
    for seq in range(n):
        t_next += period
        sample = hand_now(seq)  # the station has its estimate as a message; the transport starts here
        sent["hand"][seq] = time.perf_counter_ns()
        hand_pub.put(sample.encode())
        time.sleep(max(0.0, t_next - period / 2 - time.perf_counter()))
        sent["raw"][seq] = time.perf_counter_ns()
        raw_pub.put(seq.to_bytes(8, "little") + padding)
        time.sleep(max(0.0, t_next - time.perf_counter()))
    done.wait(timeout=2.0)
    for s in subs:
        s.undeclare()
    for p in (hand_pub, raw_pub):
        p.undeclare()
    return {k: [g - s for g, s in zip(got[k], sent[k]) if g] for k in sent}


def _summary(lat: dict[str, list[int]], n: int, rate_hz: float) -> dict:
    hand, raw = _latency_stats(lat["hand"]), _latency_stats(lat["raw"])
    return {
        "payload_bytes": len(hand_now(0).encode()),
        "rate_hz": rate_hz,
        "hand_sample": hand,
        "raw_bytes": raw,
        "lost_hand": n - hand["count"],
        "lost_raw": n - raw["count"],
        "median_ratio_hand_to_raw": round(hand["median_us"] / raw["median_us"], 3),
        "targets": {"median_ratio_max": 1.25, "hand_median_us_max": 150.0},
    }


VIDEO_BLOCKS = 10
PIPELINE_FRAMES = 60
SITE_LOOP_S = 3.0


class _NoiseFrames:
    """The stream's worst case: frames of noise, which JPEG cannot shrink (made in advance, so
    that making them costs nothing while timing)."""

    def __init__(self, width: int, height: int, count: int = 8):
        rng = np.random.default_rng(0)
        self.frames = [rng.integers(0, 256, (height, width, 3), dtype=np.uint8) for _ in range(count)]
        self.i = 0

    def frame(self):
        self.i += 1
        return self.frames[self.i % len(self.frames)], time.time()


def _measure_with_video(pub_session, sub_session, n: int, rate_hz: float) -> dict:
    from operator_station.config import StationConfig
    from operator_station.pipeline import StationPipeline
    from operator_station.sim.source import FPS, SyntheticSource
    from operator_station.view.remote_site import RemoteSite
    from robot_site.camera.stream import CameraStreamer
    from robot_site.config import StreamConfig

    stream_config, station_config = StreamConfig(), StationConfig()
    total = (VIDEO_BLOCKS + 1) * PIPELINE_FRAMES  # one block of warm-up, then one per block, in sequence
    source = SyntheticSource("wave", seed=0, intrinsics=station_config.camera.color, duration_s=total / FPS + 1.0,
                             t0_s=0.0)
    frames = [source.read() for _ in range(total)]
    pipeline = StationPipeline(station_config)
    for frame in frames[:PIPELINE_FRAMES]:
        pipeline.process(frame)
    noise = _NoiseFrames(stream_config.width_px, stream_config.height_px)
    lat = {False: {"hand": [], "raw": []}, True: {"hand": [], "raw": []}}
    pipeline_s = {False: [], True: []}
    sent = {"frames": 0, "bytes": 0, "seconds": 0.0, "over_budget": 0}
    received = [0]
    per_block = max(10, n // (VIDEO_BLOCKS // 2))
    for block in range(VIDEO_BLOCKS):
        video = block % 2 == 1
        streamer = remote = None
        if video:
            remote = RemoteSite(pub_session, "bench", lambda slot, value: received.__setitem__(0, received[0] + (slot == "ee")))
            streamer = CameraStreamer(sub_session, "bench", "ee", noise, stream_config)
        t0 = time.monotonic()
        try:
            if video:
                time.sleep(1.0)  # let the stream settle to its budget
            for k, v in _latencies(pub_session, sub_session, per_block, rate_hz).items():
                lat[video][k].extend(v)
            for frame in frames[(block + 1) * PIPELINE_FRAMES:(block + 2) * PIPELINE_FRAMES]:
                pipeline_s[video].append(pipeline.process(frame).timings_s["total"])
        finally:
            if streamer is not None:
                sent["seconds"] += time.monotonic() - t0
                before = streamer.stats()
                streamer.close()
                remote.close()
                sent["frames"] += before["frames_sent"]
                sent["bytes"] += before["bytes_sent"]
                sent["over_budget"] += before["frames_over_budget"]
        log.info("block %d (video %s) done", block, "on" if video else "off")
    site_loop = _site_loop_with_video(sub_session, pub_session, stream_config)
    result = _summary(lat[False], per_block * (VIDEO_BLOCKS // 2), rate_hz)
    off, on = _latency_stats(lat[False]["hand"]), _latency_stats(lat[True]["hand"])
    pipe_off, pipe_on = (1e3 * float(np.median(pipeline_s[v])) for v in (False, True))
    result["with_video"] = {
        "hand_sample_video_off": off,
        "hand_sample_video_on": on,
        "p99_ratio_on_to_off": round(on["p99_us"] / off["p99_us"], 3),
        "median_ratio_on_to_off": round(on["median_us"] / off["median_us"], 3),
        "lost_hand_video_on": per_block * (VIDEO_BLOCKS // 2) - on["count"],
        "video_frames_sent": sent["frames"],
        "video_frames_received": received[0],
        "video_fps": round(sent["frames"] / sent["seconds"], 2) if sent["seconds"] else None,
        "video_mbit_s": round(8 * sent["bytes"] / sent["seconds"] / 1e6, 3) if sent["seconds"] else None,
        "video_cap_mbit_s": stream_config.max_bitrate_mbit_s,
        "station_pipeline_median_ms_video_off": round(pipe_off, 3),
        "station_pipeline_median_ms_video_on": round(pipe_on, 3),
        "station_pipeline_ratio_on_to_off": round(pipe_on / pipe_off, 3),
        "site_loop_500hz": site_loop,
        "targets": {"p99_ratio_max": 1.1, "station_pipeline_ratio_range": [0.95, 1.05]},
    }
    return result


def _site_loop_with_video(site_session, station_session, stream_config) -> dict:
    """Deadline misses of the site's 500 Hz loop with its EE camera stream off and on (alternating),
    the stream subscribed to on ``station_session`` (a stream nobody subscribes to sends nothing)."""
    from robot_site.camera.stream import CameraStreamer, SimulatedFrames
    from robot_site.config import EECameraConfig

    cycles, misses = {False: 0, True: 0}, {False: 0, True: 0}
    for block in range(6):
        video = block % 2 == 1
        frames = SimulatedFrames(EECameraConfig(), stream_config) if video else None
        streamer = CameraStreamer(site_session, "bench", "ee", frames, stream_config) if video else None
        viewer = station_session.declare_subscriber(streamer.key, lambda sample: None) if video else None
        try:
            r = deadline_misses(SimulatedSite(), 500.0, SITE_LOOP_S, frames.offer if video else None)
        finally:
            if streamer is not None:
                sent = streamer.frames_sent
                viewer.undeclare()
                streamer.close()
        if video and sent == 0:
            raise RuntimeError("the simulated EE camera stream sent nothing")
        cycles[video] += r["cycles"]
        misses[video] += r["misses"]
    pct = {v: round(100.0 * misses[v] / max(cycles[v], 1), 3) for v in (False, True)}
    return {"cycles_video_off": cycles[False], "cycles_video_on": cycles[True],
            "miss_pct_video_off": pct[False], "miss_pct_video_on": pct[True]}
