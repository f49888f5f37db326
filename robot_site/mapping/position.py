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

The controller integrates twists into its desired (virtual) pose; so that the target stays an
absolute pose, each sample first puts the virtual pose back on the previous sample's target and
then gives the twist from it to the new target over the sample's interval,
``v = (p_k − p_{k−1}) / Δt`` and ``ω = log(R_k R_{k−1}ᵀ) / Δt``, the hand's own velocity (the IK's
feed-forward): when the virtual pose was held back (anti-wind-up, the table's floor), the next
sample still asks for the whole of the hand's displacement, and the arm is never pushed faster
than the hand moved.
"""

from __future__ import annotations

import numpy as np

from robot_site.mapping.amt import EETwist
from robot_site.config import AMTConfig
from shared.geometry import matrix_from_quat, matrix_from_rotation_vector, rotation_vector
from shared.messages import HandSample


class PositionMapping:
    """``update(sample, distance_m, virtual_pose) -> EETwist``; ``reset()`` re-references."""

    def __init__(self, config: AMTConfig | None = None):
        self.config = config or AMTConfig()
        self.R_bc = np.asarray(self.config.console_to_base, float)
        #: hand position and rotation of the reference sample, and the virtual pose then
        self._hand_ref: tuple[np.ndarray, np.ndarray] | None = None
        self._pose_ref = np.eye(4)
        self._target = np.eye(4)  # the last sample's target
        self._t_last: float | None = None

    def reset(self) -> None:
        """Forget the reference: the next sample becomes it (zero twist)."""
        self._hand_ref, self._t_last = None, None

    def target(self, sample: HandSample) -> np.ndarray:
        """The TCP target pose (4×4, base frame) for ``sample``; needs a reference."""
        p_ref, R_ref = self._hand_ref
        T = self._pose_ref.copy()
        T[:3, 3] += self.R_bc @ (np.asarray(sample.position_m, float) - p_ref)
        turn = rotation_vector(self.R_bc @ matrix_from_quat(sample.orientation_wxyz) @ R_ref.T @ self.R_bc.T)
        if self.config.rotation_axes == "vertical":
            turn = np.array([0.0, 0.0, turn[2]])
        T[:3, :3] = matrix_from_rotation_vector(turn) @ self._pose_ref[:3, :3]
        return T

    def update(self, sample: HandSample, distance_m: float | None, virtual_pose: np.ndarray) -> EETwist:
        """The twist from the previous target to this sample's over its interval; ``virtual_pose``
        (the controller's, 4×4) is set to the previous target in place (module docstring)."""
        t = sample.t_capture
        dt = None if self._t_last is None else t - self._t_last
        if dt is not None and dt <= 0.0:  # duplicate or out of order: keep the reference
            return EETwist(np.zeros(3), np.zeros(3), 0.0, 1.0, 1.0)
        self._t_last = t
        if dt is None or dt > self.config.max_sample_gap_s:
            self._hand_ref = (np.asarray(sample.position_m, float).copy(), matrix_from_quat(sample.orientation_wxyz))
            self._pose_ref = np.array(virtual_pose, float)
            self._target = self._pose_ref.copy()
            return EETwist(np.zeros(3), np.zeros(3), 0.0, 1.0, 1.0)
        T = self.target(sample)
        virtual_pose[:] = self._target
        v = (T[:3, 3] - self._target[:3, 3]) / dt
        w = rotation_vector(T[:3, :3] @ self._target[:3, :3].T) / dt
        self._target = T
        return EETwist(v, w, dt, 1.0, 1.0)
