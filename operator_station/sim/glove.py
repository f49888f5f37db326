"""The glove as the synthetic source renders it: its geometry (hand frame, metres) and colours.

A flat glove (hand frame of :mod:`operator_station.pose`): palm 85 × 80 mm with the red palm
marker (radius 10 mm) at the origin; index finger and thumb whose tip markers (blue, radius
7 mm) sit at ``(0.095, ±a/2, 0)`` for aperture ``a`` (thumb at −y); the other three fingers
curled. All markers lie in the palm plane, so the hand frame of the markers is exactly the
rendered one. Occlusion of markers by the hand itself: a yellow finger patch 15 mm in front of
the hidden marker. The bare forearm comes out of the glove's cuff in one of the ColorChecker's
two skin colours (per seed): its hue lies next to the red palm marker's, the imposter a
colour-marker detector meets in practice.
"""

from __future__ import annotations

import numpy as np

from operator_station.cameras.truth import GloveState

TIP_X_M = 0.095
PALM_MARKER_RADIUS_M = 0.010
TIP_MARKER_RADIUS_M = 0.007
APERTURE_OPEN_M = 0.085
APERTURE_CLOSED_M = 0.020
OCCLUDER_OFFSET_M = 0.015
OCCLUDER_SCALE = 1.8
MARKER_RADII_M = (PALM_MARKER_RADIUS_M, TIP_MARKER_RADIUS_M, TIP_MARKER_RADIUS_M)

# BGR colours (albedo) of the glove and markers.
YELLOW = np.array([40.0, 200.0, 235.0])
RED = np.array([40.0, 40.0, 205.0])
BLUE = np.array([200.0, 90.0, 25.0])
#: skin of the forearm, one per seed: the ColorChecker's "dark skin" and "light skin" patches
#: (McCamy, Marcus & Davidson 1976; sRGB values of BabelColor), BGR. Its hue lies next to the red
#: marker's: an imposter for the palm threshold under warm light and noise.
SKIN = (np.array([68.0, 82.0, 115.0]), np.array([130.0, 150.0, 194.0]))


def hand_markers(aperture_m: float) -> np.ndarray:
    """Marker centres in the hand frame (rows palm, thumb, index)."""
    return np.array([[0.0, 0.0, 0.0], [TIP_X_M, -aperture_m / 2, 0.0], [TIP_X_M, aperture_m / 2, 0.0]])


def glove_markers(state: GloveState) -> np.ndarray:
    """True 3D marker centres (console frame) of a glove state."""
    return np.asarray(state.palm_position_m) + hand_markers(state.aperture_m) @ np.asarray(state.orientation).T


def disc(center, radius, n=20) -> np.ndarray:
    """Outline of a disc of ``radius`` about ``center`` (2D, ``n`` vertices)."""
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)])


def _finger(base, tip, width, beyond=0.008, n=9) -> np.ndarray:
    """Outline of a finger from ``base`` to a rounded end ``beyond`` past ``tip`` (2D)."""
    base, tip = np.asarray(base, float), np.asarray(tip, float)
    d = (tip - base) / np.linalg.norm(tip - base)
    nrm = np.array([-d[1], d[0]])
    c = tip + (beyond - width / 2) * d
    ang = np.linspace(0.0, np.pi, n)
    cap = c + (width / 2) * (np.cos(ang)[:, None] * nrm + np.sin(ang)[:, None] * d)
    return np.vstack([base + (width / 2) * nrm, cap, base - (width / 2) * nrm])


_PALM_OUTLINE = np.array([[-0.045, -0.028], [-0.033, -0.040], [0.028, -0.040], [0.040, -0.028],
                          [0.040, 0.028], [0.028, 0.040], [-0.033, 0.040], [-0.045, 0.028]])
_CURLED = [_finger((0.030, yb), (xe, yb), 0.016) for yb, xe in ((0.003, 0.052), (-0.015, 0.050),
                                                                  (-0.031, 0.045))]


FOREARM_OUTLINE = np.array([[-0.040, -0.029], [-0.260, -0.034], [-0.260, 0.034], [-0.040, 0.029]])
"""The bare forearm out of the glove's cuff (hand frame; wrist breadth ≈ 58 mm, Pheasant 1996),
its surface ``FOREARM_LIFT_M`` behind the palm's."""
FOREARM_LIFT_M = -0.005


def glove_outline(aperture_m: float) -> list[np.ndarray]:
    """2D polygons (hand-frame x, y) of the yellow glove: palm, curled fingers, index, thumb."""
    half = aperture_m / 2
    return [_PALM_OUTLINE, *_CURLED,
            _finger((0.030, 0.022), (TIP_X_M, half), 0.018),
            _finger((-0.010, -0.034), (TIP_X_M, -half), 0.020)]


NEUTRAL_ORIENTATION = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""Fingers up (hand x = −y of the camera), marked face towards the camera (hand z = −z)."""
