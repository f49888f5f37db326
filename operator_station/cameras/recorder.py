"""``hmi-station --record DIR``: write any source as a fakenect recording directory.

The format is what libfreenect's ``fakenect-record`` writes and its fakenect library
replays (docs/design.md), so a recording made here replays through the real libfreenect:

* ``INDEX.txt``: one file name per line, in playback order;
* ``r-<time>-<timestamp>.ppm``: ``P6 640 480 255`` header line, then 640×480 packed RGB;
* ``d-<time>-<timestamp>.pgm``: ``P5 640 480 65535`` header line, then 640×480
  little-endian uint16 raw 11-bit disparity (2047 = no reading) **as the IR camera sees
  it** — the registered depth is warped back with the configured extrinsic, so that
  playback registers it exactly like a live Kinect's;
* ``a-<time>-<timestamp>.dump``: the 12-byte ``freenect_raw_tilt_state`` (level, at rest).

``<time>`` is the frame's capture time (UNIX s, ``%f``; fakenect paces playback by it),
``<timestamp>`` the source's frame index. For sources with ground truth (synthetic),
``truth.jsonl`` beside it holds one JSON object per frame, in the same order.
"""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np

from operator_station.camera import raw_from_depth, unregister_from_color
from operator_station.config import CameraConfig
from operator_station.cameras.base import Frame

#: accelerometer at rest, level: 1 g (819 counts) on y, tilt 0, status "stopped"
TILT_STATE = struct.pack("<hhhbxi", 0, 819, 0, 0, 0)


class RecorderError(OSError):
    """The recording directory cannot be written; the message says why."""


def truth_record(frame: Frame) -> dict:
    """The JSON object of a frame's ground truth (``truth.jsonl`` line)."""
    tr = frame.truth
    return {"frame": frame.index, "t_capture_s": frame.t_capture_s, "t_s": tr.t_s,
            "palm_position_m": np.asarray(tr.state.palm_position_m).tolist(),
            "orientation": np.asarray(tr.state.orientation).tolist(), "aperture_m": tr.state.aperture_m,
            "markers_m": tr.markers_m.tolist(), "pixels": tr.pixels.tolist(),
            "visible": tr.visible.tolist(), "occluded": tr.occluded.tolist()}


class Recorder:
    """Writes frames into a new fakenect directory; one :meth:`write` per frame."""

    def __init__(self, directory: str | Path, camera: CameraConfig) -> None:
        self.dir = Path(directory)
        self.camera = camera
        if (self.dir / "INDEX.txt").exists():
            raise RecorderError(f"{self.dir}: already holds a recording (INDEX.txt); use a new directory")
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            self._index = open(self.dir / "INDEX.txt", "w")
        except OSError as exc:
            raise RecorderError(f"{self.dir}: cannot create the recording: {exc.strerror}") from None
        self._truth = None
        self.frames = 0

    def write(self, frame: Frame) -> None:
        t, stamp = frame.t_capture_s, frame.index % 2**32
        rgb = np.ascontiguousarray(frame.color_bgr[:, :, ::-1])
        depth_ir = unregister_from_color(frame.depth_m, self.camera)
        raw = raw_from_depth(depth_ir).astype("<u2")
        h, w = rgb.shape[:2]
        files = [(f"r-{t:f}-{stamp}.ppm", f"P6 {w} {h} 255\n".encode() + rgb.tobytes()),
                 (f"d-{t:f}-{stamp}.pgm", f"P5 {w} {h} 65535\n".encode() + raw.tobytes()),
                 (f"a-{t:f}-{stamp}.dump", TILT_STATE)]
        try:
            for name, payload in files:
                (self.dir / name).write_bytes(payload)
            self._index.write("".join(name + "\n" for name, _ in files))
            self._index.flush()
            if frame.truth is not None:
                if self._truth is None:
                    self._truth = open(self.dir / "truth.jsonl", "w")
                self._truth.write(json.dumps(truth_record(frame)) + "\n")
                self._truth.flush()
        except OSError as exc:
            raise RecorderError(f"{self.dir}: cannot write frame {frame.index}: {exc.strerror}") from None
        self.frames += 1

    def close(self) -> None:
        self._index.close()
        if self._truth is not None:
            self._truth.close()
