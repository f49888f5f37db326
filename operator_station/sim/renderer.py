"""Rendering the glove into a Kinect-like RGB-D frame with ground truth.

Sensor model: :mod:`operator_station.sim.kinect_model` (the Kinect v1's depth noise over a
correlation window, 1/8-px disparity quantisation, fixed-pattern distortion, holes, IR shadow,
flying pixels, colour and depth half a frame apart, motion blur, specular highlights,
lighting changes), each effect with its source. The renderer draws the glove
(:mod:`operator_station.sim.glove`) exactly (the colour frame at its time, the depth frame at
the depth camera's time, extrapolated from the last two states it was given), then hands colour
and depth to that model.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from operator_station.camera import project
from operator_station.cameras.base import Frame
from operator_station.cameras.truth import GloveState, GloveTruth
from operator_station.config import CameraIntrinsics
from operator_station.pose import MARKER_NAMES, PALM
from operator_station.sim import kinect_model
from operator_station.sim.glove import (BLUE, FOREARM_LIFT_M, FOREARM_OUTLINE, MARKER_RADII_M, OCCLUDER_OFFSET_M,
                                        OCCLUDER_SCALE, RED, SKIN, YELLOW, disc, glove_markers, glove_outline,
                                        hand_markers)
from shared.geometry import matrix_from_rotation_vector, rotation_angle_rad, rotation_vector

# faster than any hand moves or turns: successive states that far apart are a cut, not a motion
MAX_HAND_SPEED_M_S = 5.0
MAX_HAND_TURN_RATE_RAD_S = 15.0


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

    def __init__(self, intrinsics: CameraIntrinsics | None = None, seed: int = 0) -> None:
        self.intr = intrinsics or CameraIntrinsics()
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
        return [disc(m[:2], r * OCCLUDER_SCALE) for m, r, h in
                zip(hand_markers(state.aperture_m), MARKER_RADII_M, hidden) if h]

    def _draw_colour(self, color, bbox, state: GloveState, hidden, facing: bool, velocity_px) -> None:
        """The glove, its markers (the unhidden ones, if facing) and occluders into ``color``,
        shaded, specular, anti-aliased, demosaiced and smeared by the motion."""
        x0, y0, x1, y1 = bbox
        R, p = np.asarray(state.orientation), np.asarray(state.palm_position_m)
        diffuse, specular = kinect_model.reflected_gain(R[:, 2], p)
        highlight = 255.0 * specular
        roi = color[y0:y1, x0:x1]
        off = np.array([x0, y0], dtype=float)
        _fill(roi, self._to_px(state, [FOREARM_OUTLINE], off, FOREARM_LIFT_M), self.skin * diffuse + highlight,
              cv2.LINE_AA)
        _fill(roi, self._to_px(state, glove_outline(state.aperture_m), off), YELLOW * diffuse + highlight,
              cv2.LINE_AA)
        if facing:
            discs = [disc(m[:2], r) for m, r in zip(hand_markers(state.aperture_m), MARKER_RADII_M)]
            for i, poly in enumerate(self._to_px(state, discs, off)):
                if not hidden[i]:
                    _fill(roi, [poly], (RED if i == PALM else BLUE) * diffuse + highlight, cv2.LINE_AA)
            _fill(roi, self._to_px(state, self._occluders(state, hidden), off, OCCLUDER_OFFSET_M),
                  YELLOW * diffuse * 0.95 + highlight, cv2.LINE_AA)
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
