"""``hmi-bench transport``: one-way latency of HandSamples through a real router on loopback.

Two client sessions talk through an ``hmi-router`` subprocess. Two streams are interleaved in
one run, so machine noise hits both alike:

- ``hand``: a ``HandSample`` encoded at send time (validation + msgpack), put with the hand QoS,
  decoded and validated in the subscriber's callback;
- ``raw``: bytes of the same size, put with the same QoS, not decoded.

Latency = time from just before encoding the message (or putting, for raw) to the end of the
subscriber's callback, on the same monotonic clock. The ratio hand/raw is the codec's and schema's overhead.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import numpy as np

from experiment.processes import Router, free_port
from shared import keys, messages, session

log = logging.getLogger("hmi.bench.transport")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--samples", type=int, default=5000, help="messages per stream (default 5000)")
    parser.add_argument("--rate", type=float, default=500.0, help="messages per second per stream (default 500)")


def _sample(seq: int) -> messages.HandSample:
    now = time.time()
    return messages.HandSample(
        seq=seq, t=now, t_capture=now, frame=seq, tracking=True,
        position_m=(0.1 + 1e-6 * seq, -0.05, 1.1), orientation_wxyz=(0.9238795, 0.0, 0.3826834, 0.0),
        grip_closed=False, aperture_m=0.081,
        markers_m=((0.1, -0.05, 1.1), (0.15, -0.02, 1.08), (0.13, -0.11, 1.09)),
    )


def _percentiles_us(ns: list[int]) -> dict[str, float]:
    a = np.asarray(ns, dtype=float) / 1e3
    return {"median_us": round(float(np.median(a)), 1), "p99_us": round(float(np.percentile(a, 99)), 1),
            "count": int(a.size)}


def run(args: argparse.Namespace) -> dict:
    if args.samples < 10 or args.rate <= 0:
        raise SystemExit("hmi-bench transport: --samples must be ≥ 10 and --rate > 0")
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with Router(listen=[endpoint]):
        settings = session.ZenohSettings(connect=[endpoint])
        pub_session = session.open_session(settings)
        sub_session = session.open_session(settings)
        try:
            return _measure(pub_session, sub_session, args.samples, args.rate)
        finally:
            pub_session.close()
            sub_session.close()


def _measure(pub_session, sub_session, n: int, rate_hz: float) -> dict:
    hand_key, raw_key = keys.hand("bench"), "hmi/bench/raw"
    size = len(_sample(0).encode())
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
        sample = _sample(seq)  # the station has its estimate as a message; the transport starts here
        sent["hand"][seq] = time.perf_counter_ns()
        hand_pub.put(sample.encode())
        time.sleep(max(0.0, t_next - period / 2 - time.perf_counter()))
        sent["raw"][seq] = time.perf_counter_ns()
        raw_pub.put(seq.to_bytes(8, "little") + padding)
        time.sleep(max(0.0, t_next - time.perf_counter()))
    done.wait(timeout=2.0)
    for s in subs:
        s.undeclare()
    lat = {k: [g - s for g, s in zip(got[k], sent[k]) if g] for k in sent}
    hand, raw = _percentiles_us(lat["hand"]), _percentiles_us(lat["raw"])
    return {
        "payload_bytes": size,
        "rate_hz": rate_hz,
        "hand_sample": hand,
        "raw_bytes": raw,
        "lost_hand": n - hand["count"],
        "lost_raw": n - raw["count"],
        "median_ratio_hand_to_raw": round(hand["median_us"] / raw["median_us"], 3),
        "targets": {"median_ratio_max": 1.25, "hand_median_us_max": 150.0},
    }
