"""The remote site as the operator page shows it: the arm in 3D and the EE camera.

:class:`RemoteSite` gathers, from Zenoh, what the page's 3D view and EE image need, and hands
each item, as the text (JSON) or bytes the browser receives, to a ``push(slot, value)``
callable (the operator view sends the newest value of each slot to every browser; nothing
queues):

* ``model``: the robot's description (``shared.robot_description``), asked for on the
  queryable ``hmi/<robot>/model`` until the site answers (every ``retry_s``), and asked again
  whenever the site's liveliness token ``hmi/<robot>/alive/site`` appears (a restarted site may
  run another arm);
* ``pose``: the joint positions, gripper and mode of every ``RobotState`` (:meth:`on_state`,
  called by the view's telemetry subscriber);
* ``scene``: block, target and grasp from ``hmi/<robot>/scene`` (``SceneState``), when a
  simulated world sends them;
* ``ee``: each EE camera frame from ``hmi/<robot>/camera/ee``: a JSON text with its metadata
  (the ``CameraFrame`` attachment) followed by the JPEG bytes.

Bad payloads (an invalid description, scene, attachment, or a payload that is not a JPEG) are
dropped and counted (:attr:`rejected`), never shown.
"""

from __future__ import annotations

import collections
import json
import logging
import threading
import time
from typing import Callable

from shared import keys, messages
from shared import robot_description as rd

log = logging.getLogger("hmi.station.view")

JPEG_SOI = b"\xff\xd8"
MAX_JPEG_BYTES = 2 * 1024 * 1024


def _json(kind: str, body: dict) -> str:
    return json.dumps({**body, "type": kind}, allow_nan=False)  # the page's kind, not the wire type


class RemoteSite:
    """Model, pose, scene and EE frames of robot ``robot`` for the page (module docstring)."""

    def __init__(self, session, robot: str, push: Callable[[str, object], None], retry_s: float = 2.0):
        self.session, self.robot, self.push, self.retry_s = session, keys.check_robot_id(robot), push, retry_s
        self.description: rd.RobotDescription | None = None
        self.rejected: collections.Counter[str] = collections.Counter()
        self.ee_frames = 0
        self._latest: dict[str, object] = {}
        self._lock = threading.Lock()
        self._ask = threading.Event()
        self._ask.set()
        self._stop = threading.Event()
        self._declared = [
            session.declare_subscriber(keys.scene(robot), self._on_scene),
            session.declare_subscriber(keys.camera(robot, "ee"), self._on_ee_frame),
            session.liveliness().declare_subscriber(keys.alive(robot, "site"), self._on_site_alive, history=True),
        ]
        self._fetcher = threading.Thread(target=self._fetch_model, name="hmi-view-model", daemon=True)
        self._fetcher.start()

    def latest(self) -> dict[str, object]:
        """The newest value of each slot (for a browser that just connected)."""
        with self._lock:
            return dict(self._latest)

    def _offer(self, slot: str, value: object) -> None:
        with self._lock:
            self._latest[slot] = value
        self.push(slot, value)

    def _reject(self, what: str, detail: str) -> None:
        self.rejected[what] += 1
        n = self.rejected[what]
        if n <= 3 or n % 100 == 0:
            log.warning("dropped bad %s #%d for robot %s: %s", what, n, self.robot, detail)

    # -- the robot's description ------------------------------------------------------------
    def _on_site_alive(self, sample) -> None:
        import zenoh

        if sample.kind == zenoh.SampleKind.PUT:
            self._ask.set()

    def _fetch_model(self) -> None:
        """Ask whenever asked to (start, site token back), until a valid description came."""
        while True:
            self._ask.wait()
            if self._stop.is_set():
                return
            self._ask.clear()
            waiting_logged = False
            while not self._query_model() and not self._stop.is_set():
                if not waiting_logged:
                    log.info("no answer on %s yet; asking every %.0f s", keys.model(self.robot), self.retry_s)
                    waiting_logged = True
                self._stop.wait(self.retry_s)

    def _query_model(self) -> bool:
        try:
            replies = list(self.session.get(keys.model(self.robot), timeout=self.retry_s))
        except Exception as exc:  # zenoh.ZError: the session is closing
            log.debug("model query failed: %s", exc)
            return False
        for reply in replies:
            if reply.ok is None:
                continue
            try:
                description = rd.decode(reply.ok.payload.to_bytes())
            except messages.ProtocolError as exc:
                self._reject("model", str(exc))
                continue
            if description != self.description:
                log.info("robot %s: description of %s (%s, %d joints) from %s", self.robot, description.name,
                         description.kinematics, len(description.joints), keys.model(self.robot))
            self.description = description
            self._offer("model", _json("model", messages.to_dict(description)))
            return True
        return False

    # -- the arm, the scene and the EE camera -------------------------------------------------
    def on_state(self, state: messages.RobotState) -> None:
        """The pose of one (valid) RobotState, for the 3D view."""
        self._offer("pose", _json("pose", {"t": state.t, "seq": state.seq, "mode": state.mode, "q_rad": state.q_rad,
                                          "gripper_closed": state.gripper_closed}))

    def _on_scene(self, sample) -> None:
        try:
            scene = messages.decode(sample.payload.to_bytes(), messages.SceneState)
        except messages.ProtocolError as exc:
            self._reject("scene", str(exc))
            return
        self._offer("scene", _json("scene", messages.to_dict(scene)))

    def _on_ee_frame(self, sample) -> None:
        jpeg = sample.payload.to_bytes()
        if sample.attachment is None:
            self._reject("camera frame", "no attachment")
            return
        try:
            meta = messages.decode(sample.attachment.to_bytes(), messages.CameraFrame)
        except messages.ProtocolError as exc:
            self._reject("camera frame", str(exc))
            return
        if not jpeg.startswith(JPEG_SOI) or len(jpeg) > MAX_JPEG_BYTES:
            self._reject("camera frame", f"payload of {len(jpeg)} B is not a JPEG of at most {MAX_JPEG_BYTES} B")
            return
        self.ee_frames += 1
        body = {**messages.to_dict(meta), "bytes": len(jpeg), "rx_t": time.time()}
        self._offer("ee", (_json("ee_frame", body), jpeg))

    def close(self) -> None:
        self._stop.set()
        self._ask.set()
        for entity in self._declared:
            entity.undeclare()
        self._declared = []
        self._fetcher.join(timeout=5.0)
