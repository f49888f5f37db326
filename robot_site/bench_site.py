"""``hmi-bench site``: the control cycle's compute time and the real-time loop's deadline misses.

1. Compute time: :meth:`SiteController.step` (watchdog, AMT, virtual pose, DLS IK on Pinocchio,
   Ruckig, position-limit braking, limit check, sim driver and its world (``--world``: kinematic
   or MuJoCo, whose camera cycles render offscreen); the EE camera on every
   ``rate/50``-th cycle) in simulated time, with a hand moving on a 5 cm circle at 30 Hz, timed
   cycle by cycle on ``perf_counter``. Quoted: median and p99 over all cycles, over the cycles
   without the camera, and over the camera cycles; plus the two big stages alone (``ik.solve``,
   ``VelocityTrajectory.update``).
2. Deadline misses: the CLI's :class:`~robot_site.runtime.FixedRateLoop` at 500 Hz and at 1 kHz for
   ``--seconds`` each, running the same step plus the CLI's 50 Hz telemetry (RobotState and
   SceneState built and encoded), with samples arriving at 30 Hz. A miss is a cycle that ends
   after the next cycle's release.

Targets (issue 4): median ≤ 100 µs; misses ≤ 0.1 % at 500 Hz and ≤ 1 % at 1 kHz.
"""

from __future__ import annotations

import argparse
import logging
import math
import threading
import time

import numpy as np

log = logging.getLogger("hmi.bench.site")


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=30.0,
                        help="real-time run per rate for the deadline-miss rate (default 30)")
    parser.add_argument("--cycles", type=int, default=20000, help="cycles timed for the compute time (default 20000)")
    parser.add_argument("--model", default="grb3016", help="robot model (default grb3016)")
    parser.add_argument("--mapping", default="amt", choices=["amt", "direct"], help="hand mapping (default amt)")
    parser.add_argument("--world", default="kinematic", choices=["kinematic", "mujoco"],
                        help="simulated world the driver moves (default kinematic)")


def _rig(args, rate_hz: float):
    from robot_site.config import SiteConfig
    from robot_site.control import build_site

    config = SiteConfig()
    config.robot.model = args.model
    config.amt.mapping = args.mapping
    config.world.kind = args.world
    config.control.rate_hz = rate_hz
    return build_site(config)


def _hand(seq: int, t: float):
    from shared.messages import HandSample

    phase = 2.0 * math.pi * t / 4.0
    palm = (0.05 * math.cos(phase), 0.05 * math.sin(phase), 0.8)
    return HandSample(seq=seq, t=t, t_capture=t, frame=seq, tracking=True, position_m=palm,
                      orientation_wxyz=(1.0, 0.0, 0.0, 0.0), grip_closed=False, aperture_m=0.08,
                      markers_m=(palm, palm, palm))


def _stats_us(seconds: np.ndarray) -> dict:
    us = np.asarray(seconds) * 1e6
    return {"median_us": round(float(np.median(us)), 1), "p99_us": round(float(np.percentile(us, 99)), 1),
            "max_us": round(float(us.max()), 1), "n": int(us.size)}


def _compute_time(args) -> dict:
    controller, _ = _rig(args, 500.0)
    dt, t0 = controller.dt_s, 1.7e9
    every = max(1, round(500.0 / controller.config.camera.rate_hz))
    times = np.empty(args.cycles)
    seq = 0
    for k in range(args.cycles):
        now = t0 + k * dt
        sample = None
        if k % 17 == 0:  # ≈ 30 Hz at 500 Hz
            seq += 1
            sample = _hand(seq, now)
        start = time.perf_counter()
        controller.step(now, sample)
        times[k] = time.perf_counter() - start
    camera = np.arange(args.cycles) % every == 0
    warm = np.arange(args.cycles) >= 100
    ik, traj, model = controller.ik, controller.trajectory, controller.model
    q = controller.out.q.copy()
    err = np.array([1e-3, -1e-3, 5e-4, 1e-3, 0.0, -1e-3])
    target = 0.1 * model.dq_max
    stage = {}
    for name, call in (("ik_solve", lambda: ik.solve(q, err)), ("ruckig_update", lambda: traj.update(target))):
        samples = []
        for _ in range(5000):
            start = time.perf_counter()
            call()
            samples.append(time.perf_counter() - start)
        stage[name] = _stats_us(samples)
    return {
        "step": _stats_us(times[warm]),
        "step_without_camera": _stats_us(times[warm & ~camera]),
        "step_with_camera": _stats_us(times[warm & camera]),
        "stages": stage,
        "mode_at_end": controller.watchdog.mode,
        "driver_violations": controller.driver.violations,
    }


def _deadline_misses(args, rate_hz: float, on_telemetry=None) -> dict:
    """The loop's misses; ``on_telemetry(now, world)`` runs with the telemetry (as the CLI's
    hand-over of a camera snapshot does)."""
    from robot_site.runtime import FixedRateLoop

    controller, world = _rig(args, rate_hz)
    loop = FixedRateLoop(rate_hz)
    telemetry_every = max(1, round(rate_hz / 50.0))
    compute = []
    state = {"seq": 0, "next_sample": time.time()}

    def body() -> None:
        start = time.perf_counter()
        now = time.time()
        sample = None
        if now >= state["next_sample"]:
            state["seq"] += 1
            state["next_sample"] += 1.0 / 30.0
            sample = _hand(state["seq"], now)
        controller.step(now, sample)
        if loop.cycles % telemetry_every == 0:
            controller.state_message(state["seq"], now).encode()
            world.scene(state["seq"], now).encode()
            if on_telemetry is not None:
                on_telemetry(now, world)
        compute.append(time.perf_counter() - start)

    loop.run(body, threading.Event(), args.seconds)
    return {
        "rate_hz": rate_hz,
        "seconds": args.seconds,
        "cycles": loop.cycles,
        "expected_cycles": int(round(args.seconds * rate_hz)),
        "misses": loop.overruns,
        "miss_pct": round(100.0 * loop.overruns / max(loop.cycles, 1), 4),
        "skipped_cycles": loop.skipped,
        "cycle_compute": _stats_us(compute),
        "mode_at_end": controller.watchdog.mode,
    }


def run(args: argparse.Namespace) -> dict:
    if args.seconds <= 0 or args.cycles < 1000:
        raise SystemExit("hmi-bench site: --seconds must be > 0 and --cycles >= 1000")
    log.info("timing %d control cycles", args.cycles)
    compute = _compute_time(args)
    misses = []
    for rate in (500.0, 1000.0):
        log.info("real-time loop at %.0f Hz for %.0f s", rate, args.seconds)
        misses.append(_deadline_misses(args, rate))
    return {
        "benchmark": "site",
        "model": args.model,
        "world": args.world,
        "mapping": args.mapping,
        "compute": compute,
        "deadline": misses,
        "targets": {"median_us": 100.0, "miss_pct_500hz": 0.1, "miss_pct_1khz": 1.0},
        "met": {
            "median": compute["step"]["median_us"] <= 100.0,
            "misses_500hz": misses[0]["miss_pct"] <= 0.1,
            "misses_1khz": misses[1]["miss_pct"] <= 1.0,
        },
    }
