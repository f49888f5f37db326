"""RealSense SDK recordings as a user's camera makes them, written without the project's recorder.

:func:`record_glove` renders the synthetic glove as a D4xx would see it — colour of one size and
format, depth of another size from the depth camera 15 mm beside it (each rendered from its own
camera's pose, so that only ``rs.align`` with the recorded intrinsics and extrinsic puts depth on
the colour image) — and writes both streams through librealsense's own ``rs.software_device`` and
``rs.recorder``. The reader under test (``operator_station.cameras.realsense``) shares none of this
code: a convention both got wrong would not cancel out.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyrealsense2 as rs

from operator_station.cameras.truth import GloveState
from operator_station.config import CameraIntrinsics
from operator_station.sim.renderer import GloveRenderer
from operator_station.sim.scenarios import SCENARIOS

FPS = 30
DEPTH_UNITS_M = 0.001
#: depth camera → colour camera of a D435: the colour camera 15 mm to the right, axes parallel
DEPTH_TO_COLOR_M = (0.015, 0.0, 0.0)
#: D435 colour and depth intrinsics at the sizes the SDK offers (nominal, from the data sheet's fields of view)
D435_COLOR = {(640, 480): CameraIntrinsics(615.0, 615.0, 319.5, 239.5, 640, 480),
              (1280, 720): CameraIntrinsics(910.0, 910.0, 639.5, 359.5, 1280, 720)}
D435_DEPTH = {(640, 480): CameraIntrinsics(385.0, 385.0, 319.5, 239.5, 640, 480),
              (848, 480): CameraIntrinsics(421.0, 421.0, 423.5, 239.5, 848, 480)}
#: BGR → the recorded colour format, and its bytes per pixel
TO_FORMAT = {"bgr8": (None, 3), "rgb8": (cv2.COLOR_BGR2RGB, 3), "rgba8": (cv2.COLOR_BGR2RGBA, 4),
             "bgra8": (cv2.COLOR_BGR2BGRA, 4), "yuyv": (cv2.COLOR_BGR2YUV_YUYV, 2)}


@dataclass
class Recorded:
    """What was recorded: the file, the true palm position of every frame (colour camera, m) and
    the first frame's colour as rendered (BGR, before its conversion to the recorded format)."""

    path: Path
    palm_m: np.ndarray
    first_bgr: np.ndarray


def _intrinsics(intr: CameraIntrinsics) -> rs.intrinsics:
    out = rs.intrinsics()
    out.width, out.height = intr.width, intr.height
    out.fx, out.fy, out.ppx, out.ppy = intr.fx, intr.fy, intr.cx, intr.cy
    out.model, out.coeffs = rs.distortion.none, [0.0] * 5
    return out


class SdkRecording:
    """A ``rs.software_device`` with a colour and a depth stream, recorded by ``rs.recorder``."""

    def __init__(self, path: Path, color: CameraIntrinsics, depth: CameraIntrinsics, color_format: str,
                 bpp: int) -> None:
        self.device = rs.software_device()
        self.device.register_info(rs.camera_info.name, "Intel RealSense D435 (software)")
        self.sensor = self.device.add_sensor("Stereo Module")
        self.profiles = {}
        for uid, (kind, intr, fmt, size) in enumerate(((rs.stream.color, color, getattr(rs.format, color_format), bpp),
                                                       (rs.stream.depth, depth, rs.format.z16, 2))):
            stream = rs.video_stream()
            stream.type, stream.index, stream.uid = kind, 0, uid
            stream.width, stream.height, stream.fps, stream.bpp, stream.fmt = intr.width, intr.height, FPS, size, fmt
            stream.intrinsics = _intrinsics(intr)
            self.profiles[kind] = (self.sensor.add_video_stream(stream), size)
        self.sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS_M)
        extrinsics = rs.extrinsics()
        extrinsics.rotation, extrinsics.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], list(DEPTH_TO_COLOR_M)
        self.profiles[rs.stream.depth][0].register_extrinsics_to(self.profiles[rs.stream.color][0], extrinsics)
        self.recorder = rs.recorder(str(path), self.device)
        self.sensor.open([p for p, _ in self.profiles.values()])
        self.sensor.start(lambda frame: None)

    def write(self, index: int, t_s: float, color: np.ndarray, depth_m: np.ndarray) -> None:
        with np.errstate(invalid="ignore"):
            z16 = np.where(np.isfinite(depth_m), np.rint(depth_m / DEPTH_UNITS_M), 0).astype(np.uint16)
        for kind, image in ((rs.stream.color, np.ascontiguousarray(color)), (rs.stream.depth, z16)):
            profile, bpp = self.profiles[kind]
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = image, bpp, image.strides[0]
            f.timestamp, f.domain, f.frame_number = t_s * 1e3, rs.timestamp_domain.system_time, index
            f.profile = profile.as_video_stream_profile()
            if kind == rs.stream.depth:
                f.depth_units = DEPTH_UNITS_M
            self.sensor.on_video_frame(f)

    def close(self) -> None:
        self.sensor.stop()
        self.sensor.close()
        del self.recorder  # the file is complete when the recorder is released


def record_glove(path: Path, color_format: str, color_size: tuple[int, int], depth_size: tuple[int, int],
                 n_frames: int, scenario: str = "wave", seed: int = 6) -> Recorded:
    """``n_frames`` of a synthetic scenario as a D435 recording (module docstring)."""
    to_format, bpp = TO_FORMAT[color_format]
    color_intr, depth_intr = D435_COLOR[color_size], D435_DEPTH[depth_size]
    motion = SCENARIOS[scenario](seed)
    color_camera, depth_camera = GloveRenderer(color_intr, seed), GloveRenderer(depth_intr, seed + 1)
    recording = SdkRecording(path, color_intr, depth_intr, color_format, bpp)
    palm, first = [], None
    t0_s = 1.7e9
    for index in range(n_frames):
        t_s = index / FPS
        state = motion.state(t_s)
        color = color_camera.render(state, t_s, index).color_bgr
        in_depth_frame = GloveState(np.asarray(state.palm_position_m) - DEPTH_TO_COLOR_M, state.orientation,
                                    state.aperture_m)
        depth = depth_camera.render(in_depth_frame, t_s, index).depth_m
        recording.write(index, t0_s + t_s, color if to_format is None else cv2.cvtColor(color, to_format), depth)
        palm.append(state.palm_position_m)
        first = color if first is None else first
    recording.close()
    return Recorded(path, np.array(palm), first)


def write_unreadable(path: Path, color_format: str, n_frames: int = 3) -> Path:
    """A recording whose colour stream has a format the station does not read (grey frames)."""
    size = (640, 480)
    bpp = {"raw16": 2, "y16": 2, "uyvy": 2, "y8": 1}[color_format]
    recording = SdkRecording(path, D435_COLOR[size], D435_DEPTH[size], color_format, bpp)
    for index in range(n_frames):
        recording.write(index, 1.7e9 + index / FPS, np.full((480, 640 * bpp), 128, np.uint8),
                        np.full((480, 640), 1.0, np.float32))
    recording.close()
    return path
