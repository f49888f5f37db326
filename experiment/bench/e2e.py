"""``hmi-bench e2e``: frame capture → first joint command that uses the frame, through the router.

Router, site and station run as separate processes on loopback, the station on the synthetic
``wave`` scenario in real time. The site measures, for every hand sample, the time from the
sample's capture (``t_capture``, the station's clock) to the first joint command computed from it,
and reports it with the sample's sequence number in its telemetry (``hand_seq``,
``hand_latency_s``); both processes share this machine's clock. Each sample counts once.

The path measured: station pipeline (CamShift, markers, filter, pose) → encode → Zenoh → router →
Zenoh → decode and checks → the site's next control cycle (≤ 1 / rate) → IK → Ruckig → command.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time

import numpy as np

from experiment.bench.stats import percentile
from experiment.processes import Process, Router, free_port
from shared import keys, messages, session
from shared.messages import Mode

log = logging.getLogger("hmi.bench.e2e")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=20.0, help="measurement time (default 20 s)")
    parser.add_argument("--rate", type=float, default=500.0, help="site control rate, Hz (default 500)")


def run(args: argparse.Namespace) -> dict:
    if not 2.0 <= args.seconds <= 3600.0:
        raise SystemExit("hmi-bench e2e: --seconds must be within 2..3600")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    connect = ["--connect", endpoint]
    latencies: dict[int, float] = {}
    modes: dict[str, int] = {}
    lock = threading.Lock()

    def on_state(sample) -> None:
        state = messages.decode(sample.payload.to_bytes(), messages.RobotState)
        with lock:
            modes[state.mode] = modes.get(state.mode, 0) + 1
            if state.mode == Mode.TRACK and state.hand_seq is not None and state.hand_latency_s is not None:
                latencies.setdefault(state.hand_seq, state.hand_latency_s)

    with Router(listen=[endpoint]):
        zs = session.open_session(session.ZenohSettings(connect=[endpoint]))
        sub = zs.declare_subscriber(keys.state("arm0"), on_state)
        site = Process("hmi-site", ["--rate", str(args.rate), *connect]).start()
        station = Process("hmi-station", ["--source", "synthetic:wave", "--duration", str(args.seconds + 5.0),
                                          "--no-view", *connect]).start()
        try:
            time.sleep(3.0)  # start-up: sessions, first frames, TRACK
            with lock:
                latencies.clear()
            time.sleep(args.seconds)
            with lock:
                lat_ms = np.array(list(latencies.values())) * 1e3
                seen_modes = dict(modes)
        finally:
            station.stop()
            site.stop()
            sub.undeclare()
            zs.close()
    if lat_ms.size == 0:
        raise SystemExit(f"hmi-bench e2e: the site never tracked a sample (modes seen: {seen_modes})")
    return {
        "samples": int(lat_ms.size),
        "site_rate_hz": args.rate,
        "capture_to_command_median_ms": percentile(lat_ms, 50),
        "capture_to_command_p99_ms": percentile(lat_ms, 99),
        "capture_to_command_max_ms": round(float(lat_ms.max()), 3),
        "telemetry_modes_seen": seen_modes,
        "targets": {"median_ms_max": 4.0, "p99_ms_max": 8.0},
    }
