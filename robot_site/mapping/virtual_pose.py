"""The desired TCP pose, the paper's *virtual position* (§5.1), and its one owner: :class:`VirtualPose`.

Nothing else writes it. A mapping says what a hand sample asks for, and the owner takes it:

* a velocity mapping (:mod:`robot_site.mapping.amt`) gives a twist for the sample's interval
  ``Δt``; it is integrated over the next ``Δt`` (so each sample moves the pose by exactly
  ``K · v · Δt`` and nothing is integrated past it when samples stop): ``p_v += v h``,
  ``R_v ← exp(ω h) R_v``. A new sample first applies what is left of the previous one;
* the position mapping (:mod:`robot_site.mapping.position`) gives a target relative to the pose
  at its reference sample, which the owner keeps: the pose is put back on the previous sample's
  target and the twist from it to the new one is integrated as above.

Once per cycle (:meth:`VirtualPose.step`, with the new sample's motion if one came) what the arm
has not followed yet is kept: the pose may lead the commanded TCP by what the arm closes in
``catch_up_s`` at its limits (:mod:`robot_site.mapping.lead`; a longer lead means the arm is held
back, at a limit or the edge of its reach, and the excess is dropped: no wind-up), and its
position stays inside the workspace box (:func:`robot_site.safety.motion_safety.workspace_box`). It restarts at the arm's pose when
tracking stops or resumes (:meth:`VirtualPose.restart`), and drops its lead when the velocity
damper held the arm back (:meth:`VirtualPose.drop_lead`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from robot_site.mapping.amt import EETwist
from robot_site.mapping.lead import LeadBound
from robot_site.mapping.position import PoseTarget
from shared.geometry import rotation_vector


@dataclass(slots=True)
class VirtualStep:
    """One cycle of the virtual pose: the ``pose`` now (4×4, read-only), the feed-forward twist
    ``twist_ff`` (6: m/s then rad/s, base frame) and whether the box clipped the position."""

    pose: np.ndarray
    twist_ff: np.ndarray
    clamped: bool


class VirtualPose:
    """The desired TCP pose (4×4, base frame) starting at ``pose``; ``lead`` bounds how far it
    leads the arm, ``box_m`` = (low, high) corners (m) its position is kept in; one cycle is
    ``dt_s``. ``pose`` is a read-only view (module docstring)."""

    def __init__(self, pose: np.ndarray, lead: LeadBound, box_m: tuple[np.ndarray, np.ndarray], dt_s: float):
        self._pose = np.array(pose, float)
        self._view = self._pose.view()
        self._view.flags.writeable = False
        self.lead, self.dt_s = lead, dt_s
        self.box_low, self.box_high = box_m
        self._reference = self._pose.copy()  # the pose at the position mapping's reference sample
        self._twist: EETwist | None = None
        self._twist_left_s = 0.0
        self._zero6 = np.zeros(6)

    @property
    def pose(self) -> np.ndarray:
        return self._view

    def restart(self, arm_pose: np.ndarray) -> None:
        """Start again at the arm's (commanded) pose, with no motion in progress."""
        self._pose[:] = arm_pose
        self._twist, self._twist_left_s = None, 0.0

    def drop_lead(self, arm_pose: np.ndarray) -> None:
        """Put the pose back on the arm's: what the arm was held back from is dropped, the
        sample's motion goes on."""
        self._pose[:] = arm_pose

    def _follow(self, motion: EETwist | PoseTarget | None) -> None:
        """Take a new sample's motion (None: the sample asks for none)."""
        if self._twist is not None and self._twist_left_s > 0.0:
            self._advance(self._twist, self._twist_left_s)
        if isinstance(motion, PoseTarget):
            motion = self._toward(motion)
        self._twist = motion
        self._twist_left_s = 0.0 if motion is None else motion.duration_s

    def _toward(self, target: PoseTarget) -> EETwist | None:
        """The twist from the previous target to this one (module docstring)."""
        if target.start is None:  # the reference sample: the pose now is the reference
            self._reference = self._pose.copy()
            return None
        start, end = target.start.applied_to(self._reference), target.target.applied_to(self._reference)
        self._pose[:] = start
        dt = target.duration_s
        v = (end[:3, 3] - start[:3, 3]) / dt
        w = rotation_vector(end[:3, :3] @ start[:3, :3].T) / dt
        return EETwist(v, w, dt, 1.0, 1.0)

    def _advance(self, twist: EETwist, h: float) -> None:
        self._pose[:3, 3] += twist.linear_m_s * h
        self._pose[:3, :3] = pin.exp3(twist.angular_rad_s * h) @ self._pose[:3, :3]

    def step(self, arm_pose: np.ndarray, sample: bool = False,
             motion: EETwist | PoseTarget | None = None) -> VirtualStep:
        """One cycle: take the ``motion`` of a new ``sample`` (if one came; None: it asks for
        none), move along the current twist, then bound the lead over ``arm_pose`` and clip the
        position to the box."""
        if sample:
            self._follow(motion)
        twist_ff = self._zero6
        if self._twist is not None and self._twist_left_s > 0.0:
            h = min(self.dt_s, self._twist_left_s)
            self._advance(self._twist, h)
            self._twist_left_s -= h
            twist_ff = np.concatenate((self._twist.linear_m_s, self._twist.angular_rad_s)) * (h / self.dt_s)
        v, bound = self._pose, self.lead
        lead = v[:3, 3] - arm_pose[:3, 3]
        dist = float(np.linalg.norm(lead))
        if dist > bound.linear_m:
            v[:3, 3] = arm_pose[:3, 3] + lead * (bound.linear_m / dist)
        clipped = np.minimum(np.maximum(v[:3, 3], self.box_low), self.box_high)  # np.clip, without its wrapper
        clamped = bool(np.any(clipped != v[:3, 3]))
        v[:3, 3] = clipped
        rot = pin.log3(v[:3, :3] @ arm_pose[:3, :3].T)
        angle = float(np.linalg.norm(rot))
        if angle > bound.angular_rad:
            v[:3, :3] = pin.exp3(rot * (bound.angular_rad / angle)) @ arm_pose[:3, :3]
        return VirtualStep(self._view, twist_ff, clamped)
