"""``hmi-bench site --driver franka``: the site on the Franka driver against franky-sim, and the
kinematic sim driver on the same FR3 model in the same run.

For each driver, the site's real-time loop (:class:`~robot_site.control.runtime.FixedRateLoop`, 500 Hz,
``--seconds``) runs :meth:`SiteController.step` and the CLI's 50 Hz telemetry (``RobotState``
built and encoded) while a synthetic hand repeats: ``REST_S`` still (tracking), then ``MOVE_S``
moving at ``HAND_SPEED_M_S`` along the console's x, forth and back in turn. Quoted:

* the cycle's compute time (median, p99) and the deadline misses (cycles ending after the next
  release), as ``hmi-bench site`` quotes them;
* the hand-to-arm latency of each move: from the capture time of the first moved hand sample to
  the first cycle whose *measured* TCP (FK of the joints the driver reads: libfranka's state for
  the FR3, the command itself for the kinematic driver) is ``MOTION_MM`` from where it rested;
* for the FR3, franky-sim's real-time factor over the run (its clock in the arm's state against
  the wall clock) and the longest the arm's state went without a refresh.

The simulated FR3 runs at the simulator's pace (0.2-0.8x real time on a shared 2-core host), so
its latency includes the simulator being slow; the real-time factor is quoted beside it.
"""

from __future__ import annotations

import logging
import threading
import time
from contextlib import contextmanager
from typing import Iterator

import numpy as np

from experiment.bench.stats import percentile, stats_us

log = logging.getLogger("hmi.bench.site")

RATE_HZ = 500.0
REST_S, MOVE_S = 2.0, 1.0
HAND_SPEED_M_S = 0.1
MOTION_MM = 0.5
SAMPLE_HZ = 30.0


def _hand(seq: int, t: float, x_m: float):
    from shared.messages import HandSample

    palm = (x_m, 0.0, 0.8)
    return HandSample(seq=seq, t=t, t_capture=t, frame=seq, tracking=True, position_m=palm,
                      orientation_wxyz=(1.0, 0.0, 0.0, 0.0), grip_closed=False, aperture_m=0.08,
                      markers_m=(palm, palm, palm))


def _latency_ms(seconds: list[float]) -> dict:
    ms = [1e3 * s for s in seconds]
    return {"median_ms": percentile(ms, 50, 1), "p99_ms": percentile(ms, 99, 1),
            "max_ms": percentile(ms, 100, 1), "n": len(ms)}


def _drive(controller, driver, seconds: float) -> dict:
    """The real-time loop on ``controller`` stepping ``driver`` with the resting/moving hand
    (module docstring)."""
    from robot_site.control.runtime import FixedRateLoop

    model = controller.model
    loop = FixedRateLoop(RATE_HZ)
    telemetry_every = round(RATE_HZ / 50.0)
    period = REST_S + MOVE_S
    s = {"seq": 0, "next": time.time(), "start": time.time(), "onset": None, "rest_tcp": None}
    compute, latencies = [], []

    def body() -> None:
        begin = time.perf_counter()
        now = time.time()
        phase = (now - s["start"]) % period
        sample = None
        if now >= s["next"]:
            s["next"] += 1.0 / SAMPLE_HZ
            s["seq"] += 1
            forth = int((now - s["start"]) // period) % 2 == 0  # forth along x, then back
            moved = max(0.0, phase - REST_S) * HAND_SPEED_M_S
            sample = _hand(s["seq"], now, moved if forth else MOVE_S * HAND_SPEED_M_S - moved)
            if moved > 0.0 and s["onset"] is None and s["rest_tcp"] is not None:
                s["onset"] = now
        controller.step(now, sample)
        q, _ = driver.read_joints()
        tcp = model.fk(q)[:3, 3]
        if phase < REST_S:
            s["rest_tcp"], s["onset"] = tcp.copy(), None
        elif s["onset"] is not None and np.linalg.norm(tcp - s["rest_tcp"]) * 1e3 >= MOTION_MM:
            latencies.append(now - s["onset"])
            s["onset"], s["rest_tcp"] = None, None
        if loop.cycles % telemetry_every == 0:
            controller.state_message(s["seq"], now).encode()
        compute.append(time.perf_counter() - begin)

    loop.run(body, threading.Event(), seconds)
    return {
        "cycles": loop.cycles,
        "misses": loop.overruns,
        "miss_pct": round(100.0 * loop.overruns / max(loop.cycles, 1), 4),
        "cycle_compute": stats_us(compute, "max_us", "n"),
        "hand_to_arm_latency": _latency_ms(latencies),
        "mode_at_end": controller.mode,
        "fault": driver.fault(),
        "driver_commands": driver.commands,
        "driver_violations": driver.violations,
    }


@contextmanager
def simulated_fr3(model, who: str) -> Iterator:
    """The Franka driver at ``RATE_HZ`` on a franky-sim of its own; on exit the driver is closed and
    the simulator stopped. ``SystemExit("<who>: why")`` when the arm cannot be driven."""
    from experiment.franka_sim import FrankySim
    from robot_site.drivers.franka_config import FrankaConfig
    from robot_site.drivers.base import ArmUnavailable
    from robot_site.drivers.franka import FrankaDriver

    with FrankySim() as sim:
        try:
            driver = FrankaDriver(model, sim.host, FrankaConfig(realtime="ignore"), RATE_HZ)
        except ArmUnavailable as exc:
            raise SystemExit(f"{who}: {exc}") from None
        try:
            yield driver
        finally:
            driver.close()


def run(args) -> dict:
    """The FR3 on franky-sim, then the kinematic sim driver, on the ``fr3`` model (module docstring)."""
    from robot_site.config import SiteConfig
    from robot_site.control.controller import SiteController
    from robot_site.drivers.sim import SimDriver
    from robot_site.kinematics.loader import load_robot

    config = SiteConfig()
    config.robot.model, config.amt.mapping = "fr3", args.mapping
    model = load_robot("fr3")
    with simulated_fr3(model, "hmi-bench site --driver franka") as driver:
        log.info("site on the FR3 (franky-sim at %s) for %.0f s", driver.host, args.seconds)
        t_robot, t_wall = driver.robot_time_s(), time.perf_counter()
        franka = _drive(SiteController(config, model, driver), driver, args.seconds)
        franka["simulator_real_time_factor"] = round(
            (driver.robot_time_s() - t_robot) / (time.perf_counter() - t_wall), 3)
        franka["max_state_age_ms"] = round(driver.max_state_age_s * 1e3, 1)
    log.info("site on the kinematic sim driver (fr3 model) for %.0f s", args.seconds)
    sim_driver = SimDriver(model, None, RATE_HZ)
    kinematic = _drive(SiteController(config, model, sim_driver), sim_driver, args.seconds)

    def ratio(key: str, stat: str) -> float | None:
        a, b = franka[key][stat], kinematic[key][stat]
        return None if a is None or not b else round(a / b, 2)

    return {
        "benchmark": "site",
        "driver": "franka",
        "model": "fr3",
        "mapping": args.mapping,
        "rate_hz": RATE_HZ,
        "seconds": args.seconds,
        "franka": franka,
        "kinematic": kinematic,
        "ratio_franka_to_kinematic": {
            "cycle_compute_median": ratio("cycle_compute", "median_us"),
            "hand_to_arm_latency_median": ratio("hand_to_arm_latency", "median_ms"),
        },
    }
