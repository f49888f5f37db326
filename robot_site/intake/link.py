"""The link to the operator station: hand samples and e-stops taken in from Zenoh and admitted
(the mode they lead to is :mod:`robot_site.intake.modes`'s).

:class:`HandLink` is the Zenoh side. Hand samples are not decoded one by one as they come: they
wait in a bounded ring in Zenoh's native layer (``zenoh.handlers.RingChannel``, the newest
``HAND_RING_CAPACITY`` kept, older ones overwritten), and the control loop drains it once per
cycle (``take()``) and decodes newest first until one passes admission; the older ones of that
drain are passed over unexamined. So however fast samples come, the site decodes about one per
cycle and always acts on the newest, and a flood cannot queue work in Python (draining costs
about 2 µs per waiting sample, at most ``HAND_RING_CAPACITY`` a cycle). ``superseded``
counts the station's samples that were never used, from the gaps in ``seq`` between the samples
used (overwritten in the ring, passed over, or lost on the way). E-stops have their own lossless
FIFO (``zenoh.handlers.FifoChannel``: when full, Zenoh waits rather than drop), drained every
cycle into the pending queue as far as it has room (``take_estop()``), so a hand flood cannot
delay an e-stop by more than one control period. The station's liveliness token ``hmi/<robot>/alive/station`` is
watched with a callback (rare events).

Admission: every rejected payload is dropped and counted: not a valid ``HandSample``
(``shared.messages.decode``), replayed or out of order (``seq`` not above the last accepted one),
stale (captured more than ``max_age_s`` ago) or from the future (more than ``max_future_s``
ahead: the clocks of station and site must agree to that, e.g. by NTP). A station that restarts
(its token reappears, or its ``seq`` starts again with a capture time ``restart_after_s`` newer
than the last) is followed. E-stop releases are checked the same way per source. A valid e-stop
*engage* is always honoured, however late, early or out of order it comes (logged, and counted in
``late_engages``), because stopping is the safe direction: an engage delayed past ``max_age_s`` by
a congested link or a stalled host, or stamped by an operator's clock that is off, must still
stop the arm (ISO 13850: the emergency stop overrides every other function), while a replayed
engage can do no more than stop it again. Such an engage leaves its source's order as it was, so
the operator's next release is still taken. E-stops are queued in order, so an engage is never
lost behind a release: a release right behind a pending release
changes nothing and is not queued again, so a flood of releases cannot push an engage out of the
bounded queue. The order of at most ``MAX_ESTOP_SOURCES`` sources is remembered (the ones
accepted last; a rejected message from an unknown source adds nothing), so random source names
cannot grow the site's memory.

E-stop authority (:class:`EStopAuthority`; ISO 13850, IEC 60204-1 §9.2.5.4: the reset of an
emergency stop is deliberate and made by whoever has the right): anyone may engage. An admitted
release on ``hmi/<robot>/estop`` is taken only from a source that engaged, and clears that
source's e-stop alone; the release that clears the last one is queued, so the mode machine sees
only "latched" and "released". A release from a source that has not engaged while others have
is refused: logged and counted (``refused_releases``), never queued. A release on
``hmi/<robot>/estop/override`` clears every source's e-stop; the right to put there is the
router's access control, granted in the shipped secure configs to the ``safety`` user alone
(docs/protocol.md, "E-stop authority"). At most ``MAX_ESTOP_SOURCES`` engaged sources are kept
by name; beyond that only an override releases.

Recovery requests: an admitted release on ``hmi/<robot>/estop/recover`` (the same right as the
override, the router's access control) asks the site to clear its FAULT where the cause is gone
(``take_recovery()``; what is done with it is the controller's); an engage there is an ordinary
engage. At most ``MAX_PENDING_RECOVERIES`` wait: more from a flood are dropped and counted.
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from typing import Callable, NamedTuple

from robot_site.config import LinkConfig
from shared import keys
from shared.messages import EStop, HandSample, Message, ProtocolError, Rejection, decode

log = logging.getLogger(__name__)

MAX_PENDING_ESTOPS = 64
#: hand payloads kept in Zenoh's native ring between two control cycles (the newest kept): a
#: stall of 50 ms at 5,000 payloads/s, or one 2 ms cycle of a 128,000/s flood
HAND_RING_CAPACITY = 256
#: at most this many hand payloads are decoded per cycle (newest first): a flood of invalid
#: payloads costs the loop a bounded time (≈ 4 µs each)
MAX_HAND_DECODES_PER_CYCLE = 64
#: e-stop payloads waiting in their lossless FIFO (Zenoh waits when it is full)
ESTOP_FIFO_CAPACITY = 256
MAX_ESTOP_SOURCES = 64
#: recovery requests waiting for the control loop (one is enough; a few more are taken in order)
MAX_PENDING_RECOVERIES = 4


class _Admission:
    """Order and freshness of one sender's messages: ``seq`` strictly rising, time plausible."""

    def __init__(self, config: LinkConfig):
        self.config = config
        self.last_seq: int | None = None
        self.last_t: float | None = None

    def check(self, seq: int, t: float, now: float) -> Rejection | None:
        cfg = self.config
        if now - t > cfg.max_age_s:
            return Rejection.STALE
        if t - now > cfg.max_future_s:
            return Rejection.FUTURE
        if self.last_seq is not None and seq <= self.last_seq:
            if t < self.last_t + cfg.restart_after_s:
                return Rejection.REPLAYED
            log.info("sender restarted (seq %d after %d)", seq, self.last_seq)
        elif self.last_t is not None and t <= self.last_t:
            return Rejection.REPLAYED
        self.last_seq, self.last_t = seq, t
        return None


class EStopAuthority:
    """Which sources hold the e-stop engaged; whether a release may be queued (module docstring)."""

    def __init__(self):
        self.engaged: dict[str, None] = {}  # an ordered set of source names
        #: more engaged sources than are kept by name: only an override releases
        self.overflowed = False
        self.refused_releases = 0
        self.override_releases = 0

    def holders(self) -> str:
        """Who holds the e-stop, for the log: the first three names and how many more."""
        names = list(self.engaged)
        parts = names[:3] + ([f"{len(names) - 3} more"] if len(names) > 3 else [])
        return ", ".join(parts + (["sources not named"] if self.overflowed else []))

    def engage(self, source: str) -> None:
        self.engaged.pop(source, None)
        if len(self.engaged) < MAX_ESTOP_SOURCES:
            self.engaged[source] = None
        elif not self.overflowed:
            self.overflowed = True
            log.warning("e-stop engaged by more than %d sources: only an override releases it", MAX_ESTOP_SOURCES)

    def release(self, estop: EStop, override: bool) -> bool:
        """Record ``estop`` (a release); True if it leaves no e-stop engaged and so is queued."""
        if override:
            if self.engaged or self.overflowed:
                self.override_releases += 1
                log.warning("e-stop OVERRIDE release by %s clears %s", estop.source, self.holders())
            self.engaged.clear()
            self.overflowed = False
            return True
        if not self.engaged and not self.overflowed:
            return True  # nothing engaged: it changes nothing (the mode machine ignores it)
        if estop.source not in self.engaged:
            self.refused_releases += 1
            n = self.refused_releases
            if n <= 3 or n % 100 == 0:
                log.warning("e-stop release #%d by %s refused: engaged by %s, each must release its own (or an "
                            "override)", n, estop.source, self.holders())
            return False
        del self.engaged[estop.source]
        if self.engaged or self.overflowed:
            log.warning("e-stop released by %s; still engaged by %s", estop.source, self.holders())
            return False
        return True


class Intake(NamedTuple):
    """What one control cycle takes in (:meth:`HandLink.intake`), in the order of
    :meth:`SiteController.step <robot_site.control.controller.SiteController.step>`'s arguments: the
    newest admissible hand sample, the station's presence, the oldest pending e-stop and recovery
    request (each None if there is none)."""

    sample: HandSample | None
    station_alive: bool
    estop: EStop | None
    recovery: EStop | None


class HandLink:
    """Newest valid hand sample, pending e-stops and the station's presence (module docstring).

    ``session=None`` builds the admission logic without Zenoh: ``receive_hand`` /
    ``receive_estop`` admit one payload each (what draining the Zenoh channels calls).
    """

    def __init__(self, session, robot: str = keys.DEFAULT_ROBOT, config: LinkConfig | None = None,
                 clock: Callable[[], float] = time.time):
        self.config = config or LinkConfig()
        self.robot = keys.check_robot_id(robot)
        self._clock = clock
        self._lock = threading.Lock()  # the liveliness callback against the control loop
        self._newest: HandSample | None = None
        self._last_used_seq: int | None = None
        self._hand_order = _Admission(self.config)
        self._estops: collections.deque[EStop] = collections.deque(maxlen=MAX_PENDING_ESTOPS)
        self._recoveries: collections.deque[EStop] = collections.deque()
        #: recovery requests dropped because ``MAX_PENDING_RECOVERIES`` were waiting
        self.dropped_recoveries = 0
        self._estop_order: dict[str, _Admission] = {}
        self.authority = EStopAuthority()
        self.station_alive = False
        #: payloads taken out of the Zenoh channels (hand, e-stop)
        self.received = {"hand": 0, "estop": 0}
        self.accepted = 0
        self.superseded = 0
        self.unexamined = 0
        self.rejected = 0
        self.rejected_by_reason: collections.Counter[str] = collections.Counter()
        #: valid e-stop engages honoured although late, early or out of order (module docstring)
        self.late_engages = 0
        self._hand_channel = self._estop_channel = self._override_channel = self._recover_channel = None
        self._declared = []
        if session is not None:
            import zenoh

            self._hand_channel = session.declare_subscriber(keys.hand(robot), zenoh.handlers.RingChannel(HAND_RING_CAPACITY))
            self._estop_channel = session.declare_subscriber(keys.estop(robot), zenoh.handlers.FifoChannel(ESTOP_FIFO_CAPACITY))
            self._override_channel = session.declare_subscriber(keys.estop_override(robot),
                                                                zenoh.handlers.FifoChannel(ESTOP_FIFO_CAPACITY))
            self._recover_channel = session.declare_subscriber(keys.estop_recover(robot),
                                                               zenoh.handlers.FifoChannel(ESTOP_FIFO_CAPACITY))
            self._declared = [
                self._hand_channel, self._estop_channel, self._override_channel, self._recover_channel,
                session.liveliness().declare_subscriber(keys.alive(robot, "station"), self._on_alive, history=True),
            ]

    def _on_alive(self, sample) -> None:
        import zenoh

        alive = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            if alive and not self.station_alive:
                self._hand_order = _Admission(self.config)  # a new station session may restart seq
            self.station_alive = alive
        log.info("station liveliness token %s", "present" if alive else "gone")

    def _reject(self, reason: str, detail: str) -> None:
        self.rejected += 1
        self.rejected_by_reason[reason] += 1
        n = self.rejected_by_reason[reason]
        if n <= 3 or n % 100 == 0:
            log.warning("rejected payload #%d (%s): %s", n, reason, detail)

    def _admit(self, payload: bytes, cls: type[Message], accept: Callable[[Message], None]) -> bool:
        """Decode, check order and freshness, and ``accept`` the message; False if it was rejected."""
        try:
            msg = decode(payload, expect=cls)
        except ProtocolError as exc:
            self._reject(Rejection.INVALID, str(exc))
            return False
        with self._lock:
            if cls is HandSample:
                order, t = self._hand_order, msg.t_capture
            else:
                order, t = self._estop_order.pop(msg.source, None) or _Admission(self.config), msg.t
            problem = order.check(msg.seq, t, self._clock())
        if cls is EStop and (problem is None or order.last_seq is not None):
            self._remember_estop_source(msg.source, order)
        if problem is not None and cls is EStop and msg.engage:  # stopping is always safe
            self.late_engages += 1
            log.warning("e-stop ENGAGE from %s honoured although %s (seq %d stamped %.3f)", msg.source, problem,
                        msg.seq, t)
            problem = None
        if problem is not None:
            self._reject(problem, f"{cls.TYPE} seq {msg.seq} stamped {t:.3f}")
            return False
        accept(msg)
        return True

    def _remember_estop_source(self, source: str, order: _Admission) -> None:
        """Keep ``source``'s order as the most recent one, forgetting the oldest beyond the bound."""
        self._estop_order[source] = order
        if len(self._estop_order) > MAX_ESTOP_SOURCES:
            del self._estop_order[next(iter(self._estop_order))]

    def _set_newest(self, sample: HandSample) -> None:
        self._newest = sample
        self.accepted += 1

    def _queue_estop(self, estop: EStop, override: bool = False) -> None:
        if estop.engage:
            self.authority.engage(estop.source)
        elif not self.authority.release(estop, override):
            return  # refused, or other sources still hold it (logged by the authority)
        if not estop.engage and self._estops and not self._estops[-1].engage:
            return  # behind a pending release, a release changes nothing
        self._estops.append(estop)
        log.warning("e-stop %s from %s%s", "ENGAGE" if estop.engage else "release", estop.source,
                    f": {estop.reason}" if estop.reason else "")

    def _queue_recovery(self, request: EStop) -> None:
        if request.engage:  # an engage on the recovery key is an engage
            self._queue_estop(request)
        elif len(self._recoveries) >= MAX_PENDING_RECOVERIES:
            self.dropped_recoveries += 1
        else:
            log.warning("recovery requested by %s%s", request.source, f": {request.reason}" if request.reason else "")
            self._recoveries.append(request)

    def receive_hand(self, payload: bytes) -> bool:
        """Admit one hand payload; True if it became the newest sample."""
        return self._admit(payload, HandSample, self._set_newest)

    def receive_estop(self, payload: bytes, override: bool = False) -> bool:
        """Admit one e-stop payload (``override``: from ``hmi/<robot>/estop/override``); True if it
        was admitted (valid; a release fresh and in order). An admitted release is queued only as
        :class:`EStopAuthority` allows."""
        return self._admit(payload, EStop, lambda estop: self._queue_estop(estop, override))

    def receive_recovery(self, payload: bytes) -> bool:
        """Admit one payload of ``hmi/<robot>/estop/recover`` (checked as an e-stop of its source);
        True if it was admitted."""
        return self._admit(payload, EStop, self._queue_recovery)

    def _drain(self, channel, key: str, limit: int) -> list:
        """At most ``limit`` Zenoh samples waiting in ``channel``, oldest first (their payloads are
        copied out only when decoded)."""
        samples = []
        while len(samples) < limit and (sample := channel.try_recv()) is not None:
            samples.append(sample)
        self.received[key] += len(samples)
        return samples

    def intake(self) -> Intake:
        """Once per control cycle: :meth:`take`, the station's presence, :meth:`take_estop` and
        :meth:`take_recovery`, as one value."""
        return Intake(self.take(), self.station_alive, self.take_estop(), self.take_recovery())

    def take(self) -> HandSample | None:
        """The newest admissible sample not taken yet, or None (once per control cycle).

        Drains the hand ring and admits newest first until one passes (at most
        ``MAX_HAND_DECODES_PER_CYCLE`` tried); the older payloads of the drain are passed over
        (``unexamined``). ``superseded`` grows by the ``seq`` gap to the
        sample used before."""
        if self._hand_channel is not None:
            samples = self._drain(self._hand_channel, "hand", HAND_RING_CAPACITY)
            oldest = max(0, len(samples) - MAX_HAND_DECODES_PER_CYCLE)
            self.unexamined += oldest
            for i in range(len(samples) - 1, oldest - 1, -1):
                if self.receive_hand(samples[i].payload.to_bytes()):
                    self.unexamined += i - oldest
                    break
        sample, self._newest = self._newest, None
        if sample is not None:
            if self._last_used_seq is not None and sample.seq > self._last_used_seq:
                self.superseded += sample.seq - self._last_used_seq - 1
            self._last_used_seq = sample.seq
        return sample

    def take_estop(self) -> EStop | None:
        """The oldest pending e-stop message, or None, after admitting the e-stop payloads that
        came, as many as the pending queue has room for (the rest wait, in order, in the FIFO).
        Once per control cycle."""
        if self._estop_channel is not None:
            for sample in self._drain(self._estop_channel, "estop", MAX_PENDING_ESTOPS - len(self._estops)):
                self.receive_estop(sample.payload.to_bytes())
            for sample in self._drain(self._override_channel, "estop", MAX_PENDING_ESTOPS - len(self._estops)):
                self.receive_estop(sample.payload.to_bytes(), override=True)
        return self._estops.popleft() if self._estops else None

    def take_recovery(self) -> EStop | None:
        """The oldest pending recovery request, or None (once per control cycle)."""
        if self._recover_channel is not None:
            for sample in self._drain(self._recover_channel, "estop", MAX_PENDING_RECOVERIES):
                self.receive_recovery(sample.payload.to_bytes())
        return self._recoveries.popleft() if self._recoveries else None

    def counters(self) -> dict:
        """What the link has done since start (for the site's log and telemetry)."""
        return {"received": dict(self.received), "accepted": self.accepted, "superseded": self.superseded,
                "unexamined": self.unexamined, "rejected": self.rejected,
                "rejected_by_reason": dict(self.rejected_by_reason), "late_engages": self.late_engages,
                "estop_engaged_by": list(self.authority.engaged), "refused_releases": self.authority.refused_releases,
                "override_releases": self.authority.override_releases, "dropped_recoveries": self.dropped_recoveries}

    def close(self) -> None:
        for entity in self._declared:
            entity.undeclare()
        self._declared = []
