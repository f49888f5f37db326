"""Fuzzing: random and mutated payloads at a running ``hmi-site`` through a real router,
with a legitimate station interleaved (``experiment.hardening.fuzz``; the long run is ``hmi-bench fuzz``),
and the admission fixes the fuzzing asked for (HandLink without Zenoh)."""

from __future__ import annotations

import collections

import pytest

from experiment.hardening import fuzz, fuzz_oracle, fuzz_payloads
from experiment.live import LiveSite
from robot_site.config import LinkConfig
from robot_site.intake.link import MAX_ESTOP_SOURCES, MAX_PENDING_ESTOPS, HandLink
from shared.messages import EStop, Rejection
from tests.support.site import hand_sample

NOW = 1_700_000_000.0


def test_the_fuzzer_predicts_the_sites_admission():
    cfg = LinkConfig()
    verdict = lambda seq, t, last=(10, NOW - 0.01): fuzz_oracle.order_verdict(seq, t, *last, NOW, cfg)  # noqa: E731
    assert verdict(11, NOW) == fuzz_oracle.ACCEPTED
    assert verdict(10, NOW) == verdict(3, NOW - 0.2) == verdict(12, NOW - 0.05) == fuzz_oracle.REPLAYED
    assert verdict(11, NOW - 0.6) == fuzz_oracle.STALE and verdict(11, NOW + 0.35) == fuzz_oracle.FUTURE
    assert verdict(11, NOW - 0.4) is None and verdict(11, NOW + 0.2) is None  # delivery time decides
    for seq, t in ((11, NOW), (10, NOW), (3, NOW - 0.2), (11, NOW - 0.6), (11, NOW + 0.35)):
        expected = verdict(seq, t)
        link = HandLink(None, "arm0", cfg, clock=lambda: NOW)
        link.receive_hand(hand_sample(10, NOW - 0.01).encode())
        assert link.receive_hand(hand_sample(seq, t).encode()) == (expected == fuzz_oracle.ACCEPTED)
        assert expected == fuzz_oracle.ACCEPTED or link.rejected_by_reason == {expected: 1}


def test_estop_sources_cannot_grow_the_sites_memory():
    link = HandLink(None, "arm0", LinkConfig(), clock=lambda: NOW)
    for k in range(1000):  # stale releases from ever new sources: rejected, nothing remembered
        assert not link.receive_estop(EStop(seq=k, t=NOW - 10.0, engage=False, source=f"s{k}").encode())
    assert len(link._estop_order) == 0 and link.rejected_by_reason == {Rejection.STALE: 1000}
    for k in range(1000):  # stale engages from ever new sources: honoured, nothing remembered
        assert link.receive_estop(EStop(seq=k, t=NOW - 10.0, engage=True, source=f"e{k}").encode())
    assert len(link._estop_order) == 0 and link.late_engages == 1000 and len(link._estops) <= MAX_PENDING_ESTOPS
    for k in range(3 * MAX_ESTOP_SOURCES):  # admitted releases from ever new sources: bounded
        assert link.receive_estop(EStop(seq=0, t=NOW, engage=False, source=f"r{k}").encode())
    assert len(link._estop_order) == MAX_ESTOP_SOURCES


def test_a_flood_of_releases_never_pushes_out_an_engage():
    link = HandLink(None, "arm0", LinkConfig(), clock=lambda: NOW)
    assert link.receive_estop(EStop(seq=1, t=NOW - 0.002, engage=True, source="panel").encode())
    for k in range(4 * MAX_PENDING_ESTOPS):
        assert link.receive_estop(EStop(seq=k + 2, t=NOW - 0.001 + k * 1e-6, engage=False, source="panel").encode())
    pending = []
    while (e := link.take_estop()) is not None:
        pending.append(e.engage)
    assert pending == [True, False]  # the engage, then one release: the rest changed nothing


@pytest.mark.slow
def test_a_running_site_survives_fuzz_and_keeps_tracking_the_station(tmp_path):
    # 1,000 payloads/s, 2 per control cycle and 33 per legitimate sample: the fuzzer is one Python
    # process and takes a core at 4,000/s, which on a machine 2-3x slower starves the site it
    # tests. The 5,000/s campaign is the benchmark's (``hmi-bench fuzz``). The router has no cap on the
    # hand stream here: the site's decoder is under test, and the cap would let one payload in 20 ms through.
    with LiveSite(tmp_path, "fuzzt", fuzz.site_args(tmp_path), capped=False) as live:
        result = fuzz.run_fuzz(live, fuzz.FuzzConfig(messages=6_000, rate_hz=1000.0, seed=7))
    problems = fuzz.failures(result)
    assert problems == [], f"{problems}\n{result}\n{(tmp_path / 'site.log').read_text()[-3000:]}"
    sent = collections.Counter({name: n for name, n in result["fuzz_by_category"].items()})
    for key in ("hand", "estop"):
        missing = [name for name, _, _ in fuzz_payloads.CATEGORIES if sent[f"{key}/{name}"] == 0]
        assert not missing, f"no {key} payloads of {missing}"
    print(f"{result['fuzz_messages_sent']} payloads, {result['site_rejected']} rejected "
          f"{result['site_rejected_by_reason']}; EE follow error max {result['ee_follow_error_max_mm']} mm; "
          f"wild {result['wild']}; e-stop {result['estop_check']}")
