"""Site cameras streamed to the operator: JPEG frames on ``hmi/<robot>/camera/<name>``.

The operator watched the robot in the paper (§6); here the site sends what its EE camera sees
(paper §5.1: the camera that measures d) so that a person at the station sees it too.

* Payload: the JPEG itself; metadata (``seq``, capture time, size, JPEG quality) in the Zenoh
  attachment as a :class:`shared.messages.CameraFrame` (msgpack). QoS: priority ``DATA_LOW``,
  congestion control ``DROP`` (``shared.session.QOS``): a frame never delays a hand sample or
  the telemetry, and a congested link loses frames, not latency.
* Threads: :class:`CameraStreamer` renders or fetches, scales and encodes on its own thread,
  and only while someone subscribes to the key (Zenoh's matching status); the control loop only
  hands over a snapshot (:meth:`SimulatedFrames.offer`, a few copies).
* Rate and bandwidth: at most ``max_fps`` (default and maximum 15) frames a second and at most
  ``max_bitrate_mbit_s`` (default 2 Mbit/s) over any 1 s window: a frame that would exceed the
  budget is not sent. The JPEG quality (and then the rate) adapts so that frames fit the
  budget: a frame larger than its share ``budget / fps`` lowers the quality by
  ``QUALITY_STEP`` (at ``quality_min``, the rate by 20 %); frames below ``LOW_WATER`` of the
  share raise the quality by half a step, then the rate back towards ``max_fps``.

Sources: :class:`SimulatedFrames` renders the simulated EE camera (the rendering
:class:`~robot_site.camera.ee_camera.SimulatedEECamera` makes for d) at the display size
(default 320 × 240, the same field of view); :class:`VideoFrames` passes on the frames of a
real camera (:class:`~robot_site.camera.ee_camera.VideoCaptureCamera`).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
from typing import Protocol

import cv2
import numpy as np

from robot_site.camera.ee_camera import SimulatedEECamera
from robot_site.config import EECameraConfig, StreamConfig
from shared import keys
from shared.messages import CameraFrame
from shared.session import declare_publisher

log = logging.getLogger(__name__)

QUALITY_STEP = 10
LOW_WATER = 0.6
MIN_FPS = 1.0


class FrameSource(Protocol):
    def frame(self) -> tuple[np.ndarray, float] | None:
        """The newest image (grey or BGR) and its capture time (UNIX s), or None if there is none."""


class SimulatedFrames:
    """The simulated EE camera at display size; :meth:`offer` (control loop) stores the world's
    TCP pose and goal marker, :meth:`frame` (stream thread) renders them."""

    def __init__(self, camera: EECameraConfig, stream: StreamConfig):
        scale_x, scale_y = stream.width_px / camera.width_px, stream.height_px / camera.height_px
        display = dataclasses.replace(camera, width_px=stream.width_px, height_px=stream.height_px,
                                      fx_px=camera.fx_px * scale_x, fy_px=camera.fy_px * scale_y)
        self._camera = SimulatedEECamera(self, display)
        self._lock = threading.Lock()
        self._snapshot: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._marker: tuple[np.ndarray, np.ndarray] | None = None

    def offer(self, t_s: float, world) -> None:
        """Snapshot of ``world`` (a simulated world, :mod:`robot_site.worlds`) at time ``t_s``."""
        centre, R = world.goal_marker()
        with self._lock:
            self._snapshot = (t_s, world.tcp_pose.copy(), centre.copy(), R.copy())

    def goal_marker(self) -> tuple[np.ndarray, np.ndarray]:  # the renderer's view of the world
        return self._marker

    def frame(self) -> tuple[np.ndarray, float] | None:
        with self._lock:
            snapshot = self._snapshot
        if snapshot is None:
            return None
        t_s, tcp_pose, centre, R = snapshot
        self._marker = (centre, R)
        return self._camera.render(tcp_pose), t_s


class VideoFrames:
    """The newest frame of a :class:`~robot_site.camera.ee_camera.VideoCaptureCamera`."""

    def __init__(self, camera):
        self._camera = camera

    def frame(self) -> tuple[np.ndarray, float] | None:
        return self._camera.latest_frame()


class CameraStreamer:
    """Encodes ``source``'s frames and puts them on ``hmi/<robot>/camera/<name>`` (module docstring)."""

    def __init__(self, session, robot: str, name: str, source: FrameSource, config: StreamConfig | None = None,
                 clock=time.time):
        self.config = config or StreamConfig()
        self.config.validate()
        self.key = keys.camera(robot, name)
        self.source = source
        self._clock = clock
        self.budget_bytes_s = self.config.max_bitrate_mbit_s * 1e6 / 8
        self.quality = self.config.quality_max
        self.fps = self.config.max_fps
        self.frames_sent = self.bytes_sent = self.frames_over_budget = 0
        self.encode_s: collections.deque[float] = collections.deque(maxlen=1000)
        self._window: collections.deque[tuple[float, int]] = collections.deque()
        self._publisher = declare_publisher(session, self.key, CameraFrame)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera-stream-{name}", daemon=True)
        self._thread.start()
        log.info("camera stream on %s: ≤ %.0f fps, %d×%d, ≤ %.2f Mbit/s", self.key, self.config.max_fps,
                 self.config.width_px, self.config.height_px, self.config.max_bitrate_mbit_s)

    def _run(self) -> None:
        next_s = time.monotonic()
        while not self._stop.wait(max(0.0, next_s - time.monotonic())):
            next_s = max(next_s + 1.0 / self.fps, time.monotonic())
            if not self._publisher.matching_status.matching:
                continue  # nobody subscribed: no rendering, no encoding
            try:
                got = self.source.frame()
                if got is not None:
                    self._send(*got)
            except Exception:  # a camera or encoder error must not end the stream
                log.exception("camera stream %s: frame failed", self.key)
                self._stop.wait(1.0)

    def _send(self, image: np.ndarray, t_capture_s: float) -> None:
        c = self.config
        t0 = time.perf_counter()
        if image.shape[1] != c.width_px or image.shape[0] != c.height_px:
            image = cv2.resize(image, (c.width_px, c.height_px), interpolation=cv2.INTER_AREA)
        ok, jpeg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        self.encode_s.append(time.perf_counter() - t0)
        if not ok:
            raise ValueError("JPEG encoding failed")
        size, quality = len(jpeg), self.quality
        self._adapt(size)
        now = time.monotonic()
        while self._window and now - self._window[0][0] >= 1.0:
            self._window.popleft()
        if sum(n for _, n in self._window) + size > self.budget_bytes_s:
            self.frames_over_budget += 1
            return
        self._window.append((now, size))
        meta = CameraFrame(seq=self.frames_sent, t=self._clock(), t_capture=t_capture_s, width_px=c.width_px,
                           height_px=c.height_px, quality=quality)
        self._publisher.put(jpeg.tobytes(), attachment=meta.encode())
        self.frames_sent += 1
        self.bytes_sent += size

    def _adapt(self, size: int) -> None:
        """Quality first, then rate, so that a frame fits its share of the budget (module docstring)."""
        c, share = self.config, self.budget_bytes_s / self.fps
        if size > share:
            if self.quality > c.quality_min:
                self.quality = max(c.quality_min, self.quality - QUALITY_STEP)
            else:
                self.fps = max(MIN_FPS, 0.8 * self.fps)
        elif size < LOW_WATER * share:
            if self.quality < c.quality_max:
                self.quality = min(c.quality_max, self.quality + QUALITY_STEP // 2)
            else:
                self.fps = min(c.max_fps, 1.25 * self.fps)

    def stats(self) -> dict:
        enc = np.asarray(self.encode_s) * 1e3
        return {"key": self.key, "frames_sent": self.frames_sent, "bytes_sent": self.bytes_sent,
                "frames_over_budget": self.frames_over_budget, "quality": self.quality, "fps": round(self.fps, 2),
                "encode_median_ms": round(float(np.median(enc)), 3) if enc.size else None}

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        self._publisher.undeclare()


def open_ee_stream(session, robot: str, stream: StreamConfig, camera: EECameraConfig, ee_camera) -> tuple[
        CameraStreamer | None, SimulatedFrames | None]:
    """The EE camera's stream for the site: simulated frames (returned, for the control loop to
    :meth:`~SimulatedFrames.offer` snapshots to) or a real camera's; (None, None) when disabled or
    without a camera (``ee_camera`` None)."""
    if not stream.enabled:
        log.info("camera stream disabled (stream.enabled = false)")
        return None, None
    if ee_camera is None:
        log.info("camera stream off: no EE camera")
        return None, None
    frames = SimulatedFrames(camera, stream) if camera.source == "sim" else None
    return CameraStreamer(session, robot, "ee", frames or VideoFrames(ee_camera), stream), frames
