"""The site's control loop as ``hmi-bench site`` and ``hmi-bench transport --with-video`` run it:
a simulated site (:func:`simulated_site`) and the deadline misses of ``hmi-site``'s own
:class:`~robot_site.control.runtime.FixedRateLoop` stepping it (:func:`deadline_misses`)."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from experiment.bench.samples import hand_on_circle
from experiment.bench.stats import stats_us


@dataclass
class SimulatedSite:
    """What the benchmark's simulated site is: robot model, hand mapping (``amt``, ``direct``),
    simulated world (``kinematic``, ``mujoco``)."""

    model: str = "grb3016"
    mapping: str = "amt"
    world: str = "kinematic"
    #: collision checking and avoidance (``safety.collision``)
    collision: bool = True


def simulated_site(site: SimulatedSite, rate_hz: float):
    """``(Site, SiteController)``: the site :func:`robot_site.site.open_site` opens at ``rate_hz``
    (Hz) and its controller."""
    from robot_site.config import SiteConfig
    from robot_site.control.controller import SiteController
    from robot_site.site import open_site

    config = SiteConfig()
    config.robot.model = site.model
    config.amt.mapping = site.mapping
    config.driver.world.kind = site.world
    config.control.rate_hz = rate_hz
    config.safety.collision = site.collision
    opened = open_site(config)
    return opened, SiteController(config, opened.model, opened.driver, opened.camera)


def timed_steps(controller, cycles: int) -> np.ndarray:
    """Seconds of each of ``cycles`` :meth:`SiteController.step` calls in simulated time at the
    controller's rate, a hand on the 5 cm circle arriving at ≈ 30 Hz."""
    dt, t0 = controller.dt_s, 1.7e9
    every = max(1, round(1.0 / (30.0 * dt)))
    times = np.empty(cycles)
    seq = 0
    for k in range(cycles):
        now = t0 + k * dt
        sample = None
        if k % every == 0:
            seq += 1
            sample = hand_on_circle(seq, now)
        start = time.perf_counter()
        controller.step(now, sample)
        times[k] = time.perf_counter() - start
    return times


def deadline_misses(site: SimulatedSite, rate_hz: float, seconds: float, on_telemetry=None) -> dict:
    """The loop's misses over ``seconds`` (s) at ``rate_hz`` (Hz), running the control step with
    samples arriving at 30 Hz plus the CLI's 50 Hz telemetry (RobotState and SceneState built and
    encoded); ``on_telemetry(now, world)`` runs with the telemetry (as the CLI's hand-over of a
    camera snapshot does). A miss is a cycle that ends after the next cycle's release."""
    from robot_site.control.runtime import FixedRateLoop

    opened, controller = simulated_site(site, rate_hz)
    world = opened.world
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
            sample = hand_on_circle(state["seq"], now)
        controller.step(now, sample)
        if loop.cycles % telemetry_every == 0:
            controller.state_message(state["seq"], now).encode()
            world.scene(state["seq"], now).encode()
            if on_telemetry is not None:
                on_telemetry(now, world)
        compute.append(time.perf_counter() - start)

    loop.run(body, threading.Event(), seconds)
    return {
        "rate_hz": rate_hz,
        "seconds": seconds,
        "cycles": loop.cycles,
        "expected_cycles": int(round(seconds * rate_hz)),
        "misses": loop.overruns,
        "miss_pct": round(100.0 * loop.overruns / max(loop.cycles, 1), 4),
        "skipped_cycles": loop.skipped,
        "cycle_compute": stats_us(compute, "max_us", "n"),
        "mode_at_end": controller.mode,
    }
