"""``realsense[:SERIAL]`` and ``realsense-file:PATH``: Intel RealSense D4xx through librealsense.

The station reads a RealSense camera through the SDK's Python binding ``pyrealsense2`` (the
``hmi-teleop[realsense]`` extra): a ``rs.pipeline`` streaming colour (BGR8) and depth (Z16), both
640 × 480 at 30 Hz, with depth aligned to the colour image by the SDK (``rs.align``), so that every
3D point is in the colour camera's frame as with the Kinect (docs/design.md). Depth in metres is Z16
times the stream's depth units (1 mm on a D4xx by default); 0 is "no reading" (NaN). Intrinsics
come from the colour stream (:attr:`RealSenseSource.intrinsics`); the station uses them unless
its configuration's ``[camera.color]`` differs from the built-in defaults (a calibration).

``realsense-file:PATH`` plays back a recording in the SDK's own format (``.db3`` from librealsense
2.59 on) through ``rs.config.enable_device_from_file``, in real time (stamped with the wall clock,
as if live) or, with ``realtime=False``, every frame as fast as it is read (stamped with the
recorded times). A frame is delivered when a colour and a depth frame both newer than the last
delivered pair have arrived (as :class:`~operator_station.cameras.base.FramePairer`): the SDK's syncer
may repeat one of them. ``--record PATH`` with a live camera makes the SDK record its streams
(``enable_record_to_file``); :class:`RealSenseRecorder` writes any other source's frames as such
a file, through a ``rs.software_device`` and ``rs.recorder``, with the ground truth of a synthetic
source in ``PATH.truth.jsonl`` (attached again on playback).

No device, a missing, corrupt or truncated file: ``SourceError`` with the SDK's reason.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import numpy as np

from operator_station.config import CameraConfig, CameraIntrinsics
from operator_station.cameras.recorder import RecorderError, truth_record
from operator_station.cameras.replay import read_truth
from operator_station.cameras.base import EndOfStream, Frame, SourceError

log = logging.getLogger("hmi.station.realsense")

WIDTH, HEIGHT, FPS = 640, 480, 30
DEPTH_UNITS_M = 0.001  # what a D4xx streams by default, and what RealSenseRecorder writes
FRAME_TIMEOUT_S = 3.0  # as the Kinect source
RECORDING_SUFFIX = ".db3"


def _rs():
    try:
        import pyrealsense2 as rs
    except ImportError:
        raise SourceError("realsense: pyrealsense2 is not installed (pip install 'hmi-teleop[realsense]'; "
                          "librealsense wheels exist for x86-64 Linux and Windows)") from None
    return rs


def truth_path(recording: str | Path) -> Path:
    """Where the ground truth of a RealSense recording is kept: ``PATH.truth.jsonl``."""
    return Path(f"{recording}.truth.jsonl")


def intrinsics_of(profile) -> CameraIntrinsics:
    """The :class:`CameraIntrinsics` of a video stream profile (SourceError unless 640 × 480)."""
    i = profile.as_video_stream_profile().get_intrinsics()
    if (i.width, i.height) != (WIDTH, HEIGHT):
        raise SourceError(f"realsense: the colour stream is {i.width} × {i.height}; the station needs {WIDTH} × {HEIGHT}")
    return CameraIntrinsics(fx=i.fx, fy=i.fy, cx=i.ppx, cy=i.ppy, width=i.width, height=i.height)


class RealSenseSource:
    """Frames of a live D4xx (``serial``, or the first one) or of a recording (``path``); module docstring."""

    def __init__(self, serial: str | None = None, path: str | Path | None = None, realtime: bool = True,
                 record_to: str | Path | None = None) -> None:
        rs = self._rs = _rs()
        self.name = f"realsense-file:{path}" if path is not None else f"realsense:{serial}" if serial else "realsense"
        config = rs.config()
        if path is not None:
            path = Path(path)
            if not path.is_file():
                raise SourceError(f"{self.name}: no such file")
            config.enable_device_from_file(str(path), repeat_playback=False)
        else:
            # asked first: pipeline.start waits 15 s for a device before it says there is none
            serials = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
            if not serials:
                raise SourceError(f"{self.name}: no RealSense device connected")
            if serial and serial not in serials:
                raise SourceError(f"{self.name}: no RealSense with serial {serial} (connected: {', '.join(serials)})")
            if serial:
                config.enable_device(serial)
            config.enable_stream(rs.stream.color, WIDTH, HEIGHT, rs.format.bgr8, FPS)
            config.enable_stream(rs.stream.depth, WIDTH, HEIGHT, rs.format.z16, FPS)
            if record_to is not None:
                config.enable_record_to_file(str(record_to))
        self.pipeline = rs.pipeline()
        try:
            profile = self.pipeline.start(config)
        except RuntimeError as exc:
            what = "cannot play the recording" if path is not None else "cannot start the camera"
            raise SourceError(f"{self.name}: {what}: {exc}") from None
        try:
            self.playback = profile.get_device().as_playback() if path is not None else None
            if self.playback is not None:
                self.playback.set_real_time(realtime)
            streams = {s.stream_type(): s for s in profile.get_streams()}
            if rs.stream.color not in streams or rs.stream.depth not in streams:
                raise SourceError(f"{self.name}: needs a colour and a depth stream, has "
                                  f"{', '.join(str(s) for s in streams) or 'none'}")
            self.intrinsics = intrinsics_of(streams[rs.stream.color])
        except (SourceError, RuntimeError) as exc:
            self.pipeline.stop()
            raise SourceError(str(exc) if isinstance(exc, SourceError) else f"{self.name}: {exc}") from None
        self.align = rs.align(rs.stream.color)
        self.realtime = realtime and path is not None
        self.truth = read_truth(truth_path(path)) if path is not None else None
        self._last = (None, None)  # frame numbers of the last delivered colour and depth
        self._clock: tuple[float, float] | None = None  # first recorded time, wall clock then
        self.index = 0
        log.info("%s: colour %s, fx %.1f fy %.1f cx %.1f cy %.1f", self.name, streams[rs.stream.color],
                 self.intrinsics.fx, self.intrinsics.fy, self.intrinsics.cx, self.intrinsics.cy)

    def _wait(self):
        """The next frameset; EndOfStream at the end of a recording, SourceError on a timeout."""
        deadline = time.monotonic() + FRAME_TIMEOUT_S
        while True:
            try:
                ok, frames = self.pipeline.try_wait_for_frames(100)
            except RuntimeError as exc:
                raise SourceError(f"{self.name}: {exc}") from None
            if ok:
                return frames
            if self.playback is not None and self.playback.current_status() == self._rs.playback_status.stopped:
                raise EndOfStream(f"{self.name}: end of the recording after {self.index} frames")
            if time.monotonic() > deadline:
                raise SourceError(f"{self.name}: no frames for {FRAME_TIMEOUT_S:g} s")

    def read(self) -> Frame:
        while True:
            frames = self._wait()
            color, depth = frames.get_color_frame(), frames.get_depth_frame()
            if not color or not depth:
                continue
            numbers = (color.get_frame_number(), depth.get_frame_number())
            if numbers[0] == self._last[0] or numbers[1] == self._last[1]:
                continue  # the syncer repeats a frame already delivered
            self._last = numbers
            try:
                aligned = self.align.process(frames)
            except RuntimeError as exc:
                raise SourceError(f"{self.name}: cannot align depth to colour: {exc}") from None
            color, depth = aligned.get_color_frame(), aligned.get_depth_frame()
            return self._frame(color, depth)

    def _frame(self, color, depth) -> Frame:
        z = np.asanyarray(depth.get_data()).astype(np.float32) * np.float32(depth.get_units())
        z[z == 0] = np.nan
        bgr = np.array(np.asanyarray(color.get_data()), copy=True)
        t = color.get_timestamp() * 1e-3
        if self.realtime:
            if self._clock is None:
                self._clock = (t, time.time())
            t = self._clock[1] + (t - self._clock[0])
        truth = self.truth[self.index] if self.truth is not None and self.index < len(self.truth) else None
        frame = Frame(self.index, t, bgr, z, truth)
        self.index += 1
        return frame

    def close(self) -> None:
        try:
            self.pipeline.stop()
        except RuntimeError:  # already stopped (a device that went away)
            pass


class RealSenseRecorder:
    """Writes frames of any source as a RealSense SDK recording (``.db3``): one :meth:`write` per frame.

    A ``rs.software_device`` with one sensor streaming colour (BGR8) and depth (Z16, 1 mm units)
    at 640 × 480, 30 Hz, with the configured colour intrinsics for both (the depth is registered
    to the colour image already: identity extrinsic), recorded by ``rs.recorder``.
    """

    def __init__(self, path: str | Path, camera: CameraConfig) -> None:
        rs = _rs()
        self.path = Path(path)
        if self.path.suffix != RECORDING_SUFFIX:
            raise RecorderError(f"{self.path}: a RealSense recording needs the {RECORDING_SUFFIX} suffix")
        if self.path.exists():
            raise RecorderError(f"{self.path}: already exists; use a new file name")
        if not self.path.parent.is_dir():
            raise RecorderError(f"{self.path}: no such directory {self.path.parent}")
        intr = camera.color
        self.device = rs.software_device()
        self.device.register_info(rs.camera_info.name, "hmi-teleop recording")
        self.sensor = self.device.add_sensor("RGB-D")
        rs_intr = rs.intrinsics()
        rs_intr.width, rs_intr.height = intr.width, intr.height
        rs_intr.fx, rs_intr.fy, rs_intr.ppx, rs_intr.ppy = intr.fx, intr.fy, intr.cx, intr.cy
        rs_intr.model, rs_intr.coeffs = rs.distortion.none, [0.0] * 5
        self.profiles = {}
        for uid, (kind, fmt, bpp) in enumerate(((rs.stream.color, rs.format.bgr8, 3), (rs.stream.depth, rs.format.z16, 2))):
            stream = rs.video_stream()
            stream.type, stream.index, stream.uid = kind, 0, uid
            stream.width, stream.height, stream.fps, stream.bpp, stream.fmt = intr.width, intr.height, FPS, bpp, fmt
            stream.intrinsics = rs_intr
            self.profiles[kind] = (self.sensor.add_video_stream(stream), bpp)
        self.sensor.add_read_only_option(rs.option.depth_units, DEPTH_UNITS_M)
        identity = rs.extrinsics()
        identity.rotation, identity.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [0.0, 0.0, 0.0]
        self.profiles[rs.stream.depth][0].register_extrinsics_to(self.profiles[rs.stream.color][0], identity)
        try:
            self.recorder = rs.recorder(str(self.path), self.device)
        except RuntimeError as exc:
            raise RecorderError(f"{self.path}: cannot record: {exc}") from None
        self.sensor.open([p for p, _ in self.profiles.values()])
        self.sensor.start(lambda frame: None)
        self._rs, self._truth, self.frames = rs, None, 0
        self._depth_kind, self._color_kind = rs.stream.depth, rs.stream.color

    def write(self, frame: Frame) -> None:
        with np.errstate(invalid="ignore"):
            raw = np.rint(frame.depth_m / DEPTH_UNITS_M)
        z16 = np.where(np.isfinite(raw) & (raw > 0) & (raw < 65536), raw, 0).astype(np.uint16)
        for kind, image in ((self._color_kind, np.ascontiguousarray(frame.color_bgr)), (self._depth_kind, z16)):
            profile, bpp = self.profiles[kind]
            f = self._rs.software_video_frame()
            f.pixels, f.bpp, f.stride = image, bpp, image.shape[1] * bpp
            f.timestamp, f.domain, f.frame_number = frame.t_capture_s * 1e3, self._rs.timestamp_domain.system_time, frame.index
            f.profile = profile.as_video_stream_profile()
            if kind == self._depth_kind:
                f.depth_units = DEPTH_UNITS_M
            self.sensor.on_video_frame(f)
        if frame.truth is not None:
            if self._truth is None:
                self._truth = open(truth_path(self.path), "w")
            self._truth.write(json.dumps(truth_record(frame)) + "\n")
        self.frames += 1

    def close(self) -> None:
        self.sensor.stop()
        self.sensor.close()
        del self.recorder  # the recording is complete when the recorder is released
        if self._truth is not None:
            self._truth.close()
