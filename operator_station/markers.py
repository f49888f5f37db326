"""Marker detection: feature points of the glove in 3D (paper §3.3).

Inside the CamShift window (its bounding box plus a margin), colour thresholds (HSV, so
that lighting changes matter less than with the paper's RGB thresholds) find the red palm
marker and the blue thumb-tip and index-tip markers. Each marker is a connected blob:
its centroid in pixels, the median of its valid depth pixels (within
``max_depth_gap_m`` of the glove's median depth, which rejects background objects of the
same colour and flying pixels), back-projected to 3D with the colour intrinsics.

Thumb vs index, never by luck:

* **geometry** — the markers face the camera, so the hand's z axis (x × y, see
  :mod:`operator_station.pose`) points towards it; in the image this fixes the sign of
  ``cross(mid − palm, index − thumb)`` (negative with image axes right/down). Decisive when
  the normalised cross product is at least ``chirality_min_sin``;
* **continuity** — otherwise (tips in line with the palm, or one tip hidden), each blob goes
  to the nearer predicted tip pixel, and only if clearly nearer (half the distance);
* a single blob of about twice a tip's area is two touching tips (a pinch): it is split in
  two along its major axis.

The palm-surface normal (for the pose during a pinch) is a robust plane fit to the glove's
depth pixels within ``palm_normal_radius_m`` of the palm marker.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from operator_station.camera import back_project
from operator_station.config import CameraIntrinsics, HsvRange, MarkerConfig
from operator_station.estimate import INDEX, PALM, THUMB
from operator_station.cameras.base import Frame
from operator_station.tracker import TrackerResult, hsv_mask


@dataclass
class MarkerMeasurement:
    """Markers of one frame (rows palm, thumb, index): 3D positions (m, console frame, NaN
    if not detected), detection mask, pixel centroids (NaN if not detected), the palm
    normal (unit, towards the camera) or None, the glove's centroid (its silhouette's
    centroid at the glove's median depth, m) or None, and the search region (x0, y0, x1, y1)."""

    positions_m: np.ndarray
    valid: np.ndarray
    pixels: np.ndarray
    palm_normal: np.ndarray | None = None
    glove_m: np.ndarray | None = None
    roi: tuple[int, int, int, int] | None = None

    @classmethod
    def empty(cls) -> MarkerMeasurement:
        return cls(np.full((3, 3), np.nan), np.zeros(3, bool), np.full((3, 2), np.nan))


@dataclass
class _Blob:
    centroid: np.ndarray  # (u, v) in image pixels
    area: int
    us: np.ndarray
    vs: np.ndarray
    zs: np.ndarray  # depth of each pixel near the glove's depth, NaN elsewhere
    z_m: float


def _median(values: np.ndarray) -> float:
    """Median of a small 1-D array (np.median's overhead dominates at this size)."""
    v = np.sort(values, axis=None)
    n = v.size
    return float(v[n // 2]) if n % 2 else float(0.5 * (v[n // 2 - 1] + v[n // 2]))


class MarkerDetector:
    """Finds the three markers inside the tracked window; one :meth:`detect` per frame."""

    def __init__(self, config: MarkerConfig, glove: HsvRange, intrinsics: CameraIntrinsics) -> None:
        self.config = config
        self.glove = glove
        self.intr = intrinsics
        self.tip_area_px: float | None = None

    def detect(self, frame: Frame, window: TrackerResult | None,
               predicted_px: np.ndarray | None = None) -> MarkerMeasurement:
        """Markers in ``frame`` within the CamShift ``window``; ``predicted_px`` (3×2, NaN
        where unknown) are the expected pixels, used for continuity."""
        out = MarkerMeasurement.empty()
        if window is None or not window.found:
            return out
        roi = self._roi(window, frame.color_bgr.shape)
        if roi is None:
            return out
        out.roi = roi
        x0, y0, x1, y1 = roi
        hsv = cv2.cvtColor(frame.color_bgr[y0:y1, x0:x1], cv2.COLOR_BGR2HSV)
        depth = frame.depth_m[y0:y1, x0:x1]
        glove = hsv_mask(hsv, self.glove) > 0
        glove_z = depth[::2, ::2][glove[::2, ::2]]  # every 4th pixel is plenty for a median
        glove_z = glove_z[np.isfinite(glove_z)]
        if glove_z.size < self.config.min_depth_px:
            return out
        z_ref = _median(glove_z)
        palm_mask, tip_mask = hsv_mask(hsv, self.config.palm), hsv_mask(hsv, self.config.tips)
        palms = self._blobs(palm_mask, depth, z_ref, (x0, y0))
        tips = self._blobs(tip_mask, depth, z_ref, (x0, y0))
        moments = cv2.moments(glove.view(np.uint8) | palm_mask | tip_mask, binaryImage=True)
        if moments["m00"] > 0:
            uv = (moments["m10"] / moments["m00"] + x0, moments["m01"] / moments["m00"] + y0)
            out.glove_m = self._point(uv, z_ref)
        predicted = np.full((3, 2), np.nan) if predicted_px is None else np.asarray(predicted_px, float)

        palm = self._pick_palm(palms, predicted[PALM])
        palm_px = palm.centroid if palm is not None else predicted[PALM]
        plane = None
        if np.all(np.isfinite(palm_px)):
            plane = self._palm_plane(glove | (palm_mask > 0), depth, palm_px - (x0, y0),
                                     palm.z_m if palm is not None else z_ref, (x0, y0))
            out.palm_normal = None if plane is None else plane[0]
        if palm is not None:
            self._store(out, PALM, palm.centroid, self._depth_on_plane(palm.centroid, palm.z_m, plane))
        for slot, (uv, z) in self._assign_tips(tips, palm, palm_px, predicted).items():
            self._store(out, slot, uv, z)
        return out

    # --- stages --------------------------------------------------------------------------
    def _roi(self, window: TrackerResult, shape) -> tuple[int, int, int, int] | None:
        corners = cv2.boxPoints(window.box)
        (bw, bh) = window.box[1]
        margin = self.config.window_margin_px + 0.15 * max(bw, bh)
        x0 = int(max(0, np.floor(corners[:, 0].min() - margin)))
        y0 = int(max(0, np.floor(corners[:, 1].min() - margin)))
        x1 = int(min(shape[1], np.ceil(corners[:, 0].max() + margin)))
        y1 = int(min(shape[0], np.ceil(corners[:, 1].max() + margin)))
        return (x0, y0, x1, y1) if x1 - x0 >= 3 and y1 - y0 >= 3 else None

    def _blobs(self, mask: np.ndarray, depth: np.ndarray, z_ref: float, offset) -> list[_Blob]:
        """Connected blobs of ``mask`` with enough valid depth near the glove's depth."""
        x, y, w, h = cv2.boundingRect(mask)
        if w == 0 or h == 0:
            return []
        n, labels = cv2.connectedComponents(mask[y:y + h, x:x + w], connectivity=8)
        vs, us = np.nonzero(labels)
        lab = labels[vs, us]
        if n > 2:
            order = np.argsort(lab, kind="stable")
            vs, us, lab = vs[order], us[order], lab[order]
        bounds = np.searchsorted(lab, np.arange(1, n + 1))
        vs, us = vs + y, us + x
        blobs = []
        for k in range(n - 1):
            lo, hi = bounds[k], bounds[k + 1]
            if hi - lo < self.config.min_area_px:
                continue
            bu, bv = us[lo:hi], vs[lo:hi]
            z = depth[bv, bu]
            near = np.abs(z - z_ref) < self.config.max_depth_gap_m  # NaN compares False
            if np.count_nonzero(near) < self.config.min_depth_px:
                continue
            centroid = np.array([bu.mean() + offset[0], bv.mean() + offset[1]])
            blobs.append(_Blob(centroid, int(hi - lo), bu + offset[0], bv + offset[1],
                               np.where(near, z, np.nan), _median(z[near])))
        return blobs

    def _pick_palm(self, palms: list[_Blob], predicted: np.ndarray) -> _Blob | None:
        if not palms:
            return None
        if np.all(np.isfinite(predicted)) and len(palms) > 1:
            return min(palms, key=lambda b: np.linalg.norm(b.centroid - predicted))
        return max(palms, key=lambda b: b.area)

    def _assign_tips(self, tips: list[_Blob], palm: _Blob | None, palm_px: np.ndarray,
                     predicted: np.ndarray) -> dict[int, tuple[np.ndarray, float]]:
        """{THUMB / INDEX: (pixel, depth)} from the blue blobs (see module docstring)."""
        expected = palm.area * self.config.tip_area_ratio if palm is not None else self.tip_area_px
        if len(tips) == 1 and expected is not None and tips[0].area > 1.5 * expected:
            candidates = self._split(tips[0])
        else:
            if len(tips) > 2:
                tips = self._closest_pair(tips, predicted)
            candidates = [(b.centroid, b.z_m) for b in tips]
            if len(tips) == 2:
                self.tip_area_px = 0.5 * (tips[0].area + tips[1].area)
        pred_tips = predicted[[THUMB, INDEX]]
        known = np.all(np.isfinite(pred_tips), axis=1)
        if len(candidates) == 2:
            (a, za), (b, zb) = candidates
            order = self._chirality(a, b, palm_px)
            if order is None and known.all():
                direct = np.linalg.norm(a - pred_tips[0]) + np.linalg.norm(b - pred_tips[1])
                swapped = np.linalg.norm(a - pred_tips[1]) + np.linalg.norm(b - pred_tips[0])
                order = direct <= swapped
            if order is None:
                return {}
            return {THUMB: (a, za), INDEX: (b, zb)} if order else {THUMB: (b, zb), INDEX: (a, za)}
        if len(candidates) == 1 and known.any():
            uv, z = candidates[0]
            dist = np.where(known, np.linalg.norm(pred_tips - uv, axis=1), np.inf)
            near = int(np.argmin(dist))
            if dist[near] <= 0.5 * dist[1 - near]:
                return {(THUMB, INDEX)[near]: (uv, z)}
        return {}

    def _chirality(self, a: np.ndarray, b: np.ndarray, palm_px: np.ndarray) -> bool | None:
        """True if (thumb, index) = (a, b) by the hand's handedness; None if undecidable."""
        if not np.all(np.isfinite(palm_px)):
            return None
        forward, across = 0.5 * (a + b) - palm_px, b - a
        norm = np.linalg.norm(forward) * np.linalg.norm(across)
        if norm < 1e-9:
            return None
        s = (forward[0] * across[1] - forward[1] * across[0]) / norm
        if abs(s) < self.config.chirality_min_sin:
            return None
        return bool(s < 0)

    @staticmethod
    def _closest_pair(tips: list[_Blob], predicted: np.ndarray) -> list[_Blob]:
        pred = predicted[[THUMB, INDEX]]
        if not np.all(np.isfinite(pred)):
            return sorted(tips, key=lambda b: -b.area)[:2]
        pairs = [(i, j) for i in range(len(tips)) for j in range(len(tips)) if i != j]
        i, j = min(pairs, key=lambda ij: np.linalg.norm(tips[ij[0]].centroid - pred[0])
                   + np.linalg.norm(tips[ij[1]].centroid - pred[1]))
        return [tips[i], tips[j]]

    def _split(self, blob: _Blob) -> list[tuple[np.ndarray, float]]:
        """Two touching tip markers: the halves of the blob either side of its centroid
        along the major axis, each with its own centroid and median depth."""
        pts = np.column_stack([blob.us, blob.vs]).astype(float)
        centred = pts - pts.mean(axis=0)
        _, vecs = np.linalg.eigh(centred.T @ centred)
        side = centred @ vecs[:, -1] > 0
        halves = []
        for part in (side, ~side):
            z = blob.zs[part]
            z = z[np.isfinite(z)]
            if z.size >= self.config.min_depth_px:
                halves.append((pts[part].mean(axis=0), _median(z)))
        return halves if len(halves) == 2 else [(blob.centroid, blob.z_m)]

    def _depth_on_plane(self, uv, z_blob_m: float, plane: tuple[np.ndarray, np.ndarray] | None) -> float:
        """Depth of the palm marker's pixel ``uv``: where its ray meets the fitted palm plane.

        The plane is fitted to hundreds of glove pixels around the palm, so its depth is far less
        noisy than the median of the marker blob's few pixels (Kinect depth noise is correlated over
        ~8 px). No plane, or one more than ``on_plane_m`` from the blob's median depth
        ``z_blob_m``: the blob's median. (Not for the tips: they lie ~95 mm from the fitted patch,
        where the plane's tilt error would make their depth worse, not better.)"""
        if plane is None:
            return z_blob_m
        normal, centre = plane
        ray = np.array([(uv[0] - self.intr.cx) / self.intr.fx, (uv[1] - self.intr.cy) / self.intr.fy, 1.0])
        along = float(normal @ ray)
        if abs(along) < 0.2:  # grazing view: the intersection is ill-conditioned
            return z_blob_m
        z = float(normal @ centre) / along
        return z if abs(z - z_blob_m) < self.config.on_plane_m else z_blob_m

    def _palm_plane(self, surface: np.ndarray, depth: np.ndarray, centre_px: np.ndarray, z_m: float,
                    offset) -> tuple[np.ndarray, np.ndarray] | None:
        """Plane (unit normal towards the camera, a point on it) fitted to the glove's depth pixels
        within ``palm_normal_radius_m`` of the palm (``centre_px`` in ROI pixels, depth ``z_m``)."""
        radius_px = self.config.palm_normal_radius_m * self.intr.fx / z_m
        h, w = depth.shape
        cu, cv_ = centre_px
        x0, x1 = int(max(0, cu - radius_px)), int(min(w, cu + radius_px + 1))
        y0, y1 = int(max(0, cv_ - radius_px)), int(min(h, cv_ + radius_px + 1))
        if x1 - x0 < 2 or y1 - y0 < 2:
            return None
        step = 2 if radius_px > 8 else 1  # every other row and column: the depth noise is correlated anyway
        du = np.arange(x0, x1, step) - cu
        dv = np.arange(y0, y1, step)[:, None] - cv_
        z = depth[y0:y1:step, x0:x1:step]
        keep = surface[y0:y1:step, x0:x1:step] & (du**2 + dv**2 <= radius_px**2) & (np.abs(z - z_m) < 0.05)
        vs, us = np.nonzero(keep)
        if vs.size * step * step < self.config.min_normal_px:
            return None
        pts = back_project(us * step + (x0 + offset[0]), vs * step + (y0 + offset[1]), z[vs, us], self.intr)
        normal = None
        for _ in range(3):  # trimmed least squares: refit to the best-fitting 65 % (fingers in front, edges)
            centre = pts.mean(axis=0)
            _, vecs = np.linalg.eigh((pts - centre).T @ (pts - centre))
            normal = vecs[:, 0]
            residual = np.abs((pts - centre) @ normal)
            keep = residual <= np.partition(residual, int(0.65 * (len(residual) - 1)))[int(0.65 * (len(residual) - 1))]
            if keep.sum() < 3:
                break
            pts = pts[keep]
        centre = pts.mean(axis=0)
        return (-normal if normal @ centre > 0 else normal), centre

    def _point(self, uv, z_m: float) -> np.ndarray:
        """The 3D point of pixel ``uv`` at depth ``z_m`` (``camera.back_project`` for one point)."""
        intr = self.intr
        return np.array([(uv[0] - intr.cx) * z_m / intr.fx, (uv[1] - intr.cy) * z_m / intr.fy, z_m])

    def _store(self, out: MarkerMeasurement, slot: int, uv: np.ndarray, z_m: float) -> None:
        out.pixels[slot] = uv
        out.positions_m[slot] = self._point(uv, z_m)
        out.valid[slot] = True
