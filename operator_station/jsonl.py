"""``hmi-station --jsonl FILE``: each frame's estimate as one JSON line."""

from __future__ import annotations

import json

import numpy as np

from operator_station.cameras.base import Frame
from operator_station.pipeline import HandEstimate


def estimate_record(estimate: HandEstimate) -> dict:
    """The JSON object of an estimate (one ``--jsonl`` line)."""
    return {"frame": estimate.frame, "t_capture_s": estimate.t_capture_s, "tracking": estimate.tracking,
            "markers_m": np.round(estimate.markers_m, 6).tolist(),
            "position_m": np.round(estimate.position_m, 6).tolist(),
            "orientation_wxyz": np.round(estimate.orientation_wxyz, 7).tolist(),
            "grip_closed": estimate.grip_closed, "aperture_m": round(estimate.aperture_m, 6),
            "detected": estimate.detected.tolist()}


class JsonlWriter:
    """Consumer writing :func:`estimate_record` lines to ``path`` (raises OSError if it cannot open it)."""

    def __init__(self, path: str) -> None:
        self.file = open(path, "w", buffering=1)  # line-buffered: readable while running

    def __call__(self, frame: Frame, estimate: HandEstimate) -> None:
        self.file.write(json.dumps(estimate_record(estimate)) + "\n")

    def close(self) -> None:
        self.file.close()
