"""The paper's tracker: the glove by CamShift, its three markers, the marker filter and the pose.

``GloveTracker(config).track(frame) -> HandEstimate`` on a frame that
:func:`operator_station.estimate.check_frame` accepted: CamShift (§3.1–3.2,
``operator_station.tracker``) → markers (§3.3, ``operator_station.markers``) → marker filter
(§4, ``operator_station.filter``) with the hand model bridging hidden markers → hand pose and
gripper (§4.3, ``operator_station.pose``). A frame without the glove or without depth gives
``tracking = False`` once the markers have been missing for ``filter.lost_after_s``; while not
tracking, the last pose is held (identity at the origin before the first one).
"""

from __future__ import annotations

import math
import time

import numpy as np

from operator_station.camera import project
from operator_station.cameras.base import Frame
from operator_station.config import StationConfig
from operator_station.estimate import HandEstimate
from operator_station.filter import make_filter
from operator_station.markers import MarkerDetector, MarkerMeasurement
from operator_station.pose import INDEX, THUMB, GripperHysteresis, HandModel, aperture, hand_pose
from operator_station.tracker import CamShiftTracker, RotatedRect
from shared.geometry import quat_from_matrix

STAGES = ("tracker", "markers", "filter", "pose")


class GloveTracker:
    """CamShift tracker → marker detector → marker filter → hand pose → gripper, per frame."""

    stages = STAGES

    def __init__(self, config: StationConfig) -> None:
        self.config = config
        self.intr = config.camera.color
        self.tracker = CamShiftTracker(config.tracker)
        self.detector = MarkerDetector(config.markers, config.tracker.glove, self.intr)
        self.filter = make_filter(config.filter)
        self.gripper = GripperHysteresis(config.gripper)
        self.hand_model = HandModel(config.pose)
        self.markers_m = np.zeros((3, 3))  # last tracked estimate: what is reported
        self.R = np.eye(3)
        self._filtered: np.ndarray | None = None  # the filter's latest estimate, tracked or not
        self._R_filtered = np.eye(3)
        self._lost = np.ones(3, bool)

    def track(self, frame: Frame) -> HandEstimate:
        t0 = time.perf_counter()
        window = self.tracker.update(frame)
        t1 = time.perf_counter()
        measurement = self.detector.detect(frame, window, self._predicted_px())
        t2 = time.perf_counter()
        z = measurement.positions_m.copy()
        accepted = self.filter.gate(frame.t_capture_s, z, measurement.valid)
        bridged = self.hand_model.complete(frame.t_capture_s, z, accepted, measurement.palm_normal,
                                           measurement.glove_m)
        est = self.filter.update(frame.t_capture_s, z, accepted, bridged)
        t3 = time.perf_counter()
        self._filtered = est.positions_m if np.all(np.isfinite(est.positions_m)) else None
        self._lost = est.lost
        if self._filtered is not None:
            try:
                _, self._R_filtered = hand_pose(self._filtered, measurement.palm_normal, self._R_filtered,
                                                self.config.pose)
            except ValueError:  # degenerate marker triangle: keep the last orientation
                pass
            self.hand_model.observe(frame.t_capture_s, self._filtered, self._R_filtered, accepted,
                                    measurement.glove_m)
            if est.tracking:
                self.markers_m, self.R = self._filtered, self._R_filtered
        opening = aperture(self.markers_m)
        # the gripper changes only on a measured aperture: thumb and index detected this frame (a
        # glove leaving the view is bridged and predicted for lost_after_s; that is no pinch)
        measured = est.tracking and bool(est.detected[THUMB] and est.detected[INDEX])
        closed = self.gripper.update(opening if measured else math.nan)
        t4 = time.perf_counter()
        timings = dict(zip(STAGES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)))
        return self._estimate(frame.index, frame.t_capture_s, est.tracking, closed, opening, measurement,
                              window.box if window.found else None, timings)

    def held(self, index: int, t_capture_s: float) -> HandEstimate:
        """Not tracking, the last pose held (for a frame that cannot be used)."""
        return self._estimate(index, t_capture_s, False, self.gripper.closed, aperture(self.markers_m),
                              MarkerMeasurement.empty(), None, {})

    def close(self) -> None:
        """Nothing to release: the glove's stages hold no resources."""

    def _predicted_px(self) -> np.ndarray | None:
        """Pixels where the filter expects the markers (for the detector's continuity); NaN
        for lost markers, whose prediction is no guide."""
        if self._filtered is None:
            return None
        px = project(self._filtered, self.intr)
        px[self._lost] = np.nan
        return px

    def _estimate(self, index: int, t_capture_s: float, tracking: bool, closed: bool, opening: float,
                  measurement: MarkerMeasurement, box: RotatedRect | None, timings) -> HandEstimate:
        return HandEstimate(
            frame=index, t_capture_s=float(t_capture_s), tracking=tracking,
            markers_m=self.markers_m.copy(), position_m=self.markers_m[0].copy(), R=self.R.copy(),
            orientation_wxyz=quat_from_matrix(self.R), grip_closed=closed, aperture_m=opening,
            detected=measurement.valid.copy(), camshift_box=box, marker_pixels=measurement.pixels.copy(),
            timings_s=timings)
