"""Sample admission (HandLink without Zenoh) and the ModeMachine mode machine."""

from __future__ import annotations

import msgpack

from robot_site.config import LinkConfig
from robot_site.intake.link import HandLink
from robot_site.intake.modes import ModeMachine
from shared.messages import EStop, Mode
from tests.support.site import hand_sample

NOW = 1_700_000_000.0


def _link(now=NOW):
    clock = {"t": now}
    return HandLink(None, "arm0", LinkConfig(), clock=lambda: clock["t"]), clock


def test_only_the_newest_valid_sample_is_kept():
    link, clock = _link()
    assert link.receive_hand(hand_sample(1, NOW - 0.04).encode()) and link.take().seq == 1
    for seq in range(2, 5):
        assert link.receive_hand(hand_sample(seq, NOW - 0.01 * (5 - seq)).encode())
    got = link.take()
    assert got.seq == 4 and link.take() is None
    # 2 and 3 were never used: superseded, counted from the seq gap
    assert link.accepted == 4 and link.superseded == 2 and link.rejected == 0


def test_rejected_payloads_are_dropped_and_counted():
    link, clock = _link()
    assert link.receive_hand(hand_sample(10, NOW).encode())
    bad = [
        b"\x00garbage",                                                # not msgpack
        msgpack.packb({"v": [1, 0], "type": "hand", "seq": 11}),       # fields missing
        EStop(seq=1, t=NOW, engage=True, source="x").encode(),         # wrong type on the hand key
        hand_sample(10, NOW + 0.001).encode(),                         # replayed seq
        hand_sample(9, NOW + 0.002).encode(),                          # out of order
        hand_sample(11, NOW - 2.0).encode(),                           # stale
        hand_sample(12, NOW + 5.0).encode(),                           # from the future
    ]
    for payload in bad:
        assert not link.receive_hand(payload)
    assert link.rejected == len(bad)
    assert link.rejected_by_reason == {"invalid": 3, "replayed or out of order": 2, "stale": 1, "future": 1}
    assert link.take().seq == 10  # the good sample is untouched


def test_station_restart_is_followed():
    link, clock = _link()
    assert link.receive_hand(hand_sample(500, NOW).encode())
    clock["t"] = NOW + 3.0
    assert link.receive_hand(hand_sample(0, NOW + 3.0).encode())  # new station, seq from 0
    assert link.take().seq == 0


def test_estops_are_queued_in_order_and_checked_per_source():
    link, clock = _link()
    engage = EStop(seq=1, t=NOW, engage=True, source="panel", reason="test")
    release = EStop(seq=2, t=NOW + 0.001, engage=False, source="panel")
    assert link.receive_estop(engage.encode()) and link.receive_estop(release.encode())
    assert not link.receive_estop(release.encode())  # a replayed release is rejected
    assert link.receive_estop(EStop(seq=1, t=NOW, engage=True, source="web").encode())  # other source
    assert [e.engage for e in iter(link.take_estop, None)] == [True, False, True]
    assert link.late_engages == 0 and link.rejected_by_reason == {"replayed or out of order": 1}


def test_a_valid_engage_is_honoured_however_late_early_or_out_of_order():
    """Stopping is the safe direction: a late engage (a congested link, a stalled site, an
    operator's clock that is off) still stops the arm; a release must be fresh and in order."""
    link, clock = _link()
    assert link.receive_estop(EStop(seq=5, t=NOW, engage=False, source="panel").encode())
    late = [EStop(seq=6, t=NOW - 3.0, engage=True, source="panel"),    # stale
            EStop(seq=7, t=NOW + 5.0, engage=True, source="panel"),    # from the future
            EStop(seq=2, t=NOW, engage=True, source="panel"),          # out of order
            EStop(seq=1, t=NOW - 60.0, engage=True, source="desk")]    # stale, from an unknown source
    for estop in late:
        assert link.receive_estop(estop.encode())
    bad_releases = [EStop(seq=8, t=NOW - 3.0, engage=False, source="panel"),
                    EStop(seq=9, t=NOW + 5.0, engage=False, source="panel"),
                    EStop(seq=4, t=NOW + 0.001, engage=False, source="panel")]
    for estop in bad_releases:
        assert not link.receive_estop(estop.encode())
    assert link.late_engages == 4 and link.rejected == 3
    assert link.rejected_by_reason == {"stale": 1, "future": 1, "replayed or out of order": 1}
    # the late engages left the source's order alone: the operator's next release is taken
    assert link.receive_estop(EStop(seq=6, t=NOW + 0.002, engage=False, source="panel").encode())
    # desk engaged too: its e-stop holds until desk releases it (each source releases its own)
    assert link.authority.engaged == {"desk": None}
    assert link.receive_estop(EStop(seq=2, t=NOW + 0.003, engage=False, source="desk").encode())
    assert [e.engage for e in iter(link.take_estop, None)] == [False, True, True, True, True, False]
    assert link.counters()["late_engages"] == 4


def test_hold_on_dropout_modes():
    wd = ModeMachine(LinkConfig(timeout_s=0.15, resume_samples=3))
    t = 10.0
    assert wd.mode == Mode.HOLD and wd.reason == "waiting for hand samples"
    for i in range(2):
        assert wd.update(t + i * 0.033, hand_sample(i, t)) == Mode.HOLD
    assert wd.update(t + 0.066, hand_sample(2, t)) == Mode.TRACK
    assert wd.update(t + 0.066 + 0.14) == Mode.TRACK          # within the timeout
    assert wd.update(t + 0.066 + 0.16) == Mode.HOLD           # beyond it
    assert "no fresh hand sample" in wd.reason
    # untracked samples never count; station loss holds at once
    t = 20.0
    for i in range(5):
        wd.update(t + i * 0.033, hand_sample(i, t, tracking=False))
    assert wd.mode == Mode.HOLD and wd.reason == "hand not tracked by the station"
    for i in range(3):
        wd.update(t + 0.2 + i * 0.033, hand_sample(i, t))
    assert wd.mode == Mode.TRACK
    assert wd.update(t + 0.3, hand_sample(9, t), station_alive=False) == Mode.HOLD


def test_estop_latches_until_released():
    wd = ModeMachine()
    for i in range(3):
        wd.update(1.0 + i * 0.03, hand_sample(i, 1.0))
    assert wd.mode == Mode.TRACK
    assert wd.update(1.1, estop=EStop(seq=1, t=1.1, engage=True, source="panel", reason="hand in cell")) == Mode.ESTOP
    assert wd.reason == "e-stop by panel: hand in cell"
    for i in range(10):  # samples keep coming: still latched
        assert wd.update(1.1 + i * 0.03, hand_sample(10 + i, 1.1)) == Mode.ESTOP
    assert wd.update(1.5, estop=EStop(seq=2, t=1.5, engage=False, source="panel")) == Mode.HOLD
    for i in range(3):
        wd.update(1.5 + i * 0.03, hand_sample(30 + i, 1.5))
    assert wd.mode == Mode.TRACK
