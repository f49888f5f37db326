"""``webcam:N`` / ``webcam:/dev/videoN`` and ``video:PATH``: colour-only frames through OpenCV's ``VideoCapture``.

A webcam (V4L2) is asked for 640 × 480 at 30 fps and the log says what it gave; each frame is
stamped with the wall clock when it is read. A video is any file OpenCV reads: frame i is
stamped on the file's time line, i / fps after its first frame (``CAP_PROP_FPS``; 30 if the file
does not say), and in real time (the default) paced at that rate and offset to the wall clock
when playback starts, as ``replay:`` is, and a frame whose time has passed while the station was
busy is skipped, as a camera's would be (the frame numbers keep counting the file's frames); with
``realtime=False`` (``--fast``) every frame comes, as fast as it is decoded. Images of another size are scaled to fit 640 × 480 and padded (black),
keeping their aspect, so that the pixels stay square for the PnP; the configured colour
intrinsics must then be those of the fitted image. These sources have no depth (every pixel
NaN): only the ``hands`` tracker can use them.
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import cv2
import numpy as np

from operator_station.cameras.base import EndOfStream, Frame, SourceError

log = logging.getLogger("hmi.station")

WIDTH, HEIGHT, FPS = 640, 480, 30.0


def fit_image(image: np.ndarray, width: int = WIDTH, height: int = HEIGHT) -> np.ndarray:
    """``image`` (BGR) scaled to fit ``width`` × ``height`` with its aspect kept, centred on black."""
    h, w = image.shape[:2]
    if (w, h) == (width, height):
        return image
    scale = min(width / w, height / h)
    size = (max(1, round(w * scale)), max(1, round(h * scale)))
    scaled = cv2.resize(image, size, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    out = np.zeros((height, width, 3), np.uint8)
    x0, y0 = (width - size[0]) // 2, (height - size[1]) // 2
    out[y0:y0 + size[1], x0:x0 + size[0]] = scaled
    return out


class CaptureSource:
    """Frames from an open ``cv2.VideoCapture`` (module docstring); ``fps`` None for a live camera."""

    def __init__(self, capture: cv2.VideoCapture, name: str, fps: float | None, realtime: bool = True) -> None:
        self.capture, self.name, self.fps, self.realtime = capture, name, fps, realtime
        self.index = 0
        self._no_depth = np.full((HEIGHT, WIDTH), np.nan, np.float32)
        self._start: tuple[float, float] | None = None  # (monotonic, wall) when playback started

    def read(self) -> Frame:
        if self.fps is not None and self.realtime and self._start is not None:
            # as a camera: the frames whose time has passed while the station was busy are skipped
            due = int((time.monotonic() - self._start[0]) * self.fps)
            while self.index < due and self.capture.grab():
                self.index += 1
        ok, image = self.capture.read()
        if not ok or image is None:
            if self.fps is None:
                raise SourceError(f"{self.name}: the camera stopped giving frames after {self.index}")
            raise EndOfStream(f"{self.name}: end of the video after {self.index} frames")
        if image.ndim == 2:
            image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        t = time.time() if self.fps is None else self._file_time()
        frame = Frame(self.index, t, fit_image(np.ascontiguousarray(image[:, :, :3])), self._no_depth.copy())
        self.index += 1
        return frame

    def _file_time(self) -> float:
        t_file = self.index / self.fps
        if not self.realtime:
            return t_file
        if self._start is None:
            self._start = (time.monotonic(), time.time())
        delay = t_file - (time.monotonic() - self._start[0])
        if delay > 0:
            time.sleep(delay)
        return self._start[1] + t_file

    def close(self) -> None:
        self.capture.release()


def open_webcam(arg: str) -> CaptureSource:
    """``webcam:N`` (a V4L2 index) or ``webcam:/dev/videoN``; asks for 640 × 480 at 30 fps."""
    device: int | str = int(arg) if arg.isdigit() else arg
    name = f"webcam:{arg}"
    if isinstance(device, str) and not Path(device).exists():
        raise SourceError(f"{name}: no such device")
    capture = cv2.VideoCapture(device, cv2.CAP_V4L2)
    if not capture.isOpened():
        raise SourceError(f"{name}: OpenCV cannot open the camera (is it there, and not in use by another program?)")
    capture.set(cv2.CAP_PROP_FRAME_WIDTH, WIDTH)
    capture.set(cv2.CAP_PROP_FRAME_HEIGHT, HEIGHT)
    capture.set(cv2.CAP_PROP_FPS, FPS)
    got = (int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)), int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)),
           capture.get(cv2.CAP_PROP_FPS))
    log.info("%s: asked for %d × %d at %.0f fps, the camera gives %d × %d at %.1f fps%s", name, WIDTH, HEIGHT, FPS,
             *got, "" if got[:2] == (WIDTH, HEIGHT) else " (scaled to fit 640 × 480)")
    return CaptureSource(capture, name, None)


def open_video(path: str, realtime: bool = True) -> CaptureSource:
    """``video:PATH``: any file OpenCV reads, on its own time line (module docstring)."""
    name = f"video:{path}"
    if not Path(path).is_file():
        raise SourceError(f"{name}: no such file")
    capture = cv2.VideoCapture(path)
    if not capture.isOpened():
        raise SourceError(f"{name}: OpenCV cannot read it as a video")
    fps = capture.get(cv2.CAP_PROP_FPS)
    if not (math.isfinite(fps) and 1.0 <= fps <= 1000.0):
        log.warning("%s: the file gives no usable frame rate (%r): taking %.0f fps", name, fps, FPS)
        fps = FPS
    log.info("%s: %d × %d at %.2f fps, %d frames%s", name, int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)),
             int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT)), fps, int(capture.get(cv2.CAP_PROP_FRAME_COUNT)),
             "" if realtime else ", as fast as decoded")
    return CaptureSource(capture, name, fps, realtime)
