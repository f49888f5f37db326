"""The operator view: a live web page at the station (docs/operator-view.md).

``hmi-station --view HOST:PORT`` (default ``127.0.0.1:8080``, off with ``--no-view``) serves,
with aiohttp, a page that shows at a glance whether the glove is tracked and what the robot
is doing:

* the live colour image (or, toggled, the depth image, colourised: near red, far blue, no
  reading black) annotated with the CamShift window (rotated rectangle, paper §3.2), the
  markers (filled dot: detected in this frame; ring: the filter's estimate, §4), the hand
  frame (§4.3: x red, y green, z blue, projected with the colour intrinsics) and a big
  TRACKING / LOST banner;
* the robot's telemetry from ``hmi/<robot>/state`` (``RobotState``): mode, AMT scale K and
  distance d (§5.1), gripper, age of the last hand sample at the site, and the link status
  (no telemetry for more than ``link_timeout_s`` = link down);
* a plot of the last ``history_s`` seconds of hand speed (station) and end-effector speed
  (site), and of K and d;
* the remote site (:mod:`operator_station.view.remote_site`): a three.js 3D view of the
  arm from the site's description (``hmi/<robot>/model``) at the joint positions of every
  ``RobotState``, with block and target from ``hmi/<robot>/scene``, and the EE camera's JPEG
  frames from ``hmi/<robot>/camera/ee`` with their age;
* an E-STOP button (also the Esc key) that publishes ``EStop(engage=True,
  source="station-view@<host>")`` on ``hmi/<robot>/estop``, and a RELEASE button (``engage=False``;
  it releases this station's own e-stop: the site then goes to HOLD, unless another source's
  holds, and resumes TRACK on fresh samples; docs/protocol.md, "E-stop authority").

Threads. :class:`OperatorView` is a pipeline consumer: ``view(frame, estimate)``, on the
pipeline's thread, only stores the pair as the newest one (the previous one, if not taken
yet, is dropped: nothing queues). An encoder thread takes the newest pair at most
``max_fps`` times a second, draws the annotations and JPEG-encodes (OpenCV) the kinds of
image some browser is watching (nothing when no browser is connected). The web server runs
in its own thread with its own asyncio event loop; each browser has a WebSocket over which a
sender task pushes the newest JPEG (binary message) and the newest status (JSON text, every
``status_period_s``): a slow browser misses frames, it never makes them pile up.

Without a Zenoh session (``--no-publish``) the page shows the camera only and says so.
A port that cannot be bound is a logged warning and no view (:func:`open_view`), never a
crash. HTTP API: ``GET /`` the page, ``GET /ws`` the WebSocket (client → server
``{"type": "view", "kind": "color" | "depth"}``; server → client: JSON ``status``, ``history``,
``model``, ``pose``, ``scene``, ``ee_frame`` texts, station JPEGs as binary messages, and after
each ``ee_frame`` text its EE camera JPEG), ``POST /api/estop`` and ``POST
/api/release`` (JSON reply; 503 without a session; 403 from a page of another origin).
"""

from __future__ import annotations

import asyncio
import collections
import json
import logging
import math
import socket
import threading
import time
from pathlib import Path
from urllib.parse import urlparse

import cv2
from aiohttp import WSCloseCode, WSMsgType, web

from operator_station.cameras.base import Frame
from operator_station.config import CameraIntrinsics, ViewConfig
from operator_station.pipeline import HandEstimate
from operator_station.view.push import BrowserClient
from operator_station.view.remote_site import RemoteSite
from operator_station.view.render import render
from operator_station.view.speed import SpeedMeter
from shared import keys, messages
from shared.estop import next_seq
from shared.session import declare_publisher

log = logging.getLogger("hmi.station.view")

STATIC_DIR = Path(__file__).with_name("static")
KINDS = ("color", "depth")
#: this station's name as an e-stop source: its RELEASE releases only what it engaged
ESTOP_SOURCE = f"station-view@{socket.gethostname()}"[:messages.MAX_TEXT]


def _num(x, digits: int = 4) -> float | None:
    """A JSON-safe rounded number (None for a missing or non-finite one)."""
    return None if x is None or not math.isfinite(x) else round(float(x), digits)


# ---------------------------------------------------------------------------
# The view
# ---------------------------------------------------------------------------
class OperatorView:
    """The operator view web server and pipeline consumer (module docstring).

    ``session`` (a Zenoh session, or None for camera only) gives the robot's telemetry and
    the E-stop; ``intrinsics`` are the colour camera's, for projecting the hand frame.
    :meth:`start` binds ``host:port`` (port 0: any free one, see :attr:`port`) and returns
    False, having logged why, if it cannot. :meth:`close` stops everything.
    """

    def __init__(self, host: str, port: int, session, robot: str, intrinsics: CameraIntrinsics,
                 config: ViewConfig | None = None) -> None:
        self.host, self.port = host, port
        self.robot = keys.check_robot_id(robot)
        self.session = session
        self.intr = intrinsics
        self.config = config or ViewConfig()
        self.config.validate()
        # pipeline → encoder: the newest (frame, estimate), nothing older
        self._cond = threading.Condition()
        self._newest: tuple[Frame, HandEstimate] | None = None
        self._stopping = False
        self.frames_in = self.frames_dropped = self.frames_encoded = 0
        self.encode_s: collections.deque[float] = collections.deque(maxlen=1000)
        # telemetry (Zenoh callback thread) and the station's side (encoder thread)
        self._lock = threading.Lock()
        self._state: messages.RobotState | None = None
        self._state_rx_s: float | None = None
        self._ee_speed_m_s: float | None = None
        self._ee_meter = SpeedMeter(self.config.speed_window_s)
        self._hand_meter = SpeedMeter(self.config.speed_window_s)
        self._hand: dict = {}
        self.states_received = self.states_rejected = 0
        self._estop_seq = -1
        self._history: collections.deque[dict] = collections.deque(
            maxlen=int(math.ceil(self.config.history_s / self.config.status_period_s)))
        # web server (its own thread and loop)
        self._clients: set[BrowserClient] = set()
        self._wanted: frozenset[str] = frozenset()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._http_thread: threading.Thread | None = None
        self._encoder: threading.Thread | None = None
        self._runner: web.AppRunner | None = None
        self._status_task: asyncio.Task | None = None
        self._subscriber = self._estop_publisher = None
        self.remote: RemoteSite | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    # -- lifecycle --------------------------------------------------------
    def start(self) -> bool:
        """Serve the page; False (logged, nothing left running) if the address cannot be bound."""
        self._loop = asyncio.new_event_loop()
        self._http_thread = threading.Thread(target=self._loop.run_forever, name="hmi-view-http", daemon=True)
        self._http_thread.start()
        try:
            asyncio.run_coroutine_threadsafe(self._serve(), self._loop).result(timeout=10.0)
        except OSError as exc:
            log.warning("operator view disabled: cannot listen on %s:%d: %s", self.host, self.port,
                        exc.strerror or exc)
            self._stop_loop()
            return False
        if self.session is not None:
            self._subscriber = self.session.declare_subscriber(keys.state(self.robot), self._on_state)
            self._estop_publisher = declare_publisher(self.session, keys.estop(self.robot), messages.EStop)
            self.remote = RemoteSite(self.session, self.robot, self._push_remote)
        self._encoder = threading.Thread(target=self._encode_loop, name="hmi-view-encoder", daemon=True)
        self._encoder.start()
        log.info("operator view on %s (%s)", self.url,
                 f"telemetry and E-stop for robot {self.robot}" if self.session is not None
                 else "camera only: no Zenoh session")
        return True

    def close(self) -> None:
        """Stop the encoder, close the browsers' connections and the server, undeclare (idempotent)."""
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        if self._encoder is not None:
            self._encoder.join()
            self._encoder = None
        if self.remote is not None:
            self.remote.close()
            self.remote = None
        for entity in (self._subscriber, self._estop_publisher):
            if entity is not None:
                entity.undeclare()
        self._subscriber = self._estop_publisher = None
        if self._loop is not None and self._runner is not None:
            try:
                asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop).result(timeout=5.0)
            except TimeoutError:
                log.warning("operator view: the web server did not shut down within 5 s; stopping it anyway")
        self._stop_loop()

    def _stop_loop(self) -> None:
        if self._loop is None:
            return
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._http_thread.join()
        self._loop.close()
        self._loop = None

    # -- pipeline side ----------------------------------------------------
    def __call__(self, frame: Frame, estimate: HandEstimate) -> None:
        """Consumer: keep this pair as the newest (dropping an untaken older one); never blocks on encoding."""
        with self._cond:
            self.frames_in += 1
            self.frames_dropped += self._newest is not None
            self._newest = (frame, estimate)
            self._cond.notify()

    def _encode_loop(self) -> None:
        period_s = 1.0 / self.config.max_fps
        next_s = 0.0
        params = [cv2.IMWRITE_JPEG_QUALITY, self.config.jpeg_quality]
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._stopping or self._newest is not None)
                delay = next_s - time.monotonic()
                if delay > 0:  # frames that arrive meanwhile replace the newest: ≤ max_fps encoded
                    self._cond.wait_for(lambda: self._stopping, timeout=delay)
                if self._stopping:
                    return
                (frame, estimate), self._newest = self._newest, None
            next_s = time.monotonic() + period_s
            self._observe_hand(estimate)
            for kind in self._wanted:
                t0 = time.perf_counter()
                ok, jpeg = cv2.imencode(".jpg", render(frame, estimate, kind, self.intr, self.config), params)
                self.encode_s.append(time.perf_counter() - t0)
                if ok:
                    self.frames_encoded += 1
                    self._loop.call_soon_threadsafe(self._push_frame, kind, jpeg.tobytes())

    def _observe_hand(self, estimate: HandEstimate) -> None:
        speed = None
        if estimate.tracking:
            speed = self._hand_meter.update(estimate.t_capture_s, estimate.position_m)
        else:
            self._hand_meter.reset()
        hand = {"tracking": bool(estimate.tracking), "frame": int(estimate.frame),
                "grip_closed": bool(estimate.grip_closed), "aperture_m": _num(estimate.aperture_m),
                "speed_m_s": _num(speed), "pipeline_ms": _num(1e3 * estimate.timings_s.get("total", math.nan), 3),
                "error": estimate.error}
        with self._lock:
            self._hand = hand

    # -- telemetry and E-stop (Zenoh) -------------------------------------
    def _on_state(self, sample) -> None:
        try:
            state = messages.decode(sample.payload.to_bytes(), messages.RobotState)
        except messages.ProtocolError as exc:
            with self._lock:
                self.states_rejected += 1
                n = self.states_rejected
            if n <= 3 or n % 100 == 0:
                log.warning("dropped bad telemetry #%d on %s: %s", n, keys.state(self.robot), exc)
            return
        with self._lock:
            self.states_received += 1
            self._state, self._state_rx_s = state, time.monotonic()
            self._ee_speed_m_s = self._ee_meter.update(state.t, state.ee_position_m)
        if self.remote is not None:
            self.remote.on_state(state)

    def publish_estop(self, engage: bool) -> messages.EStop:
        """Publish an engage (True) or release (False) on ``hmi/<robot>/estop``; returns the message.

        ``seq`` is the UNIX time in µs (or one more than the last), so it keeps rising across
        restarts of the station, as the site's per-source order check wants."""
        with self._lock:
            self._estop_seq = next_seq(self._estop_seq)
            msg = messages.EStop(seq=self._estop_seq, t=time.time(), engage=engage, source=ESTOP_SOURCE,
                                 reason="E-STOP button on the operator view" if engage else
                                 "RELEASE button on the operator view")
        self._estop_publisher.put(msg.encode())
        log.warning("operator view: e-stop %s published on %s", "ENGAGE" if engage else "release",
                    keys.estop(self.robot))
        return msg

    def status(self) -> dict:
        """The page's status: robot telemetry, link, the station's tracking, one plot point."""
        now = time.time()
        with self._lock:
            state, rx_s, ee_speed, hand = self._state, self._state_rx_s, self._ee_speed_m_s, dict(self._hand)
            received, rejected = self.states_received, self.states_rejected
        age_s = None if rx_s is None else time.monotonic() - rx_s
        link_up = age_s is not None and age_s <= self.config.link_timeout_s
        robot = None
        if state is not None:
            robot = {"mode": state.mode, "reason": state.reason, "amt_scale": _num(state.amt_scale),
                     "distance_m": _num(state.distance_m), "gripper_closed": state.gripper_closed,
                     "hand_age_s": _num(state.hand_age_s), "ee_speed_m_s": _num(ee_speed),
                     "ee_position_m": [_num(x) for x in state.ee_position_m],
                     "min_distance_m": _num(state.min_distance_m), "closest_pair": state.closest_pair,
                     "slowed": [str(reason) for reason in state.slowed]}
        point = {"t": round(now, 3), "hand_m_s": hand.get("speed_m_s"),
                 "ee_m_s": robot["ee_speed_m_s"] if link_up else None,
                 "K": robot["amt_scale"] if link_up else None, "d_m": robot["distance_m"] if link_up else None}
        return {
            "type": "status", "t": round(now, 3), "robot_id": self.robot,
            "telemetry": self.session is not None,
            "note": None if self.session is not None else
            "No Zenoh session (--no-publish): camera only; no robot state, no E-stop.",
            "link": "none" if self.session is None else ("up" if link_up else "down"),
            "telemetry_age_s": _num(age_s, 3), "states_received": received, "states_rejected": rejected,
            "robot": robot, "hand": hand, "point": point,
            "site_view": None if self.remote is None else {
                "model": None if self.remote.description is None else self.remote.description.name,
                "ee_frames": self.remote.ee_frames, "rejected": dict(self.remote.rejected)},
            "view": {"frames_in": self.frames_in, "frames_encoded": self.frames_encoded,
                     "frames_dropped": self.frames_dropped, "max_fps": self.config.max_fps},
        }

    # -- web server (loop thread) -----------------------------------------
    async def _serve(self) -> None:
        app = web.Application()
        app.add_routes([
            web.get("/", self._index), web.get("/ws", self._websocket),
            web.post("/api/estop", self._estop), web.post("/api/release", self._estop),
            web.static("/static", STATIC_DIR),
        ])
        runner = web.AppRunner(app, access_log=None, shutdown_timeout=1.0)
        await runner.setup()
        try:
            site = web.TCPSite(runner, self.host, self.port)
            await site.start()
        except BaseException:
            await runner.cleanup()
            raise
        self._runner = runner
        self.port = runner.addresses[0][1]
        self._status_task = asyncio.get_running_loop().create_task(self._status_loop())

    async def _shutdown(self) -> None:
        self._status_task.cancel()
        for client in list(self._clients):
            await client.ws.close(code=WSCloseCode.GOING_AWAY, message=b"station stopping")
        await self._runner.cleanup()
        self._runner = None

    async def _index(self, request: web.Request) -> web.FileResponse:
        return web.FileResponse(STATIC_DIR / "index.html")

    async def _status_loop(self) -> None:
        while True:
            try:
                status = self.status()
                self._history.append(status["point"])
                text = json.dumps(status, allow_nan=False)
                for client in self._clients:
                    client.offer("status", text)
            except Exception:  # a status that cannot be made must not end the updates
                log.exception("operator view: status update failed")
            await asyncio.sleep(self.config.status_period_s)

    def _push_remote(self, slot: str, value: object) -> None:
        """From a Zenoh thread: offer the remote site's newest ``slot`` to every browser."""
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._offer_all, slot, value)

    def _offer_all(self, slot: str, value: object) -> None:
        for client in self._clients:
            client.offer(slot, value)

    def _push_frame(self, kind: str, jpeg: bytes) -> None:
        for client in self._clients:
            if client.kind == kind:
                client.offer("frame", jpeg)

    def _update_wanted(self) -> None:
        self._wanted = frozenset(c.kind for c in self._clients)

    async def _websocket(self, request: web.Request) -> web.WebSocketResponse:
        # JPEGs do not deflate: no per-message compression; a stuck browser gets 1 s to close
        ws = web.WebSocketResponse(heartbeat=5.0, max_msg_size=4096, compress=False, timeout=1.0)
        await ws.prepare(request)
        client = BrowserClient(ws)
        await ws.send_str(json.dumps({"type": "history", "history_s": self.config.history_s,
                                      "points": list(self._history)}))
        self._clients.add(client)
        self._update_wanted()
        for slot, value in (self.remote.latest() if self.remote is not None else {}).items():
            client.offer(slot, value)
        pump = asyncio.get_running_loop().create_task(client.pump())
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    self._on_client_message(client, msg.data)
        finally:
            self._clients.discard(client)
            self._update_wanted()
            pump.cancel()
        return ws

    def _on_client_message(self, client: BrowserClient, text: str) -> None:
        try:
            msg = json.loads(text)
            kind = msg["kind"] if isinstance(msg, dict) and msg.get("type") == "view" else None
        except (ValueError, KeyError):
            kind = None
        if kind not in KINDS:
            log.debug("ignored a bad message from a browser: %.80r", text)
            return
        client.kind = kind
        self._update_wanted()

    async def _estop(self, request: web.Request) -> web.Response:
        engage = request.path == "/api/estop"
        origin = request.headers.get("Origin")
        if origin is not None and urlparse(origin).netloc != request.host:
            return web.json_response({"ok": False, "error": f"refused: a page from {origin}"}, status=403)
        if self._estop_publisher is None:
            return web.json_response({"ok": False, "error": "no Zenoh session (--no-publish)"}, status=503)
        msg = await asyncio.get_running_loop().run_in_executor(None, self.publish_estop, engage)
        return web.json_response({"ok": True, "engage": msg.engage, "seq": msg.seq, "key": keys.estop(self.robot)})


def open_view(address: tuple[str, int], session, robot: str, intrinsics: CameraIntrinsics,
              config: ViewConfig | None = None) -> OperatorView | None:
    """A started :class:`OperatorView` on ``address``, or None (warning logged) if it cannot listen there."""
    view = OperatorView(*address, session, robot, intrinsics, config)
    return view if view.start() else None
