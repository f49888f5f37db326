"""The bare hand's pose from MediaPipe's 21 landmarks, in the console (colour camera) frame.

Landmark numbering is MediaPipe's: 0 wrist; 1–4 thumb (4 its tip); 5, 9, 13, 17 the index,
middle, ring and little-finger knuckles (MCP joints); 8 the index tip. MediaPipe gives each
landmark twice: in the image (pixels here) and in the world (metres, about the hand's centre,
at the size of its average hand).

Hand frame (the glove's, ``operator_station.pose``, in a hand's words)
----------------------------------------------------------------------
* origin: the palm's centre, the mean of the wrist and the index, middle and little-finger knuckles;
* **x**: from the wrist towards the middle-finger knuckle (along the fingers, as the glove's x);
* **y**: from the index knuckle towards the little-finger knuckle, made orthogonal to x (across
  the palm from the thumb's side, as the glove's thumb → index);
* **z** = x × y: out of the palm for a left hand (as the glove's marked face), out of its back
  for a right hand. The frame is rigid on the hand either way, so the site, which maps the
  hand's motion (its twist), sees the same motion from either tracker.

Position
--------
* with depth (:func:`pose_from_depth`): the five palm landmarks (wrist and four knuckles) are
  deprojected with the median valid depth around each; a landmark whose depth is more than
  ``max_depth_gap_m`` from the others' median (an edge: the background past the hand, or a
  hole) is left out; the world landmarks are fitted rigidly (Kabsch, no scale) to the rest.
  Exact for exact depths; the depth camera sees the skin, not the joints MediaPipe places,
  so the palm sits about a centimetre nearer than the landmarks' joint centres.
* without depth (:func:`pose_from_pnp`): a PnP (OpenCV's SQPnP, refined by Levenberg–Marquardt)
  of the world landmarks, scaled by ``hand_scale``, against the image landmarks with the colour
  camera's intrinsics. The distance follows from the hand's size: ``z = f · S / s`` (S the
  hand's size, s its size in pixels), so a relative error in S (the user's hand against the
  average, ``hand_scale``) or in s (landmark jitter) is the same relative error in z; lateral
  errors are ``z / f`` per pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from operator_station.config import CameraIntrinsics

WRIST, THUMB_TIP, INDEX_MCP, INDEX_TIP, MIDDLE_MCP, RING_MCP, PINKY_MCP = 0, 4, 5, 8, 9, 13, 17
FRAME_POINTS = (WRIST, INDEX_MCP, MIDDLE_MCP, PINKY_MCP)  #: what the hand frame is made of
PALM_POINTS = (WRIST, INDEX_MCP, MIDDLE_MCP, RING_MCP, PINKY_MCP)  #: what the depth fit uses
N_LANDMARKS = 21
#: the hand's bones, as an operator view draws them: each finger from the wrist, and the knuckles
BONES = ((0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (9, 10), (10, 11), (11, 12),
         (13, 14), (14, 15), (15, 16), (0, 17), (17, 18), (18, 19), (19, 20), (5, 9), (9, 13), (13, 17))


@dataclass
class PalmPose:
    """A hand pose in the console frame: ``R`` hand → console, ``markers_m`` (3×3: palm centre,
    thumb tip, index tip, the glove's three points), ``aperture_m`` thumb tip to index tip,
    ``pinch`` that over the palm's size, ``depth_points`` how many palm landmarks the depth fit
    used (0: the PnP)."""

    R: np.ndarray
    markers_m: np.ndarray
    aperture_m: float
    pinch: float
    depth_points: int


def hand_frame(points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(origin, R) of the hand frame (module docstring) of 21 landmarks (rows, metres)."""
    p = np.asarray(points_m, dtype=float)
    origin = p[list(FRAME_POINTS)].mean(axis=0)
    x = p[MIDDLE_MCP] - p[WRIST]
    x = x / np.linalg.norm(x)
    across = p[PINKY_MCP] - p[INDEX_MCP]
    y = across - np.dot(across, x) * x
    norm = np.linalg.norm(y)
    if not norm > 1e-9:
        raise ValueError("hand_frame: the knuckles lie on the wrist-middle line; no palm")
    y = y / norm
    return origin, np.column_stack([x, y, np.cross(x, y)])


def pinch(world_m: np.ndarray) -> tuple[float, float]:
    """(thumb-tip to index-tip distance in MediaPipe's world metres, that over the palm's size:
    wrist to middle-finger knuckle)."""
    w = np.asarray(world_m, dtype=float)
    aperture = float(np.linalg.norm(w[THUMB_TIP] - w[INDEX_TIP]))
    return aperture, aperture / float(np.linalg.norm(w[MIDDLE_MCP] - w[WRIST]))


def _pose(rotation: np.ndarray, translation: np.ndarray, world_m: np.ndarray, depth_points: int) -> PalmPose:
    """The :class:`PalmPose` of the (scaled) world landmarks placed by ``p = rotation · w + translation``."""
    placed = world_m @ rotation.T + translation
    origin, R = hand_frame(placed)
    aperture, ratio = pinch(world_m)
    markers = np.vstack([origin, placed[THUMB_TIP], placed[INDEX_TIP]])
    return PalmPose(R, markers, aperture, ratio, depth_points)


def deproject(pixels: np.ndarray, depth_m: np.ndarray, intr: CameraIntrinsics) -> np.ndarray:
    """Console-frame points (rows) of pixels (rows u, v) at depths ``depth_m``."""
    u, v = pixels[:, 0], pixels[:, 1]
    return np.column_stack([(u - intr.cx) / intr.fx * depth_m, (v - intr.cy) / intr.fy * depth_m, depth_m])


def palm_depths(image_px: np.ndarray, depth_image_m: np.ndarray, window_px: int, max_gap_m: float) -> np.ndarray:
    """Depth (m) of each palm landmark (:data:`PALM_POINTS`): the median valid depth in a
    ``window_px`` square around it; NaN outside the image, in a hole, or more than ``max_gap_m``
    from the palm landmarks' median (an edge)."""
    h, w = depth_image_m.shape
    half = window_px // 2
    depths = np.full(len(PALM_POINTS), np.nan)
    for k, (u, v) in enumerate(np.round(image_px[list(PALM_POINTS)]).astype(int)):
        if 0 <= u < w and 0 <= v < h:
            patch = depth_image_m[max(v - half, 0):v + half + 1, max(u - half, 0):u + half + 1]
            valid = patch[np.isfinite(patch) & (patch > 0)]
            if valid.size:
                depths[k] = float(np.median(valid))
    if np.any(np.isfinite(depths)):
        depths[np.abs(depths - np.nanmedian(depths)) > max_gap_m] = np.nan
    return depths


def pose_from_depth(image_px: np.ndarray, world_m: np.ndarray, depth_image_m: np.ndarray, intr: CameraIntrinsics,
                    window_px: int, max_gap_m: float, min_points: int) -> PalmPose | None:
    """The pose from the palm landmarks' depths (module docstring); None if fewer than
    ``min_points`` of them have a usable depth."""
    depths = palm_depths(image_px, depth_image_m, window_px, max_gap_m)
    valid = np.isfinite(depths)
    if valid.sum() < min_points:
        return None
    idx = np.asarray(PALM_POINTS)[valid]
    seen = deproject(image_px[idx], depths[valid], intr)
    model = np.asarray(world_m, dtype=float)[idx]
    rotation, _ = Rotation.align_vectors(seen - seen.mean(axis=0), model - model.mean(axis=0))
    R = rotation.as_matrix()
    return _pose(R, seen.mean(axis=0) - R @ model.mean(axis=0), np.asarray(world_m, dtype=float), int(valid.sum()))


def pose_from_pnp(image_px: np.ndarray, world_m: np.ndarray, intr: CameraIntrinsics,
                  hand_scale: float = 1.0) -> PalmPose | None:
    """The pose from a PnP of the world landmarks × ``hand_scale`` against the image landmarks
    (module docstring); None if OpenCV finds no solution in front of the camera."""
    model = np.asarray(world_m, dtype=float) * hand_scale
    image = np.ascontiguousarray(image_px, dtype=float)
    K = intr.matrix()
    ok, rvec, tvec = cv2.solvePnP(model, image, K, None, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(model, image, K, None, rvec, tvec)
    t = tvec.ravel()
    if not (np.all(np.isfinite(t)) and t[2] > 0):
        return None
    return _pose(cv2.Rodrigues(rvec)[0], t, model, 0)
