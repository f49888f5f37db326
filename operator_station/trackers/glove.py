"""The paper's tracker: the glove by CamShift, its three markers, the marker filter and the pose.

``GloveTracker(config).track(frame) -> HandEstimate`` on a frame that
:func:`operator_station.estimate.check_frame` accepted, one pass of each stage, each taking the
value the one before returned: CamShift (§3.1–3.2, ``operator_station.tracker``) → the glove's
window → markers (§3.3, ``operator_station.markers``) → a ``MarkerMeasurement`` → the filter stage
(§4, ``filter.GloveFilter``: gate, the hand model bridging hidden markers, the marker filter) →
``FilteredMarkers`` → the pose stage (§4.3, ``pose.GlovePose``: hand pose and gripper) → a
``HandPose``. A frame without the glove or without depth gives ``tracking = False`` once the
markers have been missing for ``filter.lost_after_s``; while not tracking, the last pose is held
(identity at the origin before the first one).
"""

from __future__ import annotations

import time

import numpy as np

from operator_station.camera import project
from operator_station.cameras.base import Frame
from operator_station.config import StationConfig
from operator_station.estimate import HandEstimate
from operator_station.filter import FilterEstimate, GloveFilter
from operator_station.markers import MarkerDetector, MarkerMeasurement
from operator_station.pose import GlovePose, HandPose
from operator_station.tracker import CamShiftTracker, RotatedRect
from shared.geometry import quat_from_matrix

STAGES = ("tracker", "markers", "filter", "pose")


class GloveTracker:
    """CamShift tracker → marker detector → marker filter → hand pose and gripper, per frame."""

    stages = STAGES

    def __init__(self, config: StationConfig) -> None:
        self.config = config
        self.intr = config.camera.color
        self.tracker = CamShiftTracker(config.tracker)
        self.detector = MarkerDetector(config.markers, config.tracker.glove, self.intr)
        self.pose = GlovePose(config.pose, config.gripper)
        self.filter = GloveFilter(config.filter, self.pose.hand_model)
        self._filtered: FilterEstimate | None = None  # the filter's latest estimate, tracked or not

    def track(self, frame: Frame) -> HandEstimate:
        t0 = time.perf_counter()
        window = self.tracker.update(frame)
        t1 = time.perf_counter()
        measurement = self.detector.detect(frame, window, self._predicted_px())
        t2 = time.perf_counter()
        markers = self.filter.update(frame.t_capture_s, measurement)
        self._filtered = markers.estimate
        t3 = time.perf_counter()
        pose = self.pose.update(markers)
        t4 = time.perf_counter()
        timings = dict(zip(STAGES, (t1 - t0, t2 - t1, t3 - t2, t4 - t3)))
        return _estimate(frame.index, frame.t_capture_s, pose, measurement, window.box if window.found else None,
                         timings)

    def held(self, index: int, t_capture_s: float) -> HandEstimate:
        """Not tracking, the last pose held (for a frame that cannot be used)."""
        return _estimate(index, t_capture_s, self.pose.held(), MarkerMeasurement.empty(), None, {})

    def close(self) -> None:
        """Nothing to release: the glove's stages hold no resources."""

    def _predicted_px(self) -> np.ndarray | None:
        """Pixels where the filter expects the markers (for the detector's continuity); NaN
        for lost markers, whose prediction is no guide."""
        if self._filtered is None or not np.all(np.isfinite(self._filtered.positions_m)):
            return None
        px = project(self._filtered.positions_m, self.intr)
        px[self._filtered.lost] = np.nan
        return px


def _estimate(index: int, t_capture_s: float, pose: HandPose, measurement: MarkerMeasurement,
              box: RotatedRect | None, timings: dict[str, float]) -> HandEstimate:
    return HandEstimate(
        frame=index, t_capture_s=float(t_capture_s), tracking=pose.tracking, markers_m=pose.markers_m,
        position_m=pose.markers_m[0].copy(), R=pose.R, orientation_wxyz=quat_from_matrix(pose.R),
        grip_closed=pose.grip_closed, aperture_m=pose.aperture_m, detected=measurement.valid.copy(),
        camshift_box=box, marker_pixels=measurement.pixels.copy(), timings_s=timings)
