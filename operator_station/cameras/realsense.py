"""``realsense[:SERIAL]`` and ``realsense-file:PATH``: Intel RealSense D4xx through librealsense.

The station reads a RealSense camera through the SDK's Python binding ``pyrealsense2`` (the
``hmi-teleop[realsense]`` extra): a ``rs.pipeline`` streaming colour and depth (Z16), with depth
aligned to the colour image by the SDK (``rs.align``), so that every 3D point is in the colour
camera's frame as with the Kinect (``docs/design.md``). A live camera streams BGR8 and Z16 at
640 × 480, 30 Hz; a recording may hold any size the SDK records (colour and depth of different
sizes, e.g. depth 848 × 480 beside colour 1280 × 720) and any colour format of
:data:`COLOUR_FORMATS`: the colour frame is converted to BGR from the format its stream reports
(``rgb8``, what ``realsense-viewer`` records, ``bgr8``, ``rgba8``, ``bgra8``, ``yuyv``); any other
format is refused by name before the first frame. Depth in metres is Z16 times the stream's
depth units (1 mm on a D4xx by default); 0 is "no reading" (NaN).

Working size: the station's pipeline runs at 640 × 480 (:class:`WorkingSize`). A colour stream of
another size is scaled by one factor to fit (1280 × 720 and 848 × 480 to 640 × 360, 640 × 480
unchanged) and centred, with the rows or columns left over black (no hue) and without depth (NaN);
the intrinsics (:attr:`RealSenseSource.intrinsics`) are scaled and shifted to match. The station
uses them unless its configuration's ``[camera.color]`` differs from the built-in defaults (a
calibration).

``realsense-file:PATH`` plays back a recording in the SDK's own format (``.db3`` from librealsense
2.59 on) through ``rs.config.enable_device_from_file``, in real time (stamped with the wall clock,
as if live) or, with ``realtime=False``, every frame as fast as it is read (stamped with the
recorded times). A frame is delivered when a colour and a depth frame both newer than the last
delivered pair have arrived (as :class:`~operator_station.cameras.base.FramePairer`): the SDK's syncer
may repeat one of them. ``--record PATH`` with a live camera makes the SDK record its streams
(``enable_record_to_file``); :class:`RealSenseRecorder` writes any other source's frames as such
a file, through a ``rs.software_device`` and ``rs.recorder``, with the ground truth of a synthetic
source in ``PATH.truth.jsonl`` (attached again on playback).

No device, a missing, corrupt or truncated file, a colour format the station cannot convert:
``SourceError`` with the reason.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

import cv2
import numpy as np

from operator_station.config import CameraConfig, CameraIntrinsics
from operator_station.cameras.recorder import RecorderError, truth_record
from operator_station.cameras.replay import read_truth
from operator_station.cameras.base import EndOfStream, Frame, SourceError

log = logging.getLogger("hmi.station.realsense")

WIDTH, HEIGHT, FPS = 640, 480, 30  # the station's working size, and what a live camera streams
DEPTH_UNITS_M = 0.001  # what a D4xx streams by default, and what RealSenseRecorder writes
FRAME_TIMEOUT_S = 3.0  # as the Kinect source
RECORDING_SUFFIX = ".db3"

#: colour formats the station reads, by the SDK's name: the OpenCV conversion to BGR (None: none)
COLOUR_FORMATS: dict[str, int | None] = {
    "bgr8": None, "rgb8": cv2.COLOR_RGB2BGR, "bgra8": cv2.COLOR_BGRA2BGR, "rgba8": cv2.COLOR_RGBA2BGR,
    "yuyv": cv2.COLOR_YUV2BGR_YUYV}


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
    """The :class:`CameraIntrinsics` of a video stream profile, at the stream's own size."""
    i = profile.as_video_stream_profile().get_intrinsics()
    return CameraIntrinsics(fx=i.fx, fy=i.fy, cx=i.ppx, cy=i.ppy, width=i.width, height=i.height)


class WorkingSize:
    """Colour and aligned depth of a stream's size → the station's 640 × 480 (module docstring).

    One scale factor ``s = min(640 / width, 480 / height)`` keeps the pixels square; the scaled
    image (``round(s·width) × round(s·height)``) is centred, the rest is black colour and NaN depth.
    With the per-axis factors ``sx, sy`` that rounding leaves and the offsets ``ox, oy``, a pixel
    centre ``u`` maps to ``sx·(u + ½) − ½ + ox``: ``fx' = sx·fx``, ``cx' = sx·(cx + ½) − ½ + ox``
    (likewise in y). Colour is interpolated bilinearly, which down to half size still weighs every
    source pixel (``INTER_AREA`` below half; at 848 → 640 it takes 10 ms, bilinear 0.6 ms); depth
    is taken from the nearest pixel (no depth between a hand and the wall behind it).
    """

    def __init__(self, native: CameraIntrinsics) -> None:
        self.native = native
        s = min(WIDTH / native.width, HEIGHT / native.height)
        self.size = (int(round(s * native.width)), int(round(s * native.height)))
        self.offset = ((WIDTH - self.size[0]) // 2, (HEIGHT - self.size[1]) // 2)
        sx, sy = self.size[0] / native.width, self.size[1] / native.height
        self.identity = self.size == (native.width, native.height)
        self.interpolation = cv2.INTER_LINEAR if s >= 0.5 else cv2.INTER_AREA
        self.intrinsics = CameraIntrinsics(
            fx=sx * native.fx, fy=sy * native.fy, cx=sx * (native.cx + 0.5) - 0.5 + self.offset[0],
            cy=sy * (native.cy + 0.5) - 0.5 + self.offset[1], width=WIDTH, height=HEIGHT)

    def apply(self, bgr: np.ndarray, z16: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(colour, raw depth) at 640 × 480 from the stream's colour and aligned raw depth (Z16, 0 = none)."""
        if self.identity:
            return bgr, z16
        (w, h), (ox, oy) = self.size, self.offset
        color = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
        depth = np.zeros((HEIGHT, WIDTH), z16.dtype)
        color[oy:oy + h, ox:ox + w] = cv2.resize(bgr, (w, h), interpolation=self.interpolation)
        depth[oy:oy + h, ox:ox + w] = cv2.resize(z16, (w, h), interpolation=cv2.INTER_NEAREST)
        return color, depth


def colour_conversion(profile, name: str) -> int | None:
    """The OpenCV conversion to BGR of a colour stream's format; SourceError naming an unknown one."""
    fmt = profile.format().name
    if fmt not in COLOUR_FORMATS:
        raise SourceError(f"{name}: the colour stream's format is {fmt}; the station reads "
                          f"{', '.join(COLOUR_FORMATS)}")
    return COLOUR_FORMATS[fmt]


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
            color_profile = streams[rs.stream.color].as_video_stream_profile()
            self.conversion = colour_conversion(color_profile, self.name)
            self.working = WorkingSize(intrinsics_of(color_profile))
            self.intrinsics = self.working.intrinsics
        except (SourceError, RuntimeError) as exc:
            self.pipeline.stop()
            raise SourceError(str(exc) if isinstance(exc, SourceError) else f"{self.name}: {exc}") from None
        self.align = rs.align(rs.stream.color)
        self.realtime = realtime and path is not None
        self.truth = read_truth(truth_path(path)) if path is not None else None
        self._last = (None, None)  # frame numbers of the last delivered colour and depth
        self._clock: tuple[float, float] | None = None  # first recorded time, wall clock then
        self.index = 0
        native = self.working.native
        log.info("%s: colour %s, depth %s%s; fx %.1f fy %.1f cx %.1f cy %.1f at %d × %d", self.name,
                 streams[rs.stream.color], streams[rs.stream.depth],
                 "" if self.working.identity else
                 f"; {native.width} × {native.height} scaled to {self.working.size[0]} × {self.working.size[1]}",
                 self.intrinsics.fx, self.intrinsics.fy, self.intrinsics.cx, self.intrinsics.cy, WIDTH, HEIGHT)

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
        native = self.working.native
        try:  # the SDK hands YUYV over as one uint16 per pixel: bytes, as OpenCV takes them
            pixels = np.asanyarray(color.get_data()).view(np.uint8).reshape(native.height, native.width, -1)
        except ValueError:
            raise SourceError(f"{self.name}: colour frame {color.get_frame_number()} is not "
                              f"{native.width} × {native.height}") from None
        bgr = np.array(pixels, copy=True) if self.conversion is None else cv2.cvtColor(pixels, self.conversion)
        bgr, z16 = self.working.apply(bgr, np.asanyarray(depth.get_data()))
        z = z16.astype(np.float32) * np.float32(depth.get_units())
        z[z16 == 0] = np.nan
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
