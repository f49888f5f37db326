"""The site's intake through a real router: hand samples wait in Zenoh's native ring
(newest kept) and are decoded newest first; e-stops have a lossless FIFO, drained every cycle.
The router has no cap on the hand stream here: the bursts are for the site's ring."""

from __future__ import annotations

import contextlib
import time

import zenoh

from robot_site.config import LinkConfig
from robot_site.intake.link import HAND_RING_CAPACITY, MAX_HAND_DECODES_PER_CYCLE, HandLink
from shared import keys, session
from shared.messages import EStop, HandSample
from tests.support.site import hand_sample


@contextlib.contextmanager
def _station_and_link(endpoint: str, robot: str):
    """A station's session and the site's HandLink on its own session, both through the router."""
    settings = session.ZenohSettings(connect=[endpoint])
    station, site = session.open_session(settings), session.open_session(settings)
    link = HandLink(site, robot, LinkConfig(max_age_s=30.0))
    try:
        yield station, link
    finally:
        link.close()
        station.close()
        site.close()


def _lossless_publisher(zs, key: str):
    """A publisher that waits rather than drops under congestion: the test is about the site's
    ring, not about what the transport drops of a burst."""
    return zs.declare_publisher(key, congestion_control=zenoh.CongestionControl.BLOCK)


def test_a_burst_leaves_only_the_newest_samples_and_the_newest_is_used(uncapped_router_endpoint):
    with _station_and_link(uncapped_router_endpoint, "ring0") as (station, link):
        pub = _lossless_publisher(station, keys.hand("ring0"))
        time.sleep(0.5)  # declarations propagate through the router
        now = time.time()
        pub.put(hand_sample(0, now).encode())
        deadline = time.monotonic() + 10.0
        while (first := link.take()) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert first is not None and first.seq == 0
        burst = 5 * HAND_RING_CAPACITY
        for seq in range(1, burst + 1):  # far more than the ring holds, with nobody draining it
            pub.put(hand_sample(seq, now + 1e-4 * seq).encode())
        time.sleep(1.0)
        used = link.take()
        assert used is not None and used.seq == burst  # the newest one
        # the ring kept at most its capacity; only one payload was decoded for it
        assert link.received["hand"] <= 1 + HAND_RING_CAPACITY
        assert link.unexamined == link.received["hand"] - 2 and link.rejected == 0
        assert link.superseded == burst - 1  # every sample between the two used, from the seq gap
        assert link.take() is None


def test_decoding_per_cycle_is_bounded_under_a_flood_of_invalid_payloads(uncapped_router_endpoint):
    with _station_and_link(uncapped_router_endpoint, "ring1") as (station, link):
        pub = _lossless_publisher(station, keys.hand("ring1"))
        time.sleep(0.5)
        pub.put(hand_sample(0, time.time()).encode())
        for _ in range(HAND_RING_CAPACITY - 1):
            pub.put(b"\xc1 not a message")
        time.sleep(1.0)
        assert link.take() is None  # the good one is beyond the decoding bound of one cycle
        assert link.rejected == MAX_HAND_DECODES_PER_CYCLE
        assert link.unexamined == HAND_RING_CAPACITY - MAX_HAND_DECODES_PER_CYCLE


def test_no_estop_is_lost_and_each_waits_at_most_its_turn(uncapped_router_endpoint):
    with _station_and_link(uncapped_router_endpoint, "fifo0") as (station, link):
        estop_pub = session.declare_publisher(station, keys.estop("fifo0"), EStop)
        hand_pub = session.declare_publisher(station, keys.hand("fifo0"), HandSample)
        time.sleep(0.5)
        now = time.time()
        n = 600  # more than the FIFO holds: Zenoh waits for room rather than drop one
        for seq in range(n):  # interleaved with a hand stream
            hand_pub.put(hand_sample(seq, now + 1e-4 * seq).encode())
            estop_pub.put(EStop(seq=seq, t=now + 1e-4 * seq, engage=seq % 2 == 0, source="panel").encode())
        pending = []
        deadline = time.monotonic() + 15.0
        while len(pending) < n and time.monotonic() < deadline:  # one control cycle after another
            link.take()
            if (e := link.take_estop()) is not None:
                pending.append(e.seq)
            time.sleep(0.002)
        assert link.received["estop"] == n and link.rejected == 0
        assert pending == list(range(n))  # every one, in order (engage, release, engage, ...)
