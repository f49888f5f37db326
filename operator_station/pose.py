"""Hand pose from the three glove markers, and the gripper command (paper §4.3, §6.1).

Hand frame (the convention the renderer and the simulated operator share)
------------------------------------------------------------------------
* origin: the palm marker (red);
* **x**: from the palm marker towards the midpoint of the thumb-tip and index-tip markers
  (along the fingers);
* **y**: from the thumb tip towards the index tip, made orthogonal to x;
* **z** = x × y: the normal of the marked face of the glove, pointing out of it (towards
  the camera whenever the markers are visible).

``R = [x y z]`` (columns) rotates hand-frame vectors into the console frame (the colour
camera's frame: x right, y down, z forward, metres). For noise-free markers of a glove
whose markers lie in its palm plane (the synthetic glove does), :func:`hand_pose` returns
exactly the rendered position and orientation.

Continuity through a pinch
--------------------------
x is always well defined (the tips are ~95 mm from the palm), but when the tips pinch
together the thumb→index direction, and with it the roll about x, is not observable from
the markers. The z axis is therefore an inverse-variance fusion of unit vectors ⟂ x:

    z ∝ a²/(2σ_tip²) · ẑ_tri  +  1/σ_n² · n̂  +  1/σ_c² · ẑ_prev

with ẑ_tri the triangle normal x × (index − thumb) (its weight grows with the aperture a),
n̂ the palm-surface normal fitted to the depth image (optional), and ẑ_prev the previous
frame's z axis (optional, a weak carry). Every term is continuous in the markers, so the
pose is continuous as the tips close; with only the markers given it reduces to the
triangle normal (exact for ideal markers).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from operator_station.config import GripperConfig, PoseConfig
from operator_station.estimate import INDEX, PALM, THUMB
from shared.geometry import matrix_from_rotation_vector

if TYPE_CHECKING:
    from operator_station.filter import FilteredMarkers

MARKER_NAMES = ("palm", "thumb", "index")  # the rows PALM, THUMB, INDEX of every markers array

_DEFAULT_POSE = PoseConfig()


def _unit_perp(v: np.ndarray, x: np.ndarray) -> np.ndarray | None:
    """``v`` made orthogonal to unit ``x`` and normalised, or None if (nearly) parallel."""
    w = v - np.dot(v, x) * x
    n = np.linalg.norm(w)
    return w / n if n > 1e-9 else None


def hand_pose(markers_m: np.ndarray, palm_normal: np.ndarray | None = None,
              previous_R: np.ndarray | None = None,
              config: PoseConfig = _DEFAULT_POSE) -> tuple[np.ndarray, np.ndarray]:
    """(position_m, R) of the hand from markers (3×3 rows palm, thumb, index; console frame).

    ``palm_normal`` (unit, out of the marked face) and ``previous_R`` (last frame's R) are
    optional extra evidence for the roll about x; see the module docstring.
    """
    m = np.asarray(markers_m, dtype=float)
    palm, thumb, index = m[PALM], m[THUMB], m[INDEX]
    forward = 0.5 * (thumb + index) - palm
    length = np.linalg.norm(forward)
    if not np.isfinite(length) or length < 1e-6:
        raise ValueError("hand_pose: palm and fingertip midpoint coincide; no hand axis")
    x = forward / length
    z_tri = np.cross(x, index - thumb)
    z_sum = z_tri * (np.linalg.norm(z_tri) / (2.0 * config.sigma_tip_m**2))
    for vector, sigma in ((palm_normal, config.sigma_palm_normal_rad),
                          (None if previous_R is None else previous_R[:, 2], config.sigma_carry_rad)):
        if vector is not None:
            u = _unit_perp(np.asarray(vector, dtype=float), x)
            if u is not None:
                z_sum = z_sum + u / sigma**2
    z = _unit_perp(z_sum, x)
    if z is None:  # tips exactly together and no other evidence: face the camera
        z = _unit_perp(np.array([0.0, 0.0, -1.0]), x)
        if z is None:
            z = _unit_perp(np.array([-1.0, 0.0, 0.0]), x)
    y = np.cross(z, x)
    return palm.copy(), np.column_stack([x, y, z])


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class HandModel:
    """The glove as a body with one joint, to bridge hidden markers.

    In the hand frame the markers are, by the frame's definition, palm (0, 0, 0), thumb
    (x_t, −s, 0) and index (x_i, +s, 0): x_t and x_i are learnt from the frames in which all
    three markers are seen, s is the half-aperture (the pinch); so is the glove's centroid
    g (the silhouette's centre, which moves with the hand but hardly with a pinch). While
    some markers are hidden, the hand's (P, R, s) is fitted by Gauss–Newton to the seen
    markers (σ_tip), the glove's centroid (σ_glove), the palm normal (σ_n) and priors: P from the last frame's estimate (σ = ``bridge_speed_m_s``
    × frame interval), R and s from the last frame in which all markers were seen (σ =
    ``bridge_rotation_rate_rad_s`` and ``bridge_pinch_speed_m_s`` × time since then, so
    that noise does not random-walk them); the hidden markers' pseudo-measurements are
    ``P + R·h(s)``. With a single seen marker and no glove centroid, too little is observed
    to turn the hand or change the pinch, so the marker moves the hand (its last pose and
    pinch) rigidly along.
    """

    ITERATIONS = 3

    def __init__(self, config: PoseConfig = _DEFAULT_POSE) -> None:
        self.config = config
        self.tips_x: np.ndarray | None = None
        self.glove_h: np.ndarray | None = None  # the glove's centroid in the hand frame
        self.P: np.ndarray | None = None
        self.R: np.ndarray | None = None
        self.s = 0.0
        self.t_s: float | None = None
        self.anchor: tuple[float, np.ndarray, float] | None = None  # (t_s, R, s) when all were seen

    def observe(self, t_s: float, markers_m: np.ndarray, R: np.ndarray, detected: np.ndarray,
                glove_m: np.ndarray | None = None) -> None:
        """Record this frame's estimate (filtered markers and pose) and the glove's centroid."""
        if not np.all(np.isfinite(markers_m)):
            return
        h = (markers_m - markers_m[PALM]) @ R  # rows: markers in the hand frame
        if np.all(detected):
            x = h[[THUMB, INDEX], 0]
            self.tips_x = x if self.tips_x is None else 0.8 * self.tips_x + 0.2 * x
            if glove_m is not None:
                g = (glove_m - markers_m[PALM]) @ R
                self.glove_h = g if self.glove_h is None else 0.8 * self.glove_h + 0.2 * g
            self.anchor = (t_s, R.copy(), 0.5 * float(h[INDEX, 1] - h[THUMB, 1]))
        self.P, self.R, self.s, self.t_s = markers_m[PALM].copy(), R.copy(), 0.5 * float(h[INDEX, 1] - h[THUMB, 1]), t_s

    def _shape(self, s: float) -> np.ndarray:
        return np.array([[0.0, 0.0, 0.0], [self.tips_x[0], -s, 0.0], [self.tips_x[1], s, 0.0]])

    def complete(self, t_s: float, z_m: np.ndarray, detected: np.ndarray,
                 palm_normal: np.ndarray | None = None, glove_m: np.ndarray | None = None) -> np.ndarray:
        """Write pseudo-measurements of the hidden markers into ``z_m``; return which (bool (3,))."""
        bridged = np.zeros(3, bool)
        detected = np.asarray(detected, bool)
        if self.anchor is None or detected.all() or not detected.any():
            return bridged
        if glove_m is None or self.glove_h is None:
            glove_m = None
        if detected.sum() == 1 and glove_m is None:
            seen = int(np.flatnonzero(detected)[0])
            shape = self._shape(self.s)
            for m in np.flatnonzero(~detected):
                z_m[m] = z_m[seen] + self.R @ (shape[m] - shape[seen])
                bridged[m] = True
            return bridged
        P, R, s = self._fit(t_s, z_m, detected, palm_normal, glove_m)
        shape = self._shape(s)
        for m in np.flatnonzero(~detected):
            z_m[m] = P + R @ shape[m]
            bridged[m] = True
        return bridged

    def _fit(self, t_s, z_m, detected, palm_normal, glove_m) -> tuple[np.ndarray, np.ndarray, float]:
        """Gauss–Newton for (P, R, s). Increments (δP, ω, δs) with R ← R·exp(ω); a point
        with hand-frame coordinates h is at P + R·h, so ∂/∂δP = I, ∂/∂ω = −R·[h]×, ∂/∂δs =
        R·∂h/∂s; the palm normal is R·e_z. Each residual is divided by its σ."""
        c = self.config
        t_anchor, R_anchor, s_anchor = self.anchor
        dt, elapsed = max(t_s - self.t_s, 1e-3), max(t_s - t_anchor, 1e-3)
        sig_p = c.bridge_speed_m_s * dt + 1e-3
        sig_w = c.bridge_rotation_rate_rad_s * elapsed + 5e-3
        sig_s = c.bridge_pinch_speed_m_s * elapsed + 1e-3
        P, R, s, turned = self.P.copy(), R_anchor.copy(), s_anchor, np.zeros(3)
        dh_ds = np.array([[0.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 1.0, 0.0]])
        eye, none3, none1 = np.eye(3), np.zeros((3, 3)), np.zeros((3, 1))
        for _ in range(self.ITERATIONS):
            shape = self._shape(s)
            rows = [(np.hstack([eye, -R @ _skew(shape[m]), (R @ dh_ds[m])[:, None]]), z_m[m] - (P + R @ shape[m]),
                     c.sigma_tip_m) for m in np.flatnonzero(detected)]
            if glove_m is not None:
                rows.append((np.hstack([eye, -R @ _skew(self.glove_h), none1]), glove_m - (P + R @ self.glove_h),
                             c.sigma_glove_m))
            if palm_normal is not None:
                rows.append((np.hstack([none3, -R @ _skew(np.array([0.0, 0.0, 1.0])), none1]),
                             palm_normal - R[:, 2], c.sigma_palm_normal_rad))
            rows += [(np.hstack([eye, none3, none1]), self.P - P, sig_p),     # priors: hand speed,
                     (np.hstack([none3, eye, none1]), -turned, sig_w),       # rotation since the anchor,
                     (np.eye(7)[6:7], np.array([s_anchor - s]), sig_s)]      # pinch since the anchor
            J = np.vstack([j / sigma for j, _, sigma in rows])
            r = np.concatenate([res / sigma for _, res, sigma in rows])
            step = np.linalg.solve(J.T @ J, J.T @ r)
            P = P + step[:3]
            R = R @ matrix_from_rotation_vector(step[3:6])
            turned = turned + step[3:6]
            s = max(0.0, s + step[6])
        return P, R, s


class GripperHysteresis:
    """Gripper closed/open from the thumb–index distance with hysteresis (paper §6.1).

    Closes when the aperture drops below ``close_below_m``, opens when it rises above
    ``open_above_m``; in between, and for a missing (NaN) aperture, it keeps its state.
    Starts open.
    """

    def __init__(self, config: GripperConfig) -> None:
        self.config = config
        self.closed = False

    def update(self, aperture_m: float) -> bool:
        if math.isfinite(aperture_m):
            if aperture_m < self.config.close_below_m:
                self.closed = True
            elif aperture_m > self.config.open_above_m:
                self.closed = False
        return self.closed


def aperture(markers_m: np.ndarray) -> float:
    """Thumb-tip to index-tip distance (m)."""
    return float(np.linalg.norm(markers_m[INDEX] - markers_m[THUMB]))


@dataclass
class HandPose:
    """What the glove's pose stage reports for one frame: whether the hand is tracked, the markers
    (3×3 rows palm, thumb, index; console frame, m) and ``R`` (hand → console) of the last tracked
    frame, the gripper command and the aperture (m) of those markers."""

    tracking: bool
    markers_m: np.ndarray
    R: np.ndarray
    grip_closed: bool
    aperture_m: float


class GlovePose:
    """The glove's pose stage (§4.3, §6.1) in one pass: filtered markers → hand pose → gripper.

    ``update(markers) -> HandPose``: :func:`hand_pose` of the filtered markers (the palm normal
    and the last orientation as extra evidence; a degenerate triangle keeps the last
    orientation), which teaches the hand model (:meth:`HandModel.observe`; the filter stage
    bridges hidden markers with ``hand_model`` and only reads it); the pose is reported while the
    filter tracks, the last tracked one held otherwise (identity at the origin before the first).
    The gripper changes only on a measured aperture: thumb and index detected in this frame (a
    glove leaving the view is bridged and predicted for ``filter.lost_after_s``; that is no pinch).
    """

    def __init__(self, config: PoseConfig, gripper: GripperConfig) -> None:
        self.config = config
        self.hand_model = HandModel(config)
        self.gripper = GripperHysteresis(gripper)
        self.markers_m = np.zeros((3, 3))  # the last tracked estimate: what is reported
        self.R = np.eye(3)
        self._R_filtered = np.eye(3)  # the orientation of the filter's latest markers, tracked or not

    def update(self, markers: FilteredMarkers) -> HandPose:
        est = markers.estimate
        if np.all(np.isfinite(est.positions_m)):
            try:
                _, self._R_filtered = hand_pose(est.positions_m, markers.palm_normal, self._R_filtered, self.config)
            except ValueError:  # degenerate marker triangle: keep the last orientation
                pass
            self.hand_model.observe(markers.t_s, est.positions_m, self._R_filtered, markers.accepted,
                                    markers.glove_m)
            if est.tracking:
                self.markers_m, self.R = est.positions_m, self._R_filtered
        opening = aperture(self.markers_m)
        measured = est.tracking and bool(est.detected[THUMB] and est.detected[INDEX])
        closed = self.gripper.update(opening if measured else math.nan)
        return HandPose(est.tracking, self.markers_m.copy(), self.R.copy(), closed, opening)

    def held(self) -> HandPose:
        """Not tracking, the last tracked pose and the gripper as they are."""
        return HandPose(False, self.markers_m.copy(), self.R.copy(), self.gripper.closed, aperture(self.markers_m))
