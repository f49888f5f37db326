"""Synthetic RGB-D source: the yellow glove rendered at a known pose with a Kinect-like
noise model and per-frame ground truth (DESIGN §5).

Glove model (hand frame of :mod:`operator_station.pose`, metres): a flat glove, palm
85 × 80 mm with the red palm marker (radius 10 mm) at the origin; index finger and thumb
whose tip markers (blue, radius 7 mm) sit at ``(0.095, ±a/2, 0)`` for aperture ``a``
(thumb at −y); the other three fingers curled. All markers lie in the palm plane, so the
hand frame of the markers is exactly the rendered one.

Sensor model: :mod:`operator_station.cameras.kinect_model` (the Kinect v1's depth noise over a
correlation window, 1/8-px disparity quantisation, fixed-pattern distortion, holes, IR shadow,
flying pixels, colour and depth half a frame apart, motion blur, specular highlights,
lighting changes), each effect with its source. The renderer draws the glove exactly (the
colour frame at its time, the depth frame at the depth camera's time, extrapolated from the
last two states it was given), then hands colour and depth to that model. Occlusion of
markers by the hand itself: a yellow finger patch 15 mm in front of the hidden marker. The
bare forearm comes out of the glove's cuff in one of the ColorChecker's two skin colours
(per seed): its hue lies next to the red palm marker's, the imposter a colour-marker detector
meets in practice.

Scenarios (seeded, functions of time, 30 fps): ``wave`` — free motion over the workspace
at 0.8–1.5 m with rotations and pinches; ``occlusion`` — gentler motion while one or two
markers are hidden for 0.2–1.0 s at a time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from operator_station.cameras import kinect_model
from operator_station.camera import project
from operator_station.config import CameraIntrinsics
from operator_station.pose import MARKER_NAMES, PALM
from operator_station.cameras.base import EndOfStream, Frame
from shared.geometry import matrix_from_rotation_vector, rotation_angle_rad, rotation_vector

FPS = 30.0

# --- glove geometry (hand frame, metres) -------------------------------------------------
TIP_X_M = 0.095
PALM_MARKER_RADIUS_M = 0.010
TIP_MARKER_RADIUS_M = 0.007
APERTURE_OPEN_M = 0.085
APERTURE_CLOSED_M = 0.020
OCCLUDER_OFFSET_M = 0.015
OCCLUDER_SCALE = 1.8
# faster than any hand moves or turns: successive states that far apart are a cut, not a motion
MAX_HAND_SPEED_M_S = 5.0
MAX_HAND_TURN_RATE_RAD_S = 15.0
_MARKER_RADII_M = (PALM_MARKER_RADIUS_M, TIP_MARKER_RADIUS_M, TIP_MARKER_RADIUS_M)

# BGR colours (albedo) of the glove and markers.
YELLOW = np.array([40.0, 200.0, 235.0])
RED = np.array([40.0, 40.0, 205.0])
BLUE = np.array([200.0, 90.0, 25.0])


@dataclass(frozen=True)
class GlovePalette:
    """BGR albedo of the glove, the palm marker and the tip markers (the defaults: yellow, red, blue)."""

    glove: tuple[float, float, float] = tuple(YELLOW)
    palm: tuple[float, float, float] = tuple(RED)
    tips: tuple[float, float, float] = tuple(BLUE)


#: skin of the forearm, one per seed: the ColorChecker's "dark skin" and "light skin" patches
#: (McCamy, Marcus & Davidson 1976; sRGB values of BabelColor), BGR. Its hue lies next to the red
#: marker's: an imposter for the palm threshold under warm light and noise.
SKIN = (np.array([68.0, 82.0, 115.0]), np.array([130.0, 150.0, 194.0]))


@dataclass
class GloveState:
    """What the operator does: palm position (m) and hand orientation in the console frame
    (``orientation`` rotates hand-frame vectors into it), thumb–index aperture (m)."""

    palm_position_m: np.ndarray
    orientation: np.ndarray
    aperture_m: float


@dataclass
class GloveTruth:
    """Ground truth of one rendered frame: the state, scenario time, the true 3D markers
    (rows palm, thumb, index), their true pixels, and per-marker visibility / occlusion."""

    state: GloveState
    t_s: float
    markers_m: np.ndarray
    pixels: np.ndarray
    visible: np.ndarray
    occluded: np.ndarray


def hand_markers(aperture_m: float) -> np.ndarray:
    """Marker centres in the hand frame (rows palm, thumb, index)."""
    return np.array([[0.0, 0.0, 0.0], [TIP_X_M, -aperture_m / 2, 0.0], [TIP_X_M, aperture_m / 2, 0.0]])


def glove_markers(state: GloveState) -> np.ndarray:
    """True 3D marker centres (console frame) of a glove state."""
    return np.asarray(state.palm_position_m) + hand_markers(state.aperture_m) @ np.asarray(state.orientation).T


def _disc(center, radius, n=20) -> np.ndarray:
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.column_stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)])


def _finger(base, tip, width, beyond=0.008, n=9) -> np.ndarray:
    """Outline of a finger from ``base`` to a rounded end ``beyond`` past ``tip`` (2D)."""
    base, tip = np.asarray(base, float), np.asarray(tip, float)
    d = (tip - base) / np.linalg.norm(tip - base)
    nrm = np.array([-d[1], d[0]])
    c = tip + (beyond - width / 2) * d
    ang = np.linspace(0.0, np.pi, n)
    cap = c + (width / 2) * (np.cos(ang)[:, None] * nrm + np.sin(ang)[:, None] * d)
    return np.vstack([base + (width / 2) * nrm, cap, base - (width / 2) * nrm])


_PALM_OUTLINE = np.array([[-0.045, -0.028], [-0.033, -0.040], [0.028, -0.040], [0.040, -0.028],
                          [0.040, 0.028], [0.028, 0.040], [-0.033, 0.040], [-0.045, 0.028]])
_CURLED = [_finger((0.030, yb), (xe, yb), 0.016) for yb, xe in ((0.003, 0.052), (-0.015, 0.050),
                                                                 (-0.031, 0.045))]


FOREARM_OUTLINE = np.array([[-0.040, -0.029], [-0.260, -0.034], [-0.260, 0.034], [-0.040, 0.029]])
"""The bare forearm out of the glove's cuff (hand frame; wrist breadth ≈ 58 mm, Pheasant 1996),
its surface ``FOREARM_LIFT_M`` behind the palm's."""
FOREARM_LIFT_M = -0.005


def glove_outline(aperture_m: float) -> list[np.ndarray]:
    """2D polygons (hand-frame x, y) of the yellow glove: palm, curled fingers, index, thumb."""
    half = aperture_m / 2
    return [_PALM_OUTLINE, *_CURLED,
            _finger((0.030, 0.022), (TIP_X_M, half), 0.018),
            _finger((-0.010, -0.034), (TIP_X_M, -half), 0.020)]


def _min_jerk(s: np.ndarray | float) -> np.ndarray | float:
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


NEUTRAL_ORIENTATION = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""Fingers up (hand x = −y of the camera), marked face towards the camera (hand z = −z)."""


class _Sines:
    """Sum of sinusoids per axis: bounded by ``amplitude`` and smooth (seeded)."""

    def __init__(self, rng: np.random.Generator, amplitude, f_lo: float, f_hi: float, n: int = 3) -> None:
        amplitude = np.asarray(amplitude, dtype=float)
        w = rng.uniform(0.3, 1.0, (amplitude.size, n))
        self.amp = w / w.sum(axis=1, keepdims=True) * amplitude[:, None]
        self.freq = rng.uniform(f_lo, f_hi, (amplitude.size, n))
        self.phase = rng.uniform(0, 2 * np.pi, (amplitude.size, n))

    def __call__(self, t: float) -> np.ndarray:
        return (self.amp * np.sin(2 * np.pi * self.freq * t + self.phase)).sum(axis=1)


class Scenario:
    """A seeded operator motion: ``state(t_s)`` and ``occluded(t_s)`` for t ≥ 0.

    Position: centre + sums of sinusoids; orientation: neutral · exp(rotation vector in the
    hand frame, sums of sinusoids); aperture: open with a slow wobble, minimum-jerk pinches.
    """

    duration_s = 30.0
    horizon_s = 3600.0

    def __init__(self, seed: int, *, center_m, amplitude_m, f_hi_hz: float, angles_deg,
                 pinch_every_s: tuple[float, float], occlusions: bool) -> None:
        rng = np.random.default_rng(seed)
        self.center = np.asarray(center_m, dtype=float)
        self.position = _Sines(rng, amplitude_m, 0.03, f_hi_hz)
        self.rotation = _Sines(rng, np.radians(angles_deg), 0.03, f_hi_hz * 0.8)
        self.wobble = _Sines(rng, [0.006], 0.1, 0.4, n=2)
        starts, t = [], rng.uniform(1.0, 3.0)
        while t < self.horizon_s:
            close_s, hold_s, open_s = rng.uniform(0.2, 0.35), rng.uniform(0.6, 2.0), rng.uniform(0.2, 0.35)
            starts.append((t, close_s, hold_s, open_s))
            t += close_s + hold_s + open_s + rng.uniform(*pinch_every_s)
        self.pinches = np.array(starts)
        events, t = [], rng.uniform(0.8, 1.5)
        while occlusions and t < self.horizon_s:
            hidden = rng.choice(3, size=1 if rng.random() < 0.7 else 2, replace=False)
            length = rng.uniform(0.2, 1.0)
            events.append((t, t + length, sum(1 << int(h) for h in hidden)))
            t += length + rng.uniform(0.8, 1.8)
        self.occlusions = np.array(events).reshape(-1, 3)

    def aperture(self, t: float) -> float:
        a = APERTURE_OPEN_M + float(self.wobble(t)[0])
        k = int(np.searchsorted(self.pinches[:, 0], t, side="right")) - 1
        if k >= 0:
            t0, c, h, o = self.pinches[k]
            closing = _min_jerk((t - t0) / c) - _min_jerk((t - t0 - c - h) / o)
            a += (APERTURE_CLOSED_M - a) * closing
        return a

    def state(self, t: float) -> GloveState:
        R = NEUTRAL_ORIENTATION @ matrix_from_rotation_vector(self.rotation(t))
        return GloveState(self.center + self.position(t), R, self.aperture(t))

    def occluded(self, t: float) -> frozenset[str]:
        k = int(np.searchsorted(self.occlusions[:, 0], t, side="right")) - 1 if len(self.occlusions) else -1
        if k < 0 or t >= self.occlusions[k, 1]:
            return frozenset()
        bits = int(self.occlusions[k, 2])
        return frozenset(name for i, name in enumerate(MARKER_NAMES) if bits >> i & 1)

    def occlusion_events(self, until_s: float) -> list[tuple[float, float, frozenset[str]]]:
        """(start_s, end_s, hidden marker names) of the occlusions starting before ``until_s``."""
        return [(s, e, frozenset(n for i, n in enumerate(MARKER_NAMES) if int(b) >> i & 1))
                for s, e, b in self.occlusions if s < until_s]


def wave(seed: int) -> Scenario:
    """Free motion over the workspace (z 0.83–1.47 m, ±0.22 m across, ±0.13 m up-down,
    rotations up to ±40°/±30°/±35° about hand x/y/z) with a pinch every 2–4 s."""
    return Scenario(seed, center_m=(0.0, 0.02, 1.15), amplitude_m=(0.22, 0.13, 0.32), f_hi_hz=0.22,
                    angles_deg=(40, 30, 35), pinch_every_s=(2.0, 4.0), occlusions=False)


def occlusion(seed: int) -> Scenario:
    """Gentler motion (z 0.9–1.4 m) while one (70 %) or two markers are hidden for
    0.2–1.0 s, every 0.8–1.8 s; a pinch every 4–7 s."""
    return Scenario(seed, center_m=(0.0, 0.02, 1.15), amplitude_m=(0.15, 0.09, 0.22), f_hi_hz=0.15,
                    angles_deg=(25, 20, 25), pinch_every_s=(4.0, 7.0), occlusions=True)


SCENARIOS: dict[str, Callable[[int], Scenario]] = {"wave": wave, "occlusion": occlusion}


def _background(rng: np.random.Generator, intr: CameraIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """A static room: wall at 3 m, the operator's torso at 1.9 m, a red and a blue object
    near the image borders (distractors for the colour thresholds)."""
    h, w = intr.height, intr.width
    color = np.empty((h, w, 3), np.float32)
    color[:] = (150, 165, 182)
    color *= np.linspace(1.1, 0.8, h, dtype=np.float32)[:, None, None]
    small = rng.normal(0, 14, (h // 40, w // 40, 1)) + rng.normal(0, 4, (h // 40, w // 40, 3))
    color += cv2.resize(small.astype(np.float32), (w, h), interpolation=cv2.INTER_CUBIC)
    depth = np.full((h, w), 3.0, np.float32)
    torso = cv2.ellipse2Poly((w // 2, h + 60), (210, 260), 0, 0, 360, 5)
    regions = [(torso, (72, 88, 80), 1.9), (np.array([[30, 140], [95, 140], [95, 330], [30, 330]]), (35, 35, 185), 2.8),
               (np.array([[555, 300], [625, 300], [615, 430], [565, 430]]), (185, 95, 30), 2.6)]
    for poly, bgr, z in regions:
        mask = np.zeros((h, w), np.uint8)
        cv2.fillPoly(mask, [poly.astype(np.int32)], 255)
        color[mask > 0] = bgr
        depth[mask > 0] = z
    color = cv2.GaussianBlur(color, (3, 3), 0.8)
    return np.clip(color, 0, 255).astype(np.uint8), depth


def _fill(image: np.ndarray, polygons: list[np.ndarray], value, line_type: int) -> None:
    """Fill each convex polygon (pixel coordinates × 16) on its own: their union, not the
    even-odd combination ``cv2.fillPoly`` makes of overlapping contours."""
    value = np.asarray(value, dtype=float).tolist() if np.ndim(value) else value
    for poly in polygons:
        cv2.fillConvexPoly(image, poly, value, lineType=line_type, shift=4)


class GloveRenderer:
    """Renders a :class:`GloveState` into a Kinect-like :class:`Frame` (≤ 15 ms).

    Successive :meth:`render` calls are successive frames of one camera: the glove's motion
    between the last two states (up to 0.1 s apart) gives the depth frame's state
    ``depth_offset_s`` away (one offset per camera, kinect_model) and the colour image's
    motion blur. ``depth_offset_s`` is fixed per seed, within ±half a frame.
    """

    def __init__(self, intrinsics: CameraIntrinsics | None = None, seed: int = 0,
                 palette: GlovePalette = GlovePalette()) -> None:
        self.intr = intrinsics or CameraIntrinsics()
        self.palette = tuple(np.array(c) for c in (palette.glove, palette.palm, palette.tips))
        self.rng = np.random.default_rng(seed)
        self.background_bgr, self.background_depth_m = _background(self.rng, self.intr)
        cv2.setRNGSeed(int(seed))
        self.depth_sensor = kinect_model.DepthSensor(self.intr, self.rng, self.background_depth_m)
        self.colour_sensor = kinect_model.ColourSensor(self.intr, self.rng)
        self.depth_offset_s = float(self.rng.uniform(-1.0, 1.0) * kinect_model.MAX_DEPTH_OFFSET_S)
        self.skin = SKIN[int(self.rng.integers(len(SKIN)))]
        self._previous: tuple[float, GloveState] | None = None
        rays_u = (np.arange(self.intr.width, dtype=np.float32) - self.intr.cx) / self.intr.fx
        rays_v = (np.arange(self.intr.height, dtype=np.float32) - self.intr.cy) / self.intr.fy
        self._rays = (rays_u, rays_v)

    def lighting(self, t_s: float) -> np.ndarray:
        """Per-channel (B, G, R) gain of the scene's light at time ``t_s``."""
        return self.colour_sensor.lighting(t_s)

    def render(self, state: GloveState, t_s: float, index: int, occluded=frozenset()) -> Frame:
        intr = self.intr
        motion = self._motion(state, t_s)
        depth_state = _moved(state, motion, self.depth_offset_s)
        velocity_px = np.zeros(2) if motion is None else (
            project(np.asarray(state.palm_position_m), intr) - project(np.asarray(motion[1].palm_position_m), intr)
        ) / motion[0]
        hidden = np.array([name in occluded for name in MARKER_NAMES])
        markers = glove_markers(state)
        facing = float(np.asarray(state.orientation)[:, 2] @ np.asarray(state.palm_position_m)) < 0.0
        pixels = project(markers, intr)
        color = self.background_bgr.copy()
        depth = self.background_depth_m.copy()
        blur_px = int(math.ceil(kinect_model.motion_blur_length_px(velocity_px) / 2)) + 2
        bbox = self._bbox(state, blur_px, blur_px)
        if bbox is not None:
            self._draw_colour(color, bbox, state, hidden, facing, velocity_px)
        self.colour_sensor.expose(color, t_s)
        bbox = self._bbox(depth_state, 3, 3)
        if bbox is not None:
            bbox = self._draw_depth(depth, bbox, depth_state, hidden)
        depth = self.depth_sensor.measure(depth, bbox)
        in_front = np.all(markers[:, 2] > 0.2)
        in_image = ((pixels[:, 0] >= 0) & (pixels[:, 0] < intr.width) & (pixels[:, 1] >= 0)
                    & (pixels[:, 1] < intr.height) & in_front)
        truth = GloveTruth(state=state, t_s=t_s, markers_m=markers, pixels=pixels,
                           visible=in_image & facing & ~hidden, occluded=hidden)
        return Frame(index=index, t_capture_s=t_s, color_bgr=color, depth_m=depth, truth=truth)

    def _motion(self, state: GloveState, t_s: float) -> tuple[float, GloveState] | None:
        """(interval s, previous state) if the previous frame is recent and the glove moved no
        faster than a hand can (else a cut: None); remembers this one."""
        previous, self._previous = self._previous, (t_s, state)
        if previous is None or not 0.0 < t_s - previous[0] <= 0.1:
            return None
        interval = t_s - previous[0]
        step_m = np.linalg.norm(np.asarray(state.palm_position_m) - np.asarray(previous[1].palm_position_m))
        turn_rad = rotation_angle_rad(np.asarray(state.orientation), np.asarray(previous[1].orientation))
        plausible = step_m <= MAX_HAND_SPEED_M_S * interval and turn_rad <= MAX_HAND_TURN_RATE_RAD_S * interval
        return (interval, previous[1]) if plausible else None

    def _shadow_px(self, z_m: float, bbox) -> int:
        x0, y0, x1, y1 = bbox
        behind = self.background_depth_m[y0:y1:4, x0:x1:4]
        return kinect_model.shadow_px(z_m, float(np.median(behind)), self.intr.fx)

    def _bbox(self, state: GloveState, margin_px: int, left_px: int) -> tuple[int, int, int, int] | None:
        """Pixel box (x0, y0, x1, y1) of the glove with margins, or None if not in view."""
        R, p = np.asarray(state.orientation), np.asarray(state.palm_position_m)
        all_2d = np.vstack([*glove_outline(state.aperture_m), FOREARM_OUTLINE])
        pts3 = p + np.column_stack([all_2d, np.zeros(len(all_2d))]) @ R.T
        if not np.all(pts3[:, 2] > 0.2):
            return None
        px = project(pts3, self.intr)
        x0 = int(max(0, math.floor(px[:, 0].min()) - margin_px - left_px))
        x1 = int(min(self.intr.width, math.ceil(px[:, 0].max()) + margin_px + 1))
        y0 = int(max(0, math.floor(px[:, 1].min()) - margin_px))
        y1 = int(min(self.intr.height, math.ceil(px[:, 1].max()) + margin_px + 1))
        return (x0, y0, x1, y1) if x1 - x0 > 2 and y1 - y0 > 2 else None

    def _to_px(self, state: GloveState, polys_2d, offset_px, lift_m=0.0) -> list[np.ndarray]:
        R, p = np.asarray(state.orientation), np.asarray(state.palm_position_m)
        out = []
        for poly in polys_2d:
            pts = p + lift_m * R[:, 2] + np.column_stack([poly, np.zeros(len(poly))]) @ R.T
            px = project(pts, self.intr) - offset_px
            out.append(np.round(px * 16).astype(np.int32))
        return out

    @staticmethod
    def _occluders(state: GloveState, hidden: np.ndarray) -> list[np.ndarray]:
        return [_disc(m[:2], r * OCCLUDER_SCALE) for m, r, h in
                zip(hand_markers(state.aperture_m), _MARKER_RADII_M, hidden) if h]

    def _draw_colour(self, color, bbox, state: GloveState, hidden, facing: bool, velocity_px) -> None:
        """The glove, its markers (the unhidden ones, if facing) and occluders into ``color``,
        shaded, specular, anti-aliased, demosaiced and smeared by the motion."""
        x0, y0, x1, y1 = bbox
        R, p = np.asarray(state.orientation), np.asarray(state.palm_position_m)
        diffuse, specular = kinect_model.reflected_gain(R[:, 2], p)
        highlight = 255.0 * specular
        glove, palm, tips = self.palette
        roi = color[y0:y1, x0:x1]
        off = np.array([x0, y0], dtype=float)
        _fill(roi, self._to_px(state, [FOREARM_OUTLINE], off, FOREARM_LIFT_M), self.skin * diffuse + highlight,
              cv2.LINE_AA)
        _fill(roi, self._to_px(state, glove_outline(state.aperture_m), off), glove * diffuse + highlight,
              cv2.LINE_AA)
        if facing:
            discs = [_disc(m[:2], r) for m, r in zip(hand_markers(state.aperture_m), _MARKER_RADII_M)]
            for i, poly in enumerate(self._to_px(state, discs, off)):
                if not hidden[i]:
                    _fill(roi, [poly], (palm if i == PALM else tips) * diffuse + highlight, cv2.LINE_AA)
            _fill(roi, self._to_px(state, self._occluders(state, hidden), off, OCCLUDER_OFFSET_M),
                  glove * diffuse * 0.95 + highlight, cv2.LINE_AA)
        roi[:] = cv2.GaussianBlur(roi, (3, 3), 0.7)
        kinect_model.motion_blur(roi, velocity_px)

    def _draw_depth(self, depth, bbox, state: GloveState, hidden) -> tuple[int, int, int, int]:
        """The glove's exact depth (palm plane, occluders in front) into ``depth``, with the
        geometry's artefacts: flying pixels and holes at its edges, grazing holes, IR shadow.
        Returns the box it changed."""
        x0, y0, x1, y1 = bbox
        R, p = np.asarray(state.orientation), np.asarray(state.palm_position_m)
        n = R[:, 2]
        shadow_px = self._shadow_px(float(p[2]), bbox)
        x0 = max(0, x0 - shadow_px)
        off = np.array([x0, y0], dtype=float)
        h, w = y1 - y0, x1 - x0
        mask = np.zeros((h, w), np.uint8)
        _fill(mask, self._to_px(state, glove_outline(state.aperture_m), off), 1, cv2.LINE_8)
        arm_mask = np.zeros((h, w), np.uint8)
        _fill(arm_mask, self._to_px(state, [FOREARM_OUTLINE], off, FOREARM_LIFT_M), 1, cv2.LINE_8)
        arm_mask &= 1 - mask
        occl_mask = np.zeros((h, w), np.uint8)
        _fill(occl_mask, self._to_px(state, self._occluders(state, hidden), off, OCCLUDER_OFFSET_M), 1, cv2.LINE_8)
        ru, rv = self._rays
        n_dot_r = (n[0] * ru[None, x0:x1] + n[1] * rv[y0:y1, None] + n[2]).astype(np.float32)
        d = float(n @ p)
        with np.errstate(divide="ignore", invalid="ignore"):
            plane = d / n_dot_r
            lifted = (d + OCCLUDER_OFFSET_M) / n_dot_r
            arm = (d + FOREARM_LIFT_M) / n_dot_r
        ray_norm = np.sqrt(ru[None, x0:x1] ** 2 + rv[y0:y1, None] ** 2 + 1.0)
        grazing = np.abs(n_dot_r) < kinect_model.GRAZING_COS * ray_norm
        bg = depth[y0:y1, x0:x1]
        z = np.where(occl_mask > 0, lifted, np.where(mask > 0, plane, np.where(arm_mask > 0, arm, bg)))
        fg = (mask | occl_mask | arm_mask) > 0
        # depth edges (silhouette, occluder outline): flying pixels (mixed depth) and holes
        fg8 = fg.astype(np.uint8)
        occl_ring = (cv2.dilate(occl_mask, None) > 0) & (cv2.erode(occl_mask, None) == 0)
        ring = (cv2.dilate(fg8, None) > 0) & (cv2.erode(fg8, None) == 0) | occl_ring
        draw = self.rng.random(ring.shape, dtype=np.float32)
        fly = ring & (draw < kinect_model.FLYING_P)
        near = np.where(occl_ring, lifted, plane)
        far = np.where(occl_ring & (mask > 0), plane, bg)
        z = np.where(fly, near + self.rng.random(ring.shape, dtype=np.float32) * (far - near), z)
        holes = (ring & (draw >= kinect_model.FLYING_P) & (draw < kinect_model.FLYING_P + kinect_model.EDGE_HOLE_P)) \
            | (fg & grazing)
        # projector shadow: the background just left of the glove sees no projected pattern
        if shadow_px > 0:
            kernel = np.ones((1, shadow_px + 1), np.uint8)
            reach = cv2.dilate(fg8, kernel, anchor=(0, 0))
            holes |= (reach > 0) & ~fg & ~fly
        z[holes] = np.nan
        depth[y0:y1, x0:x1] = z
        return x0, y0, x1, y1


def _moved(state: GloveState, motion: tuple[float, GloveState] | None, dt_s: float) -> GloveState:
    """``state`` carried ``dt_s`` on (or back) at the rate it changed since the previous state."""
    if motion is None or dt_s == 0.0:
        return state
    interval, previous = motion
    s = dt_s / interval
    R, R_prev = np.asarray(state.orientation), np.asarray(previous.orientation)
    turn = matrix_from_rotation_vector(s * rotation_vector(R_prev.T @ R))
    p = np.asarray(state.palm_position_m)
    return GloveState(p + s * (p - np.asarray(previous.palm_position_m)), R @ turn,
                      max(0.0, state.aperture_m + s * (state.aperture_m - previous.aperture_m)))


class SyntheticSource:
    """Frames of a scenario at 30 fps with ground truth (``Frame.truth``).

    ``pose_input(t_s) -> GloveState`` (e.g. a simulated operator) replaces the scenario's
    motion; ``palette`` colours the glove and its markers; the scenario still decides occlusions. ``t_capture_s`` is the UNIX time at which a
    real-time frame is delivered, else ``t0_s + t_s`` with ``t0_s`` the UNIX time at start unless
    given. ``realtime`` paces frames at 30 fps and, like a camera, drops the frames a slow reader
    missed (``dropped`` counts them; ``Frame.index`` skips them).
    The stream ends after ``duration_s`` (default: the scenario's 30 s, or never with a
    ``pose_input``).
    """

    def __init__(self, scenario: str = "wave", seed: int = 0, intrinsics: CameraIntrinsics | None = None,
                 realtime: bool = False, duration_s: float | None = None,
                 pose_input: Callable[[float], GloveState] | None = None, t0_s: float | None = None,
                 palette: GlovePalette = GlovePalette()) -> None:
        if scenario not in SCENARIOS:
            raise ValueError(f"unknown scenario {scenario!r}; scenarios: {', '.join(SCENARIOS)}")
        self.name = scenario
        self.scenario = SCENARIOS[scenario](seed)
        self.renderer = GloveRenderer(intrinsics, seed, palette)
        self.pose_input = pose_input
        self.realtime = realtime
        if duration_s is None:
            duration_s = math.inf if pose_input is not None else self.scenario.duration_s
        self.duration_s = duration_s
        self.t0_s = time.time() if t0_s is None else t0_s
        self._wall0 = time.monotonic()
        self.index = 0
        self.dropped = 0

    def read(self) -> Frame:
        if self.realtime:
            # a camera runs at 30 Hz whether or not it is read: a reader that fell behind gets the
            # newest frame, the ones in between are dropped (as libfreenect's newest-frame buffers do)
            due = int((time.monotonic() - self._wall0) * FPS)
            if due > self.index:
                self.dropped += due - self.index
                self.index = due
        t_s = self.index / FPS
        if t_s >= self.duration_s:
            raise EndOfStream(f"synthetic:{self.name}: end of the {self.duration_s:g} s scenario")
        if self.realtime:
            delay = self._wall0 + t_s - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        state = self.pose_input(t_s) if self.pose_input is not None else self.scenario.state(t_s)
        frame = self.renderer.render(state, t_s, self.index, self.scenario.occluded(t_s))
        # In real time the frame is stamped when it is delivered, as a camera driver stamps it
        # (the rendering stands for the exposure and transfer); otherwise on the scenario clock.
        frame.t_capture_s = time.time() if self.realtime else self.t0_s + t_s
        self.index += 1
        return frame

    def close(self) -> None:
        pass

