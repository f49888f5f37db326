"""Position mapping, the paper's baseline (§6: the method that "controls the position and
orientation of robot manipulators directly").

The TCP target pose is the reference pose plus the hand's displacement since its reference
sample, rotated into the robot base frame, 1:1:

    p_target = p_ref + R_bc (p_hand − p_hand,ref)
    R_target = R_bc (R_hand R_hand,refᵀ) R_bcᵀ · R_ref

re-referenced (``reset``) whenever tracking (re)starts, as the velocity mappings are, and after a
gap between samples longer than ``max_sample_gap_s``. No dead band, no velocity window, no
saturation: the site's IK, Ruckig and limits are the same as for the other mappings. With
``rotation_axes = "vertical"`` only the rotation about base z (the tool's yaw) is followed.

Each sample's target is the pose ``HandOffset`` from the virtual pose at the reference sample,
which the virtual pose's owner holds (:class:`robot_site.mapping.virtual_pose.VirtualPose`). So
that the target stays an absolute pose, the owner first puts the virtual pose back on the
previous sample's target and then integrates the twist from it to the new target over the
sample's interval, ``v = (p_k − p_{k−1}) / Δt`` and ``ω = log(R_k R_{k−1}ᵀ) / Δt``, the hand's own
velocity (the IK's feed-forward): when the virtual pose was held back (anti-wind-up, the table's
floor), the next sample still asks for the whole of the hand's displacement, and the arm is
never pushed faster than the hand moved.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robot_site.config import AMTConfig
from shared.geometry import matrix_from_quat, matrix_from_rotation_vector, rotation_vector
from shared.messages import HandSample


@dataclass(slots=True)
class HandOffset:
    """A TCP pose relative to the reference pose: ``translation_m`` added to its position,
    ``rotation`` (3×3) turning its orientation, both in the base frame."""

    translation_m: np.ndarray
    rotation: np.ndarray

    def applied_to(self, reference: np.ndarray) -> np.ndarray:
        """The pose (4×4, base frame) this offset makes of ``reference``."""
        T = reference.copy()
        T[:3, 3] += self.translation_m
        T[:3, :3] = self.rotation @ reference[:3, :3]
        return T


#: the reference sample's own offset
NO_OFFSET = HandOffset(np.zeros(3), np.eye(3))


@dataclass(slots=True)
class PoseTarget:
    """What one sample asks of the position mapping: the TCP at ``target``, reached from
    ``start`` (the previous sample's target) over ``duration_s``; ``start`` None: this sample is
    the reference, and the virtual pose now the reference pose."""

    start: HandOffset | None
    target: HandOffset
    duration_s: float


class PositionMapping:
    """``update(sample, distance_m) -> PoseTarget | None``; ``reset()`` re-references."""

    def __init__(self, config: AMTConfig | None = None):
        self.config = config or AMTConfig()
        self.R_bc = np.asarray(self.config.console_to_base, float)
        #: hand position and rotation of the reference sample
        self._hand_ref: tuple[np.ndarray, np.ndarray] | None = None
        self._previous = NO_OFFSET  # the last sample's target
        self._t_last: float | None = None

    def reset(self) -> None:
        """Forget the reference: the next sample becomes it (zero twist)."""
        self._hand_ref, self._t_last = None, None

    def offset(self, sample: HandSample) -> HandOffset:
        """The TCP target for ``sample``, relative to the reference pose; needs a reference."""
        p_ref, R_ref = self._hand_ref
        turn = rotation_vector(self.R_bc @ matrix_from_quat(sample.orientation_wxyz) @ R_ref.T @ self.R_bc.T)
        if self.config.rotation_axes == "vertical":
            turn = np.array([0.0, 0.0, turn[2]])
        return HandOffset(self.R_bc @ (np.asarray(sample.position_m, float) - p_ref), matrix_from_rotation_vector(turn))

    def update(self, sample: HandSample, distance_m: float | None) -> PoseTarget | None:
        """This sample's target (module docstring); None for a duplicate or out-of-order sample
        (the reference is kept). ``distance_m`` is not used: the baseline has no scale."""
        t = sample.t_capture
        dt = None if self._t_last is None else t - self._t_last
        if dt is not None and dt <= 0.0:
            return None
        self._t_last = t
        if dt is None or dt > self.config.max_sample_gap_s:
            self._hand_ref = (np.asarray(sample.position_m, float).copy(), matrix_from_quat(sample.orientation_wxyz))
            self._previous = NO_OFFSET
            return PoseTarget(None, NO_OFFSET, 0.0)
        start, self._previous = self._previous, self.offset(sample)
        return PoseTarget(start, self._previous, dt)
