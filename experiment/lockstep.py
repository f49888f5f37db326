"""The lock-step runner: one process, a simulated clock, deterministic, faster than real time.

The same code as the distributed run, called directly instead of over Zenoh:

    simulated operator → GloveRenderer → StationPipeline → HandSample ─┐  (30 Hz camera)
          ▲                                                          ▼
       SceneState (50 Hz) ◄── world ◄── sim driver ◄── SiteController.step (500 Hz)

The hand sample of a frame reaches the site one control cycle after its capture (the station's
processing and a loopback hop take about that long in the distributed run). Everything is seeded:
the same seed gives the same trial.
"""

from __future__ import annotations

import logging

from experiment import trial
from operator_station.config import StationConfig
from operator_station.pipeline import StationPipeline, to_message
from operator_station.sim.operator import SimulatedOperator
from operator_station.sim.renderer import GloveRenderer
from operator_station.sim.source import FPS
from robot_site.config import SiteConfig
from robot_site.control.controller import SiteController
from robot_site.site import open_site
from shared import config as shared_config

log = logging.getLogger("hmi.lockstep")

SCENE_RATE_HZ = 50.0


def site_config(mapping: str, seed: int, path=None, world: str = "kinematic",
                settings: dict | None = None) -> SiteConfig:
    """The site configuration of a trial: ``path`` (or defaults) with ``settings`` (dotted keys,
    e.g. the AMT study's candidate) and the experiment's overrides."""
    return shared_config.load(SiteConfig, path, {**(settings or {}), **trial.site_settings(mapping, seed, world)})


def run_trial(mapping: str, seed: int, max_time_s: float = trial.MAX_TRIAL_S,
              world: str = "kinematic", settings: dict | None = None) -> trial.TrialResult:
    """Run one trial on the simulated clock in the ``world`` kind of world and return its result;
    ``settings``: dotted site settings applied under the experiment's own."""
    cfg = site_config(mapping, seed, world=world, settings=settings)
    opened = open_site(cfg)
    site = SiteController(cfg, opened.model, opened.driver, opened.camera)
    world = opened.world
    station_cfg = StationConfig()
    renderer = GloveRenderer(station_cfg.camera.color, seed=seed)
    station = StationPipeline(station_cfg)
    operator = SimulatedOperator(seed=seed)
    trace = trial.Trace()

    dt = 1.0 / cfg.control.rate_hz
    frame_every = round(cfg.control.rate_hz / FPS)
    scene_every = round(cfg.control.rate_hz / SCENE_RATE_HZ)
    pending = None
    frame = 0
    cycle = 0
    t = 0.0
    scene = world.scene(0, 1.0)
    while t < max_time_s and not operator.done:
        t = cycle * dt
        if cycle % scene_every == 0:
            scene = world.scene(cycle // scene_every, 1.0 + t)
            operator.observe(t, scene)
            trace.add(t, scene, site.state_message(cycle // scene_every, 1.0 + t))
        sample, pending = pending, None
        if cycle % frame_every == 0:
            hand = operator.step(t)
            estimate = station.process(renderer.render(hand, 1.0 + t, frame))
            pending = to_message(estimate, seq=frame, t=1.0 + t)
            frame += 1
        site.step(1.0 + t, sample)
        cycle += 1
    final = world.scene(cycle, 1.0 + t)
    log.info("trial %s seed %d: %s after %.1f s", mapping, seed, "done" if operator.done else "timed out", t)
    return trial.result(mapping, seed, "lockstep", operator.done, t, final, operator.log, trace)
