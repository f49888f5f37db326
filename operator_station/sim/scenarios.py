"""The synthetic operator motions (seeded, functions of time): ``wave`` — free motion over the
workspace at 0.8–1.5 m with rotations and pinches; ``occlusion`` — gentler motion while one or
two markers are hidden for 0.2–1.0 s at a time."""

from __future__ import annotations

from typing import Callable

import numpy as np

from operator_station.cameras.truth import GloveState
from operator_station.pose import MARKER_NAMES
from operator_station.sim.glove import APERTURE_CLOSED_M, APERTURE_OPEN_M, NEUTRAL_ORIENTATION
from shared.geometry import matrix_from_rotation_vector


def _min_jerk(s: np.ndarray | float) -> np.ndarray | float:
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


class _Sines:
    """Sum of sinusoids per axis: bounded by ``amplitude`` and smooth (seeded)."""

    def __init__(self, rng: np.random.Generator, amplitude, f_lo: float, f_hi: float, n: int = 3) -> None:
        amplitude = np.asarray(amplitude, dtype=float)
        w = rng.uniform(0.3, 1.0, (amplitude.size, n))
        self.amp = w / w.sum(axis=1, keepdims=True) * amplitude[:, None]
        self.freq = rng.uniform(f_lo, f_hi, (amplitude.size, n))
        self.phase = rng.uniform(0, 2 * np.pi, (amplitude.size, n))

    def __call__(self, t: float) -> np.ndarray:
        return (self.amp * np.sin(2 * np.pi * self.freq * t + self.phase)).sum(axis=1)


class Scenario:
    """A seeded operator motion: ``state(t_s)`` and ``occluded(t_s)`` for t ≥ 0.

    Position: centre + sums of sinusoids; orientation: neutral · exp(rotation vector in the
    hand frame, sums of sinusoids); aperture: open with a slow wobble, minimum-jerk pinches.
    """

    duration_s = 30.0
    horizon_s = 3600.0

    def __init__(self, seed: int, *, center_m, amplitude_m, f_hi_hz: float, angles_deg,
                 pinch_every_s: tuple[float, float], occlusions: bool) -> None:
        rng = np.random.default_rng(seed)
        self.center = np.asarray(center_m, dtype=float)
        self.position = _Sines(rng, amplitude_m, 0.03, f_hi_hz)
        self.rotation = _Sines(rng, np.radians(angles_deg), 0.03, f_hi_hz * 0.8)
        self.wobble = _Sines(rng, [0.006], 0.1, 0.4, n=2)
        starts, t = [], rng.uniform(1.0, 3.0)
        while t < self.horizon_s:
            close_s, hold_s, open_s = rng.uniform(0.2, 0.35), rng.uniform(0.6, 2.0), rng.uniform(0.2, 0.35)
            starts.append((t, close_s, hold_s, open_s))
            t += close_s + hold_s + open_s + rng.uniform(*pinch_every_s)
        self.pinches = np.array(starts)
        events, t = [], rng.uniform(0.8, 1.5)
        while occlusions and t < self.horizon_s:
            hidden = rng.choice(3, size=1 if rng.random() < 0.7 else 2, replace=False)
            length = rng.uniform(0.2, 1.0)
            events.append((t, t + length, sum(1 << int(h) for h in hidden)))
            t += length + rng.uniform(0.8, 1.8)
        self.occlusions = np.array(events).reshape(-1, 3)

    def aperture(self, t: float) -> float:
        a = APERTURE_OPEN_M + float(self.wobble(t)[0])
        k = int(np.searchsorted(self.pinches[:, 0], t, side="right")) - 1
        if k >= 0:
            t0, c, h, o = self.pinches[k]
            closing = _min_jerk((t - t0) / c) - _min_jerk((t - t0 - c - h) / o)
            a += (APERTURE_CLOSED_M - a) * closing
        return a

    def state(self, t: float) -> GloveState:
        R = NEUTRAL_ORIENTATION @ matrix_from_rotation_vector(self.rotation(t))
        return GloveState(self.center + self.position(t), R, self.aperture(t))

    def occluded(self, t: float) -> frozenset[str]:
        k = int(np.searchsorted(self.occlusions[:, 0], t, side="right")) - 1 if len(self.occlusions) else -1
        if k < 0 or t >= self.occlusions[k, 1]:
            return frozenset()
        bits = int(self.occlusions[k, 2])
        return frozenset(name for i, name in enumerate(MARKER_NAMES) if bits >> i & 1)

    def occlusion_events(self, until_s: float) -> list[tuple[float, float, frozenset[str]]]:
        """(start_s, end_s, hidden marker names) of the occlusions starting before ``until_s``."""
        return [(s, e, frozenset(n for i, n in enumerate(MARKER_NAMES) if int(b) >> i & 1))
                for s, e, b in self.occlusions if s < until_s]


def wave(seed: int) -> Scenario:
    """Free motion over the workspace (z 0.83–1.47 m, ±0.22 m across, ±0.13 m up-down,
    rotations up to ±40°/±30°/±35° about hand x/y/z) with a pinch every 2–4 s."""
    return Scenario(seed, center_m=(0.0, 0.02, 1.15), amplitude_m=(0.22, 0.13, 0.32), f_hi_hz=0.22,
                    angles_deg=(40, 30, 35), pinch_every_s=(2.0, 4.0), occlusions=False)


def occlusion(seed: int) -> Scenario:
    """Gentler motion (z 0.9–1.4 m) while one (70 %) or two markers are hidden for
    0.2–1.0 s, every 0.8–1.8 s; a pinch every 4–7 s."""
    return Scenario(seed, center_m=(0.0, 0.02, 1.15), amplitude_m=(0.15, 0.09, 0.22), f_hi_hz=0.15,
                    angles_deg=(25, 20, 25), pinch_every_s=(4.0, 7.0), occlusions=True)


SCENARIOS: dict[str, Callable[[int], Scenario]] = {"wave": wave, "occlusion": occlusion}
