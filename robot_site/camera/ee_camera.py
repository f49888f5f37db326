"""End-effector camera: distance d between the EE and the target for AMT (paper §5.1, §7).

A camera on the wrist looks along the tool axis at a square target marker of known side ``S``.
:class:`TargetDistanceDetector` finds the marker (a dark square on a light surface) and returns
its distance by the pinhole model: a square of side ``S`` at distance ``d`` facing the camera
covers ``(f · S / d)²`` pixels, so

    d = f · S / √A        (f = √(f_x f_y) in pixels, A = the marker's area in pixels)

with A measured to sub-pixel precision from the grey levels (edge pixels count by how much of
them is dark). For a marker tilted by θ the area shrinks by cos θ and d reads high by 1/√cos θ: 1 % at 8°.
A marker cut by the image border, too small (area < ``min_marker_area_px``) or not square is not
seen: ``None``, and AMT uses its neutral scale.

Two cameras share the detector and the ``distance(tcp_pose) -> float | None`` call:

* :class:`SimulatedEECamera` renders the small grey image the wrist camera would see of the
  world's current goal marker (the block's top while not grasped, the target's while grasped),
  from the TCP pose, each pixel's grey level from its coverage (4× supersampling);
* :class:`VideoCaptureCamera` reads a real camera (``cv2.VideoCapture``) in a background thread
  and reports the detector's latest distance (the pose is not needed).

Rate: the control loop samples ``d`` at ``rate_hz`` (default 50 Hz, every 10th cycle at 500 Hz):
rendering and detecting a 160 × 120 image costs 30–100 µs, too much for every 2 ms cycle
but nothing at 50 Hz, and d changes slowly compared to the control rate.
Camera frame: OpenCV axes (z the optical axis, x right, y down), placed in the TCP frame by
``mount_xyz_m`` / ``mount_rpy_deg`` (default: 0.15 m behind the TCP, 3 cm to the side, looking
along the tool axis).
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Protocol

import cv2
import numpy as np

from robot_site.config import EECameraConfig
from shared.geometry import rpy_matrix

log = logging.getLogger(__name__)


class EECamera(Protocol):
    def distance(self, tcp_pose: np.ndarray) -> float | None: ...

    def close(self) -> None: ...


class TargetDistanceDetector:
    """``detect(image) -> distance_m | None``: the largest dark square of side ``marker_size_m``."""

    #: least grey-level difference between marker and background for a detection
    MIN_CONTRAST = 40

    def __init__(self, marker_size_m: float, fx_px: float, fy_px: float, min_area_px: float = 16.0):
        self.marker_size_m = marker_size_m
        self.f_px = float(np.sqrt(fx_px * fy_px))
        self.min_area_px = min_area_px

    @classmethod
    def from_config(cls, config: EECameraConfig) -> TargetDistanceDetector:
        return cls(config.marker_size_m, config.fx_px, config.fy_px, config.min_marker_area_px)

    def detect(self, image: np.ndarray) -> float | None:
        """Distance (m) of the marker in a grey or BGR ``image``, or None if it is not seen."""
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        lo, hi = int(gray.min()), int(gray.max())
        if hi - lo < self.MIN_CONTRAST:
            return None
        _, mask = cv2.threshold(gray, (lo + hi) // 2, 255, cv2.THRESH_BINARY_INV)
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        h, w = gray.shape
        best = None
        for contour in contours:
            area = cv2.contourArea(contour)
            if area < self.min_area_px or (best is not None and area <= best[0]):
                continue
            x, y, bw, bh = cv2.boundingRect(contour)
            if x == 0 or y == 0 or x + bw >= w or y + bh >= h:  # cut by the border: size unknown
                continue
            (_, _), (rw, rh), _ = cv2.minAreaRect(contour)
            if min(rw, rh) <= 0 or max(rw, rh) / min(rw, rh) > 1.6 or area < 0.75 * rw * rh:
                continue  # not a (slightly tilted) square
            best = (area, (x, y, bw, bh))
        if best is None:
            return None
        return self.f_px * self.marker_size_m / float(np.sqrt(self._coverage(gray, best[1], lo, hi)))

    @staticmethod
    def _coverage(gray: np.ndarray, box: tuple[int, int, int, int], lo: int, hi: int) -> float:
        """Sub-pixel marker area: each pixel of the box (one pixel wider) counts by how dark it is,
        ``(hi − I) / (hi − lo)`` in [0, 1] (edge pixels are partly covered)."""
        x, y, bw, bh = box
        patch = gray[y - 1:y + bh + 1, x - 1:x + bw + 1].astype(np.float32)
        return float(np.clip((hi - patch) / (hi - lo), 0.0, 1.0).sum())


def mount_transform(config: EECameraConfig) -> np.ndarray:
    """TCP → camera pose (4×4) from ``mount_xyz_m`` and ``mount_rpy_deg``."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(*np.radians(config.mount_rpy_deg))
    T[:3, 3] = config.mount_xyz_m
    return T


class SimulatedEECamera:
    """Renders the wrist camera's view of ``world.goal_marker()`` and runs the detector on it."""

    BACKGROUND = 200
    MARKER = 25
    SUPERSAMPLE = 4

    def __init__(self, world, config: EECameraConfig | None = None):
        self.world = world
        self.config = c = config or EECameraConfig()
        self.detector = TargetDistanceDetector.from_config(c)
        self.T_tcp_cam = mount_transform(c)
        self.K = np.array([[c.fx_px, 0.0, (c.width_px - 1) / 2], [0.0, c.fy_px, (c.height_px - 1) / 2], [0, 0, 1]])
        half = 0.5 * c.marker_size_m
        self._square = np.array([[-half, -half, 0], [half, -half, 0], [half, half, 0], [-half, half, 0]])
        self._image = np.empty((c.height_px, c.width_px), np.uint8)

    def render(self, tcp_pose: np.ndarray) -> np.ndarray:
        """The grey image (height × width, uint8) the camera sees at TCP pose ``tcp_pose``.

        The marker's bounding box is filled at ``SUPERSAMPLE``× the resolution and averaged down,
        so each pixel is as dark as the fraction of it that the marker covers."""
        img = self._image
        img[:] = self.BACKGROUND
        centre, R_marker = self.world.goal_marker()
        T_cam = tcp_pose @ self.T_tcp_cam
        corners = centre + self._square @ R_marker.T                 # marker corners, base frame
        p_cam = (corners - T_cam[:3, 3]) @ T_cam[:3, :3]             # into the camera frame
        if not np.all(p_cam[:, 2] > 0.01):
            return img
        uv = (p_cam @ self.K.T)[:, :2] / p_cam[:, 2:3]
        h, w = img.shape
        x0, y0 = np.clip(np.floor(uv.min(axis=0)).astype(int) - 1, 0, (w, h))
        x1, y1 = np.clip(np.ceil(uv.max(axis=0)).astype(int) + 2, 0, (w, h))
        if x1 <= x0 or y1 <= y0:
            return img
        s = self.SUPERSAMPLE
        patch = np.full(((y1 - y0) * s, (x1 - x0) * s), self.BACKGROUND, np.uint8)
        # pixel centres at integers: supersampled coordinate = (u − x0 + 0.5) · s − 0.5; the fill
        # also takes the pixels its edges pass through, so it is shrunk by half a pixel first
        scaled = (uv - (x0, y0) + 0.5) * s - 0.5
        middle = scaled.mean(axis=0)
        half_side = 0.5 * np.sqrt(abs(cv2.contourArea(scaled.astype(np.float32))))
        scaled = middle + (scaled - middle) * max(0.0, 1.0 - 0.5 / max(half_side, 0.5))
        cv2.fillConvexPoly(patch, np.round(scaled * 16).astype(np.int32), self.MARKER, cv2.LINE_8, 4)
        img[y0:y1, x0:x1] = cv2.resize(patch, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        return img

    def distance(self, tcp_pose: np.ndarray) -> float | None:
        return self.detector.detect(self.render(tcp_pose))

    def close(self) -> None:
        pass


class VideoCaptureCamera:
    """A real camera through ``cv2.VideoCapture``, the same detector, read in its own thread."""

    def __init__(self, config: EECameraConfig):
        self.config = config
        self.detector = TargetDistanceDetector.from_config(config)
        source: int | str = int(config.device) if config.device.isdigit() else config.device
        self._cap = cv2.VideoCapture(source)
        if not self._cap.isOpened():
            raise ValueError(f"EE camera: cannot open video source {config.device!r}")
        self._distance: float | None = None
        self._frame: tuple[np.ndarray, float] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="ee-camera", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        """Read and detect at most ``rate_hz`` times a second (a camera paces itself, a file
        would not); a failed read makes the distance unknown."""
        period = 1.0 / self.config.rate_hz
        while not self._stop.is_set():
            start = time.monotonic()
            ok, frame = self._cap.read()
            if not ok:
                log.warning("EE camera: no frame from %r; distance unknown", self.config.device)
                self._distance = self._frame = None
                self._stop.wait(0.5)
                continue
            self._frame = (frame, time.time())
            self._distance = self.detector.detect(frame)
            self._stop.wait(max(0.0, start + period - time.monotonic()))

    def distance(self, tcp_pose: np.ndarray) -> float | None:
        """The latest detected distance (m), or None."""
        return self._distance

    def latest_frame(self) -> tuple[np.ndarray, float] | None:
        """The latest frame read and its capture time (UNIX s), or None (for the operator's stream)."""
        return self._frame

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._cap.release()
