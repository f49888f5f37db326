"""The markerless tracker's per-frame chain (the package docstring says what it does)."""

from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path

import numpy as np

from operator_station.cameras.base import Frame
from operator_station.config import StationConfig
from operator_station.estimate import HandEstimate
from operator_station.filter import make_filter
from operator_station.pose import GripperHysteresis
from operator_station.trackers.hands.landmarker import Landmarker, mediapipe_problem
from operator_station.trackers.hands.model import MODEL_PATH, model_problem
from operator_station.trackers.hands.palm import pose_from_depth, pose_from_pnp
from shared.geometry import quat_from_matrix

STAGES = ("landmarks", "pose", "filter")


def model_path(config: StationConfig) -> Path:
    """The ``.task`` bundle the configuration names (``[tracker.hands] model``; empty: the installed one)."""
    return Path(config.tracker.hands.model) if config.tracker.hands.model else MODEL_PATH


def hands_problem(config: StationConfig) -> str | None:
    """Why the hands tracker cannot run with ``config`` (MediaPipe missing, no usable model), or None."""
    return mediapipe_problem() or model_problem(model_path(config))


class HandsTracker:
    """MediaPipe landmarks → palm pose → marker filter → pinch gripper, per frame."""

    stages = STAGES

    def __init__(self, config: StationConfig) -> None:
        self.config = config
        self.hands = config.tracker.hands
        self.intr = config.camera.color
        self.landmarker = Landmarker(self.hands, model_path(config))
        # the filter's measurement noise is the landmarks' (config.tracker.hands), not the Kinect's; and no
        # innovation gate: MediaPipe reports the hand or nothing, there is no stray blob to reject, and a
        # gated jump would hold the old place while tracking (a jump is the hand, or a new hand)
        self.filter = make_filter(dataclasses.replace(
            config.filter, sigma_lateral_m=self.hands.sigma_lateral_m, sigma_axial_m=self.hands.sigma_axial_m,
            sigma_axial_quadratic_m=0.0, gate_chi2=0.0))
        self.gripper = GripperHysteresis(dataclasses.replace(
            config.gripper, close_below_m=self.hands.pinch_close_below, open_above_m=self.hands.pinch_open_above))
        self.markers_m = np.zeros((3, 3))  # the last tracked estimate: what is reported
        self.R = np.eye(3)
        self.aperture_m = 0.0

    def track(self, frame: Frame) -> HandEstimate:
        t0 = time.perf_counter()
        landmarks = self.landmarker.detect(frame.color_bgr, frame.t_capture_s)
        t1 = time.perf_counter()
        pose = None
        if landmarks is not None:
            pose = pose_from_depth(landmarks.image_px, landmarks.world_m, frame.depth_m, self.intr,
                                   self.hands.depth_window_px, self.hands.max_depth_gap_m, self.hands.min_depth_points)
            if pose is None:
                pose = pose_from_pnp(landmarks.image_px, landmarks.world_m, self.intr, self.hands.hand_scale)
        t2 = time.perf_counter()
        seen = np.full(3, pose is not None)
        z = pose.markers_m if pose is not None else np.full((3, 3), np.nan)
        est = self.filter.update(frame.t_capture_s, z, seen)
        tracking = pose is not None and est.tracking and bool(np.all(np.isfinite(est.positions_m)))
        if tracking:
            self.markers_m, self.R, self.aperture_m = est.positions_m.copy(), pose.R, pose.aperture_m
        closed = self.gripper.update(pose.pinch if tracking else math.nan)
        t3 = time.perf_counter()
        estimate = self._estimate(frame.index, frame.t_capture_s, tracking, closed, seen,
                                  None if landmarks is None else landmarks.image_px)
        estimate.timings_s.update(zip(STAGES, (t1 - t0, t2 - t1, t3 - t2)))
        return estimate

    def held(self, index: int, t_capture_s: float) -> HandEstimate:
        """Not tracking, the last pose held (for a frame that cannot be used)."""
        return self._estimate(index, t_capture_s, False, self.gripper.closed, np.zeros(3, bool), None)

    def _estimate(self, index: int, t_capture_s: float, tracking: bool, closed: bool, seen: np.ndarray,
                  landmarks_px: np.ndarray | None) -> HandEstimate:
        return HandEstimate(
            frame=index, t_capture_s=float(t_capture_s), tracking=tracking, markers_m=self.markers_m.copy(),
            position_m=self.markers_m[0].copy(), R=self.R.copy(), orientation_wxyz=quat_from_matrix(self.R),
            grip_closed=closed, aperture_m=self.aperture_m, detected=seen.copy(), landmarks_px=landmarks_px)

    def close(self) -> None:
        self.landmarker.close()
