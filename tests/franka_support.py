"""Helpers for the tests of the Franka driver against franky-sim (a separate process, as the
router is): the simulator, the driver on it, and the site's controller run in real time on it."""

from __future__ import annotations

import time

import numpy as np

from experiment.franka_sim import FrankySim
from robot_site.config import FrankaConfig, SiteConfig
from robot_site.control.controller import SiteController
from robot_site.drivers.franka import FrankaDriver
from robot_site.kinematics.loader import load_robot
from shared.messages import EStop
from tests.site_support import hand_sample

RATE_HZ = 500.0


def sim_config(**overrides) -> FrankaConfig:
    """The driver's settings for the simulator: no realtime kernel here."""
    return FrankaConfig(realtime="ignore", **overrides)


def circle(radius_m: float = 0.04, period_s: float = 4.0, centre=(0.0, 0.0, 0.8)):
    """The synthetic hand's circle in the console's x-y plane: ``path(t_s) -> position``."""
    c = np.asarray(centre, float)

    def path(t_s: float) -> np.ndarray:
        a = 2 * np.pi * t_s / period_s
        return c + radius_m * np.array([np.cos(a) - 1.0, np.sin(a), 0.0])

    return path


class RealTimeSite:
    """The site's controller on the FR3 driver, stepped at ``RATE_HZ`` on the wall clock, fed
    synthetic hand samples at 30 Hz. ``record`` keeps, per cycle: the mode, the site's command,
    the measured joints (libfranka's state), libfranka's own commanded joints and the hand's width."""

    def __init__(self, sim: FrankySim, mapping: str = "direct", **driver_settings):
        self.model = load_robot("fr3")
        self.config = SiteConfig()
        self.config.robot.model, self.config.amt.mapping = "fr3", mapping
        self.driver = FrankaDriver(self.model, sim.host, sim_config(**driver_settings), RATE_HZ)
        self.controller = SiteController(self.config, self.model, self.driver)
        self.seq = 0
        self.log: list[tuple] = []

    def run(self, duration_s: float, path=None, grip=lambda t: False, sample_hz: float = 30.0,
            station_alive: bool = True, until=None, estop: EStop | None = None, recover: EStop | None = None) -> None:
        """Step for ``duration_s`` (or until ``until(out)`` is true); ``path(t) -> position``
        (None: no samples) sampled at ``sample_hz``; ``estop`` and the recovery request ``recover``
        arrive with the first cycle."""
        period = 1.0 / RATE_HZ
        start = release = time.perf_counter()
        next_sample = start
        while (now := time.perf_counter()) - start < duration_s:
            if now < release:
                time.sleep(release - now)
            t_rel = time.perf_counter() - start
            sample = None
            if path is not None and time.perf_counter() >= next_sample:
                self.seq += 1
                sample = hand_sample(self.seq, time.time(), path(t_rel), grip_closed=grip(t_rel))
                next_sample += 1.0 / sample_hz
            out = self.controller.step(time.time(), sample, station_alive, estop, recover)
            estop = recover = None
            q, _ = self.driver.read_joints()
            self.log.append((time.perf_counter(), out.mode, out.commanded, out.q.copy(), q,
                             self.driver.commanded_joints(), self.driver.gripper_width_m))
            release += period
            if until is not None and until(out):
                return

    def tcp_error_mm(self, mode=None) -> np.ndarray:
        """Per cycle (of ``mode``, or all): distance (mm) from the measured TCP to the TCP of the
        site's command."""
        return np.array([1e3 * np.linalg.norm(self.model.fk(measured)[:3, 3] - self.model.fk(commanded)[:3, 3])
                         for _, m, _, commanded, measured, *_ in self.log if mode is None or m == mode])

    def sent(self) -> list[np.ndarray]:
        """Spy on the set-points the driver actually sends to libfranka (the call goes through)."""
        sent, send = [], self.driver._send_target

        def record(q):
            sent.append(np.array(q, float))
            send(q)

        self.driver._send_target = record
        return sent

    def close(self) -> None:
        self.driver.close()
