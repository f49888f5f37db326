"""Ground truth of a frame: the glove's state and where its markers truly are.

Synthetic sources (:mod:`operator_station.sim`) attach a :class:`GloveTruth` to each frame
(``Frame.truth``); the recorders keep it in ``truth.jsonl`` and the replaying sources attach it
again, so recordings of the synthetic glove can be scored like live runs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class GloveState:
    """What the operator does: palm position (m) and hand orientation in the console frame
    (``orientation`` rotates hand-frame vectors into it), thumb–index aperture (m)."""

    palm_position_m: np.ndarray
    orientation: np.ndarray
    aperture_m: float


@dataclass
class GloveTruth:
    """Ground truth of one rendered frame: the state, scenario time, the true 3D markers
    (rows palm, thumb, index), their true pixels, and per-marker visibility / occlusion."""

    state: GloveState
    t_s: float
    markers_m: np.ndarray
    pixels: np.ndarray
    visible: np.ndarray
    occluded: np.ndarray

