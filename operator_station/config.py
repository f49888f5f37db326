"""Configuration of the operator station: TOML (``deploy/station.toml``) → dataclasses.

Loaded with ``shared.config.load(StationConfig, path, overrides)``; every field has a
default, so a file only lists what it changes. :class:`ViewConfig` (the operator view's rates
and sizes) is not read from the file: the view uses its defaults. Units are in the names (``_m``, ``_s``,
``_px``); hues are OpenCV's 0–179 scale, saturation and value 0–255.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np

from operator_station.trackers.hands.config import HandsConfig
from shared import keys
from shared.config import require_choice, require_positive
from shared.geometry import rpy_matrix

FILTER_KINDS = ("pf", "kf", "none")


class TrackerKind(StrEnum):
    """The station's two trackers (``[tracker] kind``, ``hmi-station --tracker``)."""

    GLOVE = "glove"  #: the paper's: CamShift on the yellow glove, its three markers (§3)
    HANDS = "hands"  #: a bare hand: MediaPipe's hand landmarks (``operator_station.trackers.hands``)


@dataclass
class CameraIntrinsics:
    """Pinhole intrinsics of one camera (pixels); Kinect v1 colour camera by default."""

    fx: float = 525.0
    fy: float = 525.0
    cx: float = 319.5
    cy: float = 239.5
    width: int = 640
    height: int = 480

    def validate(self) -> None:
        require_positive(self, "fx", "fy")
        if self.width != 640 or self.height != 480:
            raise ValueError(f"width × height: only 640 × 480 (Kinect v1) is supported, "
                             f"got {self.width} × {self.height}")

    def matrix(self) -> np.ndarray:
        """3×3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass
class Extrinsic:
    """Rigid transform ``p_colour = R · p_depth + t`` from the depth (IR) camera to the colour camera.

    ``R = rpy_matrix(*rpy_rad)``. The default is the nominal Kinect v1 layout: the colour
    camera 25 mm beside the IR camera, axes parallel (calibrate a real unit to do better).
    """

    rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    translation_m: tuple[float, float, float] = (-0.025, 0.0, 0.0)

    def validate(self) -> None:
        if not np.all(np.isfinite([*self.rpy_rad, *self.translation_m])):
            raise ValueError("depth_to_color: values must be finite")
        if np.linalg.norm(self.translation_m) > 0.5:
            raise ValueError(f"depth_to_color.translation_m: {self.translation_m} is more than 0.5 m")

    def rotation(self) -> np.ndarray:
        return rpy_matrix(*self.rpy_rad)

    def inverse(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, t) of the colour → depth transform."""
        R = self.rotation()
        return R.T, -R.T @ np.asarray(self.translation_m, dtype=float)


@dataclass
class CameraConfig:
    """The RGB-D camera: colour intrinsics (the console frame), depth intrinsics and extrinsic.

    Depth is registered to the colour image (docs/cameras.md); every 3D point the station reports
    is in the colour camera's frame (x right, y down, z forward, metres).
    """

    color: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    depth: CameraIntrinsics = field(default_factory=CameraIntrinsics)
    depth_to_color: Extrinsic = field(default_factory=Extrinsic)


@dataclass
class HsvRange:
    """Colour threshold in HSV: a pixel matches if its hue lies in one of ``hue_ranges``
    (inclusive, OpenCV 0–179; red needs two ranges around 0) and S ≥ ``s_min``, V ≥ ``v_min``."""

    hue_ranges: list[tuple[int, int]] = field(default_factory=lambda: [(18, 38)])
    s_min: int = 90
    v_min: int = 50

    def validate(self) -> None:
        if not self.hue_ranges:
            raise ValueError("hue_ranges: at least one [lo, hi] range is needed")
        for lo, hi in self.hue_ranges:
            if not 0 <= lo <= hi <= 179:
                raise ValueError(f"hue_ranges: [{lo}, {hi}] is not within 0 ≤ lo ≤ hi ≤ 179")
        if not (0 <= self.s_min <= 255 and 0 <= self.v_min <= 255):
            raise ValueError("s_min, v_min: must be within 0..255")


@dataclass
class TrackerConfig:
    """Which tracker (``kind``: ``glove`` or ``hands``); the CamShift glove tracker's settings
    (paper §3.1–3.2) and, in ``hands``, the markerless tracker's."""

    kind: str = TrackerKind.GLOVE
    hands: HandsConfig = field(default_factory=HandsConfig)
    glove: HsvRange = field(default_factory=HsvRange)
    hist_bins: int = 30
    min_area_px: int = 150
    search_margin_px: int = 24
    max_iterations: int = 10
    epsilon_px: float = 1.0

    def validate(self) -> None:
        require_choice("kind", self.kind, TrackerKind)
        if not 4 <= self.hist_bins <= 180:
            raise ValueError(f"hist_bins: expected 4..180, got {self.hist_bins}")
        if self.min_area_px < 1 or self.search_margin_px < 0 or self.max_iterations < 1:
            raise ValueError("min_area_px ≥ 1, search_margin_px ≥ 0, max_iterations ≥ 1 required")


@dataclass
class MarkerConfig:
    """Marker detector (paper §3.3): red palm marker, blue thumb-tip and index-tip markers."""

    palm: HsvRange = field(default_factory=lambda: HsvRange([(0, 8), (172, 179)], 110, 50))
    tips: HsvRange = field(default_factory=lambda: HsvRange([(98, 128)], 110, 40))
    min_area_px: int = 4
    min_depth_px: int = 3
    window_margin_px: int = 10
    max_depth_gap_m: float = 0.2
    tip_area_ratio: float = 0.49
    chirality_min_sin: float = 0.25
    palm_normal_radius_m: float = 0.035
    min_normal_px: int = 40
    #: a marker whose blob depth is within this of the palm plane takes its depth from the plane
    on_plane_m: float = 0.012

    def validate(self) -> None:
        if self.min_area_px < 1 or self.min_depth_px < 1 or self.min_normal_px < 3:
            raise ValueError("min_area_px, min_depth_px ≥ 1 and min_normal_px ≥ 3 required")
        if not 0 < self.tip_area_ratio <= 4:
            raise ValueError(f"tip_area_ratio: expected (0, 4], got {self.tip_area_ratio}")
        if not 0 <= self.chirality_min_sin < 1:
            raise ValueError("chirality_min_sin: expected [0, 1)")
        require_positive(self, "max_depth_gap_m", "palm_normal_radius_m", "on_plane_m")


@dataclass
class FilterConfig:
    """Marker filter (paper §4): ``pf`` particle filter, ``kf`` Kalman baseline, ``none`` raw.

    ``n_particles`` per marker and axis (see ``filter.ParticleFilter``); ``window_k`` frames
    in the eq. 19 likelihood; ``accel_noise_m_s2`` the CV model's white acceleration for
    palm, thumb, index (the tips move faster when pinching). Measurement noise: lateral
    ``sigma_lateral_m``; axial ``sigma_axial_m`` + ``sigma_axial_quadratic_m`` · (z/1 m − 0.4)²
    (the Kinect's axial model; values measured on the marker detector's output).
    """

    kind: str = "kf"
    n_particles: int = 150
    window_k: int = 1
    accel_noise_m_s2: tuple[float, float, float] = (3.0, 5.0, 5.0)
    initial_speed_m_s: float = 0.3
    sigma_lateral_m: float = 0.0004
    sigma_axial_m: float = 0.0010
    sigma_axial_quadratic_m: float = 0.0018
    sigma_bridge_m: float = 0.004
    resample_threshold: float = 0.5
    lost_after_s: float = 0.5
    reinit_distance_m: float = 0.05
    #: innovation gate (χ², 3 degrees of freedom; 0: none); Student-t ν of the PF's likelihood (0: Gaussian)
    gate_chi2: float = 16.3
    likelihood_dof: float = 4.0
    #: velocity time constant of a marker neither detected nor bridged (0: constant velocity)
    coast_tau_s: float = 0.5
    seed: int = 0

    def validate(self) -> None:
        if self.kind not in FILTER_KINDS:
            raise ValueError(f"kind: expected one of {FILTER_KINDS}, got {self.kind!r}")
        if not 10 <= self.n_particles <= 100_000:
            raise ValueError(f"n_particles: expected 10..100000, got {self.n_particles}")
        if not 1 <= self.window_k <= 30:
            raise ValueError(f"window_k: expected 1..30, got {self.window_k}")
        require_positive(self, "sigma_lateral_m", "sigma_axial_m", "sigma_bridge_m", "lost_after_s",
                          "reinit_distance_m")
        if len(self.accel_noise_m_s2) != 3 or not all(a > 0 for a in self.accel_noise_m_s2):
            raise ValueError(f"accel_noise_m_s2: expected 3 values > 0 (palm, thumb, index), "
                             f"got {self.accel_noise_m_s2}")
        if self.sigma_axial_quadratic_m < 0 or self.initial_speed_m_s < 0:
            raise ValueError("sigma_axial_quadratic_m and initial_speed_m_s must be ≥ 0")
        for name in ("gate_chi2", "likelihood_dof", "coast_tau_s"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: expected a finite value ≥ 0, got {value}")
        if not 0 < self.resample_threshold <= 1:
            raise ValueError(f"resample_threshold: expected (0, 1], got {self.resample_threshold}")


@dataclass
class PoseConfig:
    """Hand pose fusion (paper §4.3) and the hand model that bridges hidden markers, see ``pose``."""

    sigma_tip_m: float = 0.002
    sigma_palm_normal_rad: float = 0.06
    sigma_carry_rad: float = 0.15
    sigma_glove_m: float = 0.006
    bridge_speed_m_s: float = 1.0
    bridge_rotation_rate_rad_s: float = 1.0
    bridge_pinch_speed_m_s: float = 0.4

    def validate(self) -> None:
        require_positive(self, "sigma_tip_m", "sigma_palm_normal_rad", "sigma_carry_rad", "sigma_glove_m",
                          "bridge_speed_m_s", "bridge_rotation_rate_rad_s", "bridge_pinch_speed_m_s")


@dataclass
class GripperConfig:
    """Gripper command from the thumb–index distance with hysteresis (paper §6.1)."""

    close_below_m: float = 0.040
    open_above_m: float = 0.055

    def validate(self) -> None:
        if not 0 < self.close_below_m < self.open_above_m < 0.5:
            raise ValueError(f"expected 0 < close_below_m < open_above_m < 0.5, got "
                             f"{self.close_below_m}, {self.open_above_m}")


@dataclass
class StationConfig:
    """Everything the operator station needs; sections map to TOML tables."""

    robot: str = keys.DEFAULT_ROBOT
    camera: CameraConfig = field(default_factory=CameraConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    markers: MarkerConfig = field(default_factory=MarkerConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    pose: PoseConfig = field(default_factory=PoseConfig)
    gripper: GripperConfig = field(default_factory=GripperConfig)

    def validate(self) -> None:
        keys.check_robot_id(self.robot)


@dataclass
class ViewConfig:
    """Operator view settings (rates in Hz, times in s, lengths in m)."""

    max_fps: float = 15.0
    jpeg_quality: int = 80
    status_period_s: float = 0.1
    history_s: float = 10.0
    speed_window_s: float = 0.2
    link_timeout_s: float = 0.5
    depth_range_m: tuple[float, float] = (0.4, 2.0)
    axis_length_m: float = 0.06

    def validate(self) -> None:
        if not 0 < self.max_fps <= 60:
            raise ValueError("max_fps: must be in (0, 60]")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError("jpeg_quality: must be in 1..100")
        require_positive(self, "status_period_s", "history_s", "speed_window_s", "link_timeout_s", "axis_length_m")
        near, far = self.depth_range_m
        if not 0 <= near < far:
            raise ValueError("depth_range_m: expected [near, far] with 0 ≤ near < far")
