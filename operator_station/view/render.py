"""Drawing the operator view's station image (:mod:`operator_station.view.server`): the colour or
depth image annotated with the CamShift window (paper §3.2), the markers (§3.3, §4), or the bare
hand's landmarks and its pinch (``--tracker hands``), the hand frame (§4.3) and the TRACKING / LOST
banner."""

from __future__ import annotations

import cv2
import numpy as np

from operator_station.camera import project
from operator_station.cameras.base import Frame
from operator_station.config import CameraIntrinsics, ViewConfig
from operator_station.pipeline import HandEstimate, check_frame
from operator_station.trackers.hands.palm import BONES, INDEX_TIP, THUMB_TIP

MARKER_BGR = ((40, 40, 230), (230, 120, 20), (230, 200, 40))  # red palm, blue tips
AXIS_BGR = ((0, 0, 255), (0, 200, 0), (255, 60, 0))  # hand x, y, z
WINDOW_BGR = (0, 230, 255)
TRACKING_BGR, LOST_BGR = (40, 160, 40), (30, 30, 200)
BONE_BGR, JOINT_BGR = (230, 230, 230), (0, 200, 255)
PINCH_BGR = {False: (0, 220, 0), True: (0, 0, 255)}  # open, closed


def colorize_depth(depth_m: np.ndarray, range_m: tuple[float, float]) -> np.ndarray:
    """BGR image of a depth image: near red → far blue (turbo colour map) over ``range_m``,
    black where there is no reading (NaN)."""
    near, far = range_m
    valid = np.isfinite(depth_m)
    scaled = np.clip((far - np.where(valid, depth_m, far)) * (255.0 / (far - near)), 0, 255).astype(np.uint8)
    image = cv2.applyColorMap(scaled, cv2.COLORMAP_TURBO)
    image[~valid] = 0
    return image


def _point(px) -> tuple[int, int] | None:
    """Integer pixel of a finite (u, v) within drawing range, else None."""
    if not np.all(np.isfinite(px)) or np.any(np.abs(px) > 1e5):
        return None
    return int(round(px[0])), int(round(px[1]))


def _banner(image: np.ndarray, text: str, bgr: tuple[int, int, int]) -> None:
    (w, h), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_DUPLEX, 1.3, 3)
    cv2.rectangle(image, (0, 0), (w + 24, h + base + 20), bgr, cv2.FILLED)
    cv2.putText(image, text, (12, h + 10), cv2.FONT_HERSHEY_DUPLEX, 1.3, (255, 255, 255), 3, cv2.LINE_AA)


def render(frame: Frame, estimate: HandEstimate, kind: str, intr: CameraIntrinsics, config: ViewConfig) -> np.ndarray:
    """The annotated BGR image of one frame: colour or colourised depth (``kind``), the
    CamShift window, the markers, the hand frame and the TRACKING / LOST banner. A frame the
    pipeline could not use gives a grey image saying why."""
    problem = check_frame(frame, intr.width, intr.height)
    if problem is not None:
        image = np.full((intr.height, intr.width, 3), 64, np.uint8)
        _banner(image, "BAD FRAME", LOST_BGR)
        cv2.putText(image, problem[:80], (10, intr.height // 2), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1)
        return image
    image = frame.color_bgr.copy() if kind == "color" else colorize_depth(frame.depth_m, config.depth_range_m)
    if estimate.camshift_box is not None:
        corners = cv2.boxPoints(estimate.camshift_box)
        if np.all(np.isfinite(corners)):
            cv2.polylines(image, [np.round(corners).astype(np.int32)], True, WINDOW_BGR, 2, cv2.LINE_AA)
    if estimate.tracking:
        with np.errstate(divide="ignore", invalid="ignore"):
            filtered = project(estimate.markers_m, intr)
            tips_m = estimate.position_m + config.axis_length_m * estimate.R.T  # rows: hand x, y, z axes
            axes = project(np.vstack([estimate.position_m, tips_m]), intr)
        for px, bgr in zip(filtered, MARKER_BGR):
            if (p := _point(px)) is not None:
                cv2.circle(image, p, 11, bgr, 2, cv2.LINE_AA)
        origin = _point(axes[0]) if estimate.position_m[2] > 0 else None
        for px, tip_m, bgr in zip(axes[1:], tips_m, AXIS_BGR):
            if origin is not None and tip_m[2] > 0 and (p := _point(px)) is not None:
                cv2.arrowedLine(image, origin, p, bgr, 3, cv2.LINE_AA, tipLength=0.25)
    if estimate.landmarks_px is not None:
        _draw_hand(image, estimate.landmarks_px, estimate.grip_closed)
    for px, found, bgr in zip(estimate.marker_pixels, estimate.detected, MARKER_BGR):
        if found and (p := _point(px)) is not None:
            cv2.circle(image, p, 5, bgr, cv2.FILLED, cv2.LINE_AA)
            cv2.circle(image, p, 5, (255, 255, 255), 1, cv2.LINE_AA)
    _banner(image, "TRACKING" if estimate.tracking else "LOST", TRACKING_BGR if estimate.tracking else LOST_BGR)
    grip = "closed" if estimate.grip_closed else "open"
    cv2.putText(image, f"frame {estimate.frame}  grip {grip} {1e3 * estimate.aperture_m:.0f} mm",
                (10, intr.height - 12), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 2, cv2.LINE_AA)
    return image


def _draw_hand(image: np.ndarray, landmarks_px: np.ndarray, closed: bool) -> None:
    """The bare hand's bones and joints, and the pinch: thumb tip to index tip, red closed, green open."""
    points = [_point(px) for px in landmarks_px]
    for a, b in BONES:
        if points[a] is not None and points[b] is not None:
            cv2.line(image, points[a], points[b], BONE_BGR, 2, cv2.LINE_AA)
    for p in points:
        if p is not None:
            cv2.circle(image, p, 3, JOINT_BGR, cv2.FILLED, cv2.LINE_AA)
    thumb, index = points[THUMB_TIP], points[INDEX_TIP]
    if thumb is not None and index is not None:
        cv2.line(image, thumb, index, PINCH_BGR[closed], 3, cv2.LINE_AA)
        cv2.putText(image, "pinch", ((thumb[0] + index[0]) // 2 + 6, (thumb[1] + index[1]) // 2), cv2.FONT_HERSHEY_SIMPLEX,
                    0.5, PINCH_BGR[closed], 2, cv2.LINE_AA)
