"""The hand samples that the benchmarks send: one stamped now, and a palm on a 5 cm circle."""

from __future__ import annotations

import math
import time

from shared.messages import HandSample

CIRCLE_CENTRE_M = (0.0, 0.0, 0.8)
CIRCLE_RADIUS_M, CIRCLE_PERIOD_S = 0.05, 4.0


def hand_now(seq: int) -> HandSample:
    """A tracked sample captured now (``time.time()``), the palm ``seq`` µm along x from a fixed pose."""
    now = time.time()
    return HandSample(
        seq=seq, t=now, t_capture=now, frame=seq, tracking=True,
        position_m=(0.1 + 1e-6 * seq, -0.05, 1.1), orientation_wxyz=(0.9238795, 0.0, 0.3826834, 0.0),
        grip_closed=False, aperture_m=0.081,
        markers_m=((0.1, -0.05, 1.1), (0.15, -0.02, 1.08), (0.13, -0.11, 1.09)),
    )


def on_circle_m(t_s: float) -> tuple[float, float, float]:
    """Palm position (console frame, m) at ``t_s`` on the circle of ``CIRCLE_RADIUS_M`` around
    ``CIRCLE_CENTRE_M`` in a horizontal plane, once round per ``CIRCLE_PERIOD_S``."""
    phase = 2.0 * math.pi * t_s / CIRCLE_PERIOD_S
    x, y, z = CIRCLE_CENTRE_M
    return (x + CIRCLE_RADIUS_M * math.cos(phase), y + CIRCLE_RADIUS_M * math.sin(phase), z)


def hand_on_circle(seq: int, t: float) -> HandSample:
    """A tracked sample captured at ``t`` (s) with the palm (and every marker) at :func:`on_circle_m`."""
    palm = on_circle_m(t)
    return HandSample(seq=seq, t=t, t_capture=t, frame=seq, tracking=True, position_m=palm,
                      orientation_wxyz=(1.0, 0.0, 0.0, 0.0), grip_closed=False, aperture_m=0.08,
                      markers_m=(palm, palm, palm))
