"""``kinect``: Kinect v1 frames through libfreenect's asynchronous C API (docs/design.md).

``libfreenect.so.0.5`` (Debian ``libfreenect0.5``) is loaded with ctypes. The calls:
``freenect_init``, ``freenect_select_subdevices`` (camera only), ``freenect_num_devices``,
``freenect_open_device``, ``freenect_find_{video,depth}_mode`` + ``freenect_set_*_mode``
(``struct freenect_frame_mode`` passed by value), ``freenect_set_{video,depth}_callback``,
``freenect_start_*``, then ``freenect_process_events_timeout`` in :meth:`KinectSource.read`
until a colour and a depth image have both arrived. Depth comes as 11-bit disparity,
becomes metres and is registered to the colour image with the configured extrinsic.

The synchronous wrapper ``libfreenect_sync`` is not used: it does not load under fakenect.
With ``LD_LIBRARY_PATH=<libdir>/fakenect FAKENECT_PATH=<dir>`` the same code replays a
recording through libfreenect's fakenect; Debian's fakenect 0.5.3 reports an error at the
end of ``INDEX.txt`` (newer versions loop), which ends the stream (``EndOfStream``).
fakenect calls ``exit(1)`` on a missing ``FAKENECT_PATH`` or a bad recording, so when it
is the library loaded the recording is checked first (``replay.read_index``) and problems
raise ``SourceError`` instead.
"""

from __future__ import annotations

import ctypes
import logging
import os
import time
from pathlib import Path

from operator_station.camera import color_from_rgb_bytes, depth_from_raw_bytes, register_to_color
from operator_station.config import CameraConfig
from operator_station.cameras.replay import read_index
from operator_station.cameras.base import EndOfStream, Frame, FramePairer, SourceError

log = logging.getLogger("hmi.station.kinect")

LIBRARY = "libfreenect.so.0.5"
FREENECT_RESOLUTION_MEDIUM = 1
FREENECT_VIDEO_RGB = 0
FREENECT_DEPTH_11BIT = 0
FREENECT_DEVICE_CAMERA = 0x02


class FrameMode(ctypes.Structure):
    """``freenect_frame_mode`` (libfreenect.h)."""

    _fields_ = [("reserved", ctypes.c_uint32), ("resolution", ctypes.c_int32), ("format", ctypes.c_int32),
                ("bytes", ctypes.c_int32), ("width", ctypes.c_int16), ("height", ctypes.c_int16),
                ("data_bits_per_pixel", ctypes.c_int8), ("padding_bits_per_pixel", ctypes.c_int8),
                ("framerate", ctypes.c_int8), ("is_valid", ctypes.c_int8)]


class Timeval(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_usec", ctypes.c_long)]


FrameCallback = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_uint32)


def load_library(name: str = LIBRARY) -> ctypes.CDLL:
    """libfreenect with the prototypes used here; SourceError if it is not installed."""
    try:
        lib = ctypes.CDLL(name)
    except OSError as exc:
        raise SourceError(f"kinect: cannot load {name} ({exc}); install libfreenect "
                          "(Debian/Ubuntu: apt-get install libfreenect0.5)") from None
    vp, i32 = ctypes.c_void_p, ctypes.c_int
    protos = {
        "freenect_init": (i32, [ctypes.POINTER(vp), vp]),
        "freenect_shutdown": (i32, [vp]),
        "freenect_select_subdevices": (None, [vp, i32]),
        "freenect_num_devices": (i32, [vp]),
        "freenect_open_device": (i32, [vp, ctypes.POINTER(vp), i32]),
        "freenect_close_device": (i32, [vp]),
        "freenect_find_video_mode": (FrameMode, [i32, i32]),
        "freenect_find_depth_mode": (FrameMode, [i32, i32]),
        "freenect_set_video_mode": (i32, [vp, FrameMode]),
        "freenect_set_depth_mode": (i32, [vp, FrameMode]),
        "freenect_set_video_callback": (None, [vp, FrameCallback]),
        "freenect_set_depth_callback": (None, [vp, FrameCallback]),
        "freenect_start_video": (i32, [vp]),
        "freenect_start_depth": (i32, [vp]),
        "freenect_stop_video": (i32, [vp]),
        "freenect_stop_depth": (i32, [vp]),
        "freenect_process_events_timeout": (i32, [vp, ctypes.POINTER(Timeval)]),
    }
    for fn, (restype, argtypes) in protos.items():
        try:
            f = getattr(lib, fn)
        except AttributeError:
            raise SourceError(f"kinect: {name} has no {fn}(); not a usable libfreenect 0.5") from None
        f.restype, f.argtypes = restype, argtypes
    return lib


def is_fakenect(lib: ctypes.CDLL) -> bool:
    """fakenect exports its own helpers (``sleep_highres``); the real libfreenect does not."""
    return hasattr(lib, "sleep_highres")


def check_fakenect_recording() -> None:
    """Check ``FAKENECT_PATH`` before fakenect reads it (it exits the process on errors)."""
    path = os.environ.get("FAKENECT_PATH")
    if not path:
        raise SourceError("kinect: the fakenect library is loaded (LD_LIBRARY_PATH) but FAKENECT_PATH "
                          "is not set to a recording directory")
    entries = read_index(Path(path))
    missing = [e.name for e in entries if not (Path(path) / e.name).is_file()]
    if missing:
        raise SourceError(f"kinect: fakenect recording {path}: {len(missing)} listed files missing, "
                          f"first {missing[0]}")


class KinectSource:
    """Kinect v1 colour + registered depth frames at 30 Hz; ``read`` blocks for the next one."""

    def __init__(self, camera: CameraConfig, device_index: int = 0, timeout_s: float = 3.0) -> None:
        self.camera = camera
        self.timeout_s = timeout_s
        self.lib = load_library()
        self.fake = is_fakenect(self.lib)
        if self.fake:
            check_fakenect_recording()
            log.info("using fakenect, replaying %s", os.environ["FAKENECT_PATH"])
        self.ctx, self.dev = ctypes.c_void_p(), ctypes.c_void_p()
        self._pairer = FramePairer()
        self._ready: list = []
        self.index = 0
        if self.lib.freenect_init(ctypes.byref(self.ctx), None) < 0:
            raise SourceError("kinect: freenect_init failed (libusb not usable?)")
        try:
            self._open(device_index)
        except SourceError:
            self.lib.freenect_shutdown(self.ctx)
            raise

    def _open(self, device_index: int) -> None:
        lib = self.lib
        lib.freenect_select_subdevices(self.ctx, FREENECT_DEVICE_CAMERA)
        count = lib.freenect_num_devices(self.ctx)
        if count <= device_index:
            raise SourceError(f"kinect: no Kinect found ({count} device(s) on USB); plug it in, check "
                              "power and permissions (udev rules of libfreenect0.5)")
        if lib.freenect_open_device(self.ctx, ctypes.byref(self.dev), device_index) < 0:
            raise SourceError(f"kinect: cannot open Kinect #{device_index} (in use, or no permission)")
        video = lib.freenect_find_video_mode(FREENECT_RESOLUTION_MEDIUM, FREENECT_VIDEO_RGB)
        depth = lib.freenect_find_depth_mode(FREENECT_RESOLUTION_MEDIUM, FREENECT_DEPTH_11BIT)
        c, d = self.camera.color, self.camera.depth
        for mode, what, intr in ((video, "RGB video", c), (depth, "11-bit depth", d)):
            if not mode.is_valid or (mode.width, mode.height) != (intr.width, intr.height):
                raise SourceError(f"kinect: device offers no {intr.width}×{intr.height} {what} mode")
        self._video_bytes, self._depth_bytes = video.bytes, depth.bytes
        if lib.freenect_set_video_mode(self.dev, video) < 0 or lib.freenect_set_depth_mode(self.dev, depth) < 0:
            raise SourceError("kinect: cannot set the RGB / 11-bit depth modes")
        # keep the callbacks referenced: libfreenect holds only the C pointers
        self._video_cb = FrameCallback(self._on_video)
        self._depth_cb = FrameCallback(self._on_depth)
        lib.freenect_set_video_callback(self.dev, self._video_cb)
        lib.freenect_set_depth_callback(self.dev, self._depth_cb)
        if lib.freenect_start_video(self.dev) < 0 or lib.freenect_start_depth(self.dev) < 0:
            raise SourceError("kinect: cannot start the video / depth streams")

    def _on_video(self, dev, data, timestamp) -> None:
        self._deliver("color", ctypes.string_at(data, self._video_bytes))

    def _on_depth(self, dev, data, timestamp) -> None:
        self._deliver("depth", ctypes.string_at(data, self._depth_bytes))

    def _deliver(self, kind: str, buffer: bytes) -> None:
        pair = self._pairer.push(kind, buffer)
        if pair is not None:
            self._ready.append((pair, time.time()))

    def read(self) -> Frame:
        deadline = time.monotonic() + self.timeout_s
        tv = Timeval(0, 100_000)
        while not self._ready:
            if self.lib.freenect_process_events_timeout(self.ctx, ctypes.byref(tv)) < 0:
                if self.fake:  # fakenect 0.5.3 ends here at the end of INDEX.txt (later versions loop)
                    raise EndOfStream(f"kinect (fakenect): end of {os.environ['FAKENECT_PATH']}")
                raise SourceError("kinect: freenect_process_events failed (device unplugged?)")
            if time.monotonic() > deadline:
                raise SourceError(f"kinect: no frames for {self.timeout_s:g} s")
        (rgb, raw), t = self._ready.pop(0)
        color = color_from_rgb_bytes(rgb, self.camera.color)
        depth = register_to_color(depth_from_raw_bytes(raw, self.camera.depth), self.camera)
        frame = Frame(self.index, t, color, depth)
        self.index += 1
        return frame

    def close(self) -> None:
        if self.dev:
            self.lib.freenect_stop_video(self.dev)
            self.lib.freenect_stop_depth(self.dev)
            self.lib.freenect_close_device(self.dev)
            self.dev = ctypes.c_void_p()
        if self.ctx:
            self.lib.freenect_shutdown(self.ctx)
            self.ctx = ctypes.c_void_p()
