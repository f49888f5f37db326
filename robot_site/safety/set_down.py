"""Setting a held object down: the one contact with the cell the safety stage allows, and how fast.

A pick-and-place ends with the held object standing on the table, so the collision model leaves
the held object–table pair out (:mod:`robot_site.safety.collision`); MoveIt does the same by
letting an attached object touch its support surface (its ``touch_links``). That pair gets this
rule instead, so that the object may touch the table but not be slammed onto it: with ``h`` the
height (m) of a corner of the held box above the table top, its rate ``ḣ = j q̇`` (the row
``j`` from the TCP Jacobian: ``ḣ = v_z + ω_x r_y − ω_y r_x`` for the corner at ``r`` from the TCP,
base frame), the velocity damper (:mod:`robot_site.safety.motion_safety`) bounds the descent
of every corner within ``slowdown_margin_m`` of the table by

    −ḣ ≤ v(h) = v_s + k_p h                          (h ≥ 0)
    −ḣ ≤ v(h) = v_s · max(1 + h / SET_DOWN_PRESS_M, 0)   (h < 0)

``v_s = set_down_speed_m_s`` (:class:`~robot_site.config.SafetyConfig`) is the fastest a held
object meets the table; ``k_p`` the IK's gain (``ik.gain_1_s``), so above the table the descent
slows toward ``v_s`` with the IK's own time constant, as every other pair approaches its stop
margin, and only the last ``(v − v_s)/k_p`` of it is slowed (a 0.1 m/s descent: the last 16 mm).
After contact the bound falls to zero :data:`SET_DOWN_PRESS_M` further down, so that the object
does touch and the arm then stops; nothing forces it up again (``v ≥ 0``): lifting is always
free. The tool (the fingers) keeps its own stop margin over the table, and every other pair its
own, whatever is held.

**Where the held object is.** ``held_box_m`` is centred on the TCP, but a gripper closes on an
object wherever its fingers are: at the height the operator stopped at, a few millimetres above
or below the object's middle. So the box is *attached* when the gripper closes
(:meth:`SetDown.attach`, as MoveIt attaches an object at its pose when it is grasped): if the TCP is
then within the box's own height above the table (a box centred on it would reach the table, or
through it), the object it closes on stands on the table, and the box is attached with its lowest
corner on the table top; otherwise it stays centred on the TCP. Left centred, a grasp 6 mm below
the middle put the box's bottom 6 mm under the real one: the bound stopped the real object 5 mm
above the table, which it could then never be set down on.
"""

from __future__ import annotations

import numpy as np

#: the set-down bound falls from ``set_down_speed_m_s`` at the held box's contact with the table
#: to zero this far below it (m): the arm presses the object on at most this far through the grasp
SET_DOWN_PRESS_M = 0.001


class SetDown:
    """``rows(pose, J) -> (h, j)``: the held box's corners over the table and their rate rows;
    ``bound(h) -> v(h)`` (module docstring). Every corner is bounded, so that tilting the box
    cannot bring another corner down faster than the one that was lowest."""

    def __init__(self, held_box_m, table_z_m: float, speed_m_s: float, gain_1_s: float):
        half = 0.5 * np.asarray(held_box_m, float)
        self._corners = np.array(np.meshgrid(*([-h, h] for h in half))).reshape(3, -1)  # (3, 8), TCP frame
        self.table_z_m, self.speed_m_s, self.gain_1_s = table_z_m, speed_m_s, gain_1_s
        #: the held box's centre in the TCP frame (m), from the last :meth:`attach`
        self.offset_m = np.zeros(3)

    def attach(self, pose: np.ndarray) -> np.ndarray:
        """The gripper closed with the TCP at ``pose`` (4×4, base frame): place the held box
        (module docstring) and return its centre in the TCP frame (m)."""
        drop = pose[:3, :3] @ self._corners
        heights = pose[2, 3] + drop[2] - self.table_z_m  # the corners of a box centred on the TCP
        half_m = 0.5 * float(drop[2].max() - drop[2].min())
        lift_m = -float(heights.min()) if abs(heights.min()) <= half_m else 0.0  # stands on the table
        self.offset_m = pose[:3, :3].T @ np.array([0.0, 0.0, lift_m])
        return self.offset_m

    def rows(self, pose: np.ndarray, J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Heights (8,; m) of the held box's corners over the table at the TCP ``pose`` (4×4, base
        frame), and their rate rows (8 × n; m/rad) from the TCP Jacobian ``J`` (6×n, base-aligned,
        linear first)."""
        r = pose[:3, :3] @ (self._corners + self.offset_m[:, None])
        heights = pose[2, 3] + r[2] - self.table_z_m
        return heights, J[2] + np.outer(r[1], J[3]) - np.outer(r[0], J[4])

    def bound(self, heights_m: np.ndarray) -> np.ndarray:
        """v(h) (m/s) per corner: the fastest it may descend onto the table at height ``h``."""
        above = self.speed_m_s + self.gain_1_s * heights_m
        pressed = self.speed_m_s * np.maximum(1.0 + heights_m / SET_DOWN_PRESS_M, 0.0)
        return np.where(heights_m >= 0.0, above, pressed)
