"""Fuzzing a running robot site over Zenoh.

:func:`run_fuzz` sends random and mutated payloads through the real router to a running
``hmi-site`` (a :class:`~experiment.live.LiveSite`) on its two input keys, ``hmi/<robot>/hand``
and ``hmi/<robot>/estop``, while a legitimate station (:class:`LegitStation`: the liveliness
token and 30 Hz ``HandSample`` s moving the hand around a 3 cm square) is interleaved with them
on the same key. :func:`failures` checks the result; the test suite and ``hmi-bench fuzz`` both
use the two.

What is sent is :mod:`experiment.hardening.fuzz_payloads`' ``CATEGORIES`` (random and mutated
bytes, structures, values and envelopes), each with the verdict the site must give it, worked out
by :mod:`experiment.hardening.fuzz_oracle`. No payload that the site would admit is sent; what
extreme values do when they ARE admitted is the ``wild`` phase: the legitimate station itself
sends 2 s of samples jumping anywhere within ±100 m, in any orientation, with the gripper
toggling at 100 Hz; the site must keep every command within the arm's limits.

E-stop key. A well-formed ``EStop(engage=True)`` correctly stops the arm, however late or out of
order it comes (``robot_site.intake.link``), so the fuzzer never sends one during the campaign: it sends
malformed e-stops (all of the byte and structure categories), stale and future releases from
random sources, and replayed or out-of-order releases from its own source ``fuzz``, whose order
it keeps current with a well-formed release every 0.25 s (a release outside ESTOP changes
nothing; those are admitted and counted as such). After the campaign one real engage checks
that the site still stops (ESTOP, joint velocities 0) and one release that it resumes.

Checks (:func:`failures`): the site never dies and exits 0 on SIGTERM; no telemetry in FAULT;
0 limit violations; every payload sent reached the site (its ``received`` count per key equals
what was sent: none lost or overwritten in its hand ring) and is accounted for (accepted,
rejected, passed over unexamined, or an admitted e-stop); no more payloads were rejected for a
reason than were sent with it, and every ``invalid`` payload the site examined was rejected (the
site decodes newest first, so the invalid ones older than a good sample in the same cycle are
passed over, not examined); it admitted no hand samples but the station's (or exact replays
standing in for them); TRACK throughout the campaign and the EE follows each 3 cm move of the hand (direct
mapping: ``R_console→base · Δhand``) within 1 mm; e-stop engage and release work afterwards.

The site runs the bare direct mapping (:func:`site_args`): its tremor deadband (``amt.v_min_m_s``
and the like) drops the steps of a window slower than the threshold, so how much of each move's
start and end it drops depends on the samples' timing, which a loaded host changes (up to 1.5 mm
of a 3 cm move); without it the EE's move is exactly the hand's. Where this process itself
stopped sending for :data:`SENDER_GAP_S` or longer (a host that starves it), the site rightly
holds or drops the gap's motion: a HOLD that follows such a gap is not the site's, and a move
with one in it is not judged (``moves_skipped_for_sender_gaps``).
"""

from __future__ import annotations

import collections
import logging
import math
import random
import time
from dataclasses import dataclass, field
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from experiment.hardening.fuzz_oracle import INVALID, REPLAYED, SenderOrder, Verdicts
from experiment.hardening.fuzz_payloads import P0_M, Fuzzer, estop_body, hand_body
from experiment.live import Checklist, LiveSite, rss_kib
from robot_site.config import AMTConfig, LinkConfig
from shared import keys
from shared.messages import EStop, Mode

log = logging.getLogger("hmi.fuzz")

RELEASE_EVERY_S = 0.25
ESTOP_SHARE = 0.2
#: the engage and the release of the e-stop check after the campaign
ESTOP_CHECK_MESSAGES = 2
MOVES_M = ((0.03, 0.0, 0.0), (0.0, 0.03, 0.0), (-0.03, 0.0, 0.0), (0.0, -0.03, 0.0))
MOVE_S, STILL_S, SETTLED_WINDOW_S = 1.0, 1.2, 0.25
LEGIT_RATE_HZ = 30.0
WILD_S, WILD_RATE_HZ = 2.0, 100.0
MAX_FOLLOW_ERROR_MM = 1.0
#: the station's own gap between two samples (s) that makes a HOLD or a move not the site's (3 frames)
SENDER_GAP_S = 0.1


def site_args(out_dir: Path) -> list[str]:
    """``hmi-site`` arguments of the campaign: the direct mapping without the tremor deadband
    (module docstring), written to ``out_dir/fuzz-site.toml``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    config = out_dir / "fuzz-site.toml"
    config.write_text("[amt]\nv_min_m_s = 0.0\nv_min_depth_m_s = 0.0\nw_min_rad_s = 0.0\nw_min_tilt_rad_s = 0.0\n")
    return ["--mapping", "direct", "--config", str(config)]


@dataclass
class FuzzConfig:
    """``messages`` fuzzed payloads at ``rate_hz`` (at least; the campaign ends with a whole move)."""

    messages: int = 100_000
    rate_hz: float = 5000.0
    seed: int = 0
    link: LinkConfig = field(default_factory=LinkConfig)


# -- the legitimate station ---------------------------------------------------------------------
def square_path(t_rel_s: float) -> np.ndarray:
    """Palm position (console frame, m) ``t_rel_s`` after the campaign starts: per period, one
    3 cm move of MOVES_M (constant speed over MOVE_S), then STILL_S at rest."""
    period = MOVE_S + STILL_S
    k, phase = divmod(max(t_rel_s, 0.0), period)
    k = int(k)
    p = np.array(P0_M) + sum((np.array(MOVES_M[i % 4]) for i in range(k)), np.zeros(3))
    return p + np.array(MOVES_M[k % 4]) * min(phase / MOVE_S, 1.0)


def blocking_publisher(zs, key: str):
    """A real-time publisher that blocks rather than drops under congestion: every payload reaches
    the site, so the accounting of accepted and rejected payloads is exact."""
    return zs.declare_publisher(key, priority=zenoh.Priority.REAL_TIME,
                                congestion_control=zenoh.CongestionControl.BLOCK, express=True)


class Sender:
    """One admitted sender on one key: its order as the site knows it and its last second of payloads."""

    def __init__(self, zs, key: str):
        self.pub = blocking_publisher(zs, key)
        self.order = SenderOrder()
        self.sent = 0
        self._recent: collections.deque[tuple[float, bytes]] = collections.deque()

    def _next_seq(self) -> int:
        return 0 if self.order.seq is None else self.order.seq + 1

    def _put(self, payload: bytes, seq: int, now: float) -> None:
        self.pub.put(payload)
        self.order.sent(seq, now)
        self.sent += 1
        self._recent.append((now, payload))
        while self._recent[0][0] < now - 1.0:
            self._recent.popleft()

    def recent(self) -> list[bytes]:
        return [p for _, p in self._recent]

    def close(self) -> None:
        self.pub.undeclare()


class LegitStation(Sender):
    """The legitimate station of the campaign: the token ``alive/station`` and HandSamples."""

    def __init__(self, zs, robot: str):
        super().__init__(zs, keys.hand(robot))
        self.token = zs.liveliness().declare_token(keys.alive(robot, "station"))
        self.position = np.array(P0_M)
        #: the capture time of every sample sent (UNIX s)
        self.stamps: list[float] = []

    def send(self, now: float, position=None, **fields) -> None:
        """Publish the next sample, captured ``now`` at ``position`` (default: the last one)."""
        if position is not None:
            self.position = np.asarray(position, float)
        seq = self._next_seq()
        self._put(msgpack.packb({**hand_body(seq, now, self.position), **fields}), seq, now)
        self.stamps.append(now)

    def gaps(self, t0: float, t1: float) -> list[tuple[float, float]]:
        """(start, end) of each gap of :data:`SENDER_GAP_S` or longer between samples sent within ``[t0, t1]``."""
        stamps = [t for t in self.stamps if t0 <= t <= t1]
        return [(a, b) for a, b in zip(stamps, stamps[1:]) if b - a >= SENDER_GAP_S]

    def replay_body(self, now: float) -> dict:
        """A body with the last ``seq`` sent, stamped ``now`` (what the site must refuse)."""
        return hand_body(self.order.seq or 0, now, self.position)

    def close(self) -> None:
        self.token.undeclare()
        super().close()


class FuzzEStopSource(Sender):
    """The fuzzer's own e-stop source ``fuzz``: a release now and then keeps its order current."""

    def __init__(self, zs, robot: str):
        super().__init__(zs, keys.estop(robot))

    def release(self, now: float) -> None:
        seq = self._next_seq()
        self._put(msgpack.packb(estop_body(seq, now, engage=False)), seq, now)

    def replay_body(self, now: float) -> dict:
        return estop_body(self.order.seq or 0, now, engage=False)


# -- the campaign ---------------------------------------------------------------------------------
def run_fuzz(live: LiveSite, config: FuzzConfig) -> dict:
    """The campaign against ``live`` (started with ``--mapping direct``): warm-up, fuzz with the
    square path, the wild phase, the e-stop check. Returns the measured figures (module docstring)."""
    zs, tel = live.session, live.telemetry
    station = LegitStation(zs, live.robot)
    estops = FuzzEStopSource(zs, live.robot)
    fuzz_pub = blocking_publisher(zs, keys.hand(live.robot))  # a stranger on the hand key
    fuzzer = Fuzzer(config.seed, Verdicts(config.link, station.order, estops.order))
    result: dict = {"config": {"messages": config.messages, "rate_hz": config.rate_hz, "seed": config.seed}}
    try:
        # warm-up: the station alone until the site tracks
        t_warm = time.time()
        start = tel.count()
        while tel.wait_for(lambda s: s.mode == Mode.TRACK, 0.0, start) is None and time.time() - t_warm < 15.0:
            station.send(time.time(), P0_M)
            time.sleep(1.0 / LEGIT_RATE_HZ)
        for _ in range(15):
            station.send(time.time(), P0_M)
            time.sleep(1.0 / LEGIT_RATE_HZ)
        base = tel.latest()
        log.info("site tracking; campaign of %d payloads at %.0f Hz", config.messages, config.rate_hz)
        rss0 = live.rss_kib()

        # the campaign: fuzz at rate_hz, the square path, a release every RELEASE_EVERY_S; it ends
        # at the end of a period once the payloads are sent
        period = MOVE_S + STILL_S
        t0 = now = time.time()
        mono0 = time.perf_counter()
        next_legit = next_release = t0
        sent, end = 0, None
        rss_every, next_rss, rss_series = 1.0, t0 + 1.0, [rss0["site"]]
        while end is None or now < end:
            if now >= next_rss:
                rss_series.append(live.rss_kib()["site"])
                next_rss += rss_every
            if now >= next_legit:
                station.send(now, square_path(now - t0))
                next_legit += 1.0 / LEGIT_RATE_HZ
            if now >= next_release:
                estops.release(now)
                next_release += RELEASE_EVERY_S
            due = min(int((time.perf_counter() - mono0) * config.rate_hz), sent + 50)
            for _ in range(sent, due):
                now = time.time()
                key, sender = ("estop", estops) if fuzzer.rng.random() < ESTOP_SHARE else ("hand", station)
                name, payload, verdict = fuzzer.draw(key, sender.replay_body(now), sender.recent(), now)
                (estops.pub if key == "estop" else fuzz_pub).put(payload)
                fuzzer.sent[(key, name)] += 1
                fuzzer.expected[verdict] += 1
            sent = max(sent, due)
            time.sleep(max(0.0, min(next_legit - time.time(), 1.0 / config.rate_hz)))
            now = time.time()
            if end is None and sent >= config.messages:
                end = t0 + period * max(1, math.ceil((now - t0) / period))
        t1 = now
        campaign = tel.between(t0 + 0.1, t1)
        rss1 = live.rss_kib()
        rss_shm = rss_kib(live.site.proc.pid, "RssShmem")
        gaps = station.gaps(t0 - 1.0, t1)
        result.update(_campaign_figures(tel, t0, t1, sent, fuzzer, gaps))

        log.info("campaign done: %d payloads in %.1f s; wild phase", sent, t1 - t0)
        # wild: the legitimate station itself sends admitted extremes
        result["wild"] = _wild_phase(station, tel, fuzzer.rng)
        # e-stop still works
        result["estop_check"] = _estop_check(station, zs, live.robot, tel)
        station.close()
        time.sleep(0.4)  # the last telemetry line with the final counts
        counters = live.counters()
        final = tel.latest()
        states = tel.since(0)
    finally:
        estops.close()
        fuzz_pub.undeclare()
    alive = live.site.alive()
    code = live.stop_site()
    result.update({
        "legit_samples_sent": station.sent,
        "site_accepted": counters.get("accepted"),
        "site_superseded": counters.get("superseded"),
        "site_unexamined": counters.get("unexamined"),
        "site_rejected_total": counters.get("rejected"),
        "site_received": counters.get("received"),
        "payloads_sent_by_key": {"hand": station.sent + result["fuzz_by_key"]["hand"],
                                 "estop": estops.sent + result["fuzz_by_key"]["estop"] + ESTOP_CHECK_MESSAGES},
        "estop_admitted": estops.sent + ESTOP_CHECK_MESSAGES,
        "expected_rejected": sum(fuzzer.expected.values()),
        "site_rejected": final.rejected - base.rejected,
        "expected_rejected_by_reason": dict(fuzzer.expected),
        "site_rejected_by_reason": counters.get("rejected_by_reason", {}),
        "estop_releases_admitted": estops.sent,
        "violations": max((s.violations or 0) for s in states),
        "driver_commands": counters.get("commands"),
        "fault_states": sum(s.mode == Mode.FAULT for s in states),
        "campaign_modes": dict(collections.Counter(s.mode for s in campaign)),
        **_holds(campaign, gaps, config.link.timeout_s),
        "site_alive_at_end": alive,
        "site_exit_code": code,
        "site_rss_kib": {"campaign_start": rss0["site"], "campaign_end": rss1["site"], "every_1_s": rss_series,
                         "of_which_zenoh_shared_memory_at_end": rss_shm},
    })
    return result


def _holds(states, gaps: list[tuple[float, float]], timeout_s: float) -> dict[str, int]:
    """Entries into HOLD among ``states``, not after a sender gap and after one. A gap explains a
    HOLD that the site entered during it or within the dropout ``timeout_s`` after it ended."""
    explained = [any(a <= s.t <= b + timeout_s + SENDER_GAP_S for a, b in gaps)
                 for prev, s in zip(states, states[1:]) if s.mode == Mode.HOLD and prev.mode != Mode.HOLD]
    return {"holds_not_after_sender_gaps": explained.count(False), "holds_after_sender_gaps": explained.count(True)}


def _campaign_figures(tel, t0: float, t1: float, sent: int, fuzzer: Fuzzer, gaps: list[tuple[float, float]]) -> dict:
    """Sent counts and the EE's following of each completed move of the square path that had no
    sender gap in it (module docstring)."""
    period = MOVE_S + STILL_S
    R_bc = np.asarray(AMTConfig().console_to_base)
    errors, skipped = [], 0
    for k in range(int((t1 - t0 + 0.05) // period)):
        t_move = t0 + k * period
        if any(a < t_move + period and b > t_move - SETTLED_WINDOW_S for a, b in gaps):
            skipped += 1
            continue
        before = tel.between(t_move - SETTLED_WINDOW_S, t_move)
        after = tel.between(t_move + period - SETTLED_WINDOW_S, t_move + period)
        if not before or not after:
            errors.append(math.inf)
            continue
        moved = np.mean([s.ee_position_m for s in after], axis=0) - np.mean([s.ee_position_m for s in before], axis=0)
        errors.append(float(np.linalg.norm(moved - R_bc @ np.array(MOVES_M[k % 4])) * 1e3))
    duration = t1 - t0
    return {
        "fuzz_messages_sent": sent,
        "fuzz_by_key": {k: sum(n for (key, _), n in fuzzer.sent.items() if key == k) for k in ("hand", "estop")},
        "fuzz_by_category": {f"{key}/{name}": n for (key, name), n in sorted(fuzzer.sent.items())},
        "drawn_but_not_sent": dict(fuzzer.skipped),
        "campaign_s": round(duration, 2),
        "fuzz_rate_achieved_hz": round(sent / duration, 1),
        "moves_checked": len(errors),
        "moves_skipped_for_sender_gaps": skipped,
        "sender_gaps_s": [round(b - a, 3) for a, b in gaps],
        "ee_follow_error_mm": [round(e, 3) for e in errors],
        "ee_follow_error_max_mm": round(max(errors), 3) if errors else None,
    }


def _wild_phase(station: LegitStation, tel, rng: random.Random) -> dict:
    """WILD_S of admitted extremes from the station itself, then 1 s back at rest."""
    t0 = time.time()
    n = 0
    while time.time() - t0 < WILD_S:
        q = np.array([rng.gauss(0, 1) for _ in range(4)])
        station.send(time.time(), [rng.uniform(-99.9, 99.9) for _ in range(3)],
                     orientation_wxyz=(q / np.linalg.norm(q)).tolist(), grip_closed=rng.random() < 0.5,
                     aperture_m=rng.uniform(0.0, 1.0))
        n += 1
        time.sleep(1.0 / WILD_RATE_HZ)
    for _ in range(int(LEGIT_RATE_HZ)):
        station.send(time.time(), P0_M)
        time.sleep(1.0 / LEGIT_RATE_HZ)
    states = tel.between(t0, time.time())
    return {"samples": n, "modes": dict(collections.Counter(s.mode for s in states)),
            "max_joint_speed_rad_s": round(max((max(map(abs, s.dq_rad_s)) for s in states), default=0.0), 4),
            "violations": max((s.violations or 0) for s in states) if states else None}


def _estop_check(station: LegitStation, zs, robot: str, tel) -> dict:
    """One well-formed engage (the arm stops), then a release (it tracks again)."""
    pub = blocking_publisher(zs, keys.estop(robot))
    out: dict = {}
    try:
        start = tel.count()
        t_engage = time.time()
        pub.put(EStop(seq=1, t=t_engage, engage=True, source="fuzz-check", reason="after the fuzz").encode())
        stopped = None
        for _ in range(int(1.5 * LEGIT_RATE_HZ)):  # the station streams on: the e-stop latches anyway
            station.send(time.time(), P0_M)
            stopped = stopped or tel.wait_for(lambda s: s.mode == Mode.ESTOP, 0.0, start)
            time.sleep(1.0 / LEGIT_RATE_HZ)
        last = tel.latest()
        out["engage_to_estop_ms"] = None if stopped is None else round((stopped.t - t_engage) * 1e3, 1)
        out["still_estop_after_1_5_s"] = last.mode == Mode.ESTOP
        out["joint_speed_after_1_5_s_rad_s"] = max(map(abs, last.dq_rad_s))
        start = tel.count()
        pub.put(EStop(seq=2, t=time.time(), engage=False, source="fuzz-check").encode())
        resumed = None
        for _ in range(int(LEGIT_RATE_HZ)):
            station.send(time.time(), P0_M)
            resumed = resumed or tel.wait_for(lambda s: s.mode == Mode.TRACK, 0.0, start)
            time.sleep(1.0 / LEGIT_RATE_HZ)
        out["tracking_after_release"] = resumed is not None
    finally:
        pub.undeclare()
    return out


def failures(result: dict) -> list[str]:
    """What the campaign's result breaks of the checks in the module docstring (empty: all pass)."""
    r, checks = result, Checklist()
    need = checks.need
    checks.site_survived(r)
    need(r["fuzz_messages_sent"] >= r["config"]["messages"], f"only {r['fuzz_messages_sent']} payloads sent")
    need(r["fault_states"] == 0, f"{r['fault_states']} telemetry states in FAULT")
    received, sent = r["site_received"], r["payloads_sent_by_key"]
    need(received == sent, f"site received {received} payloads, sent {sent}: some were lost or overwritten")
    examined = r["site_accepted"] + r["site_rejected_total"] + r["site_unexamined"] + r["estop_admitted"]
    need(examined == sum(received.values()), f"{sum(received.values())} payloads received, {examined} accounted for")
    for reason, n in r["site_rejected_by_reason"].items():
        expected = r["expected_rejected_by_reason"].get(reason, 0)
        need(n <= expected, f"{n} payloads rejected as {reason}, only {expected} sent")
    invalid, invalid_sent = r["site_rejected_by_reason"].get(INVALID, 0), r["expected_rejected_by_reason"].get(INVALID, 0)
    need(invalid >= invalid_sent - r["site_unexamined"],
         f"only {invalid} of {invalid_sent} invalid payloads rejected ({r['site_unexamined']} passed over)")
    # only the station's own samples, or an exact replay standing in for one, can be admitted
    replays = r["expected_rejected_by_reason"].get(REPLAYED, 0)
    need(r["site_accepted"] <= r["legit_samples_sent"] + replays,
         f"site accepted {r['site_accepted']} hand samples: the station sent {r['legit_samples_sent']}")
    modes = r["campaign_modes"]
    need(set(modes) <= {Mode.TRACK, Mode.HOLD} and r["holds_not_after_sender_gaps"] == 0,
         f"modes during the campaign: {modes}, {r['holds_not_after_sender_gaps']} holds the station's gaps do not explain")
    need(r["moves_checked"] >= 1 and r["ee_follow_error_max_mm"] <= MAX_FOLLOW_ERROR_MM,
         f"EE did not follow the hand: errors {r['ee_follow_error_mm']} mm (max {MAX_FOLLOW_ERROR_MM})")
    need(r["wild"]["violations"] == 0 and Mode.FAULT not in r["wild"]["modes"], f"wild phase: {r['wild']}")
    e = r["estop_check"]
    need(e["engage_to_estop_ms"] is not None and e["still_estop_after_1_5_s"]
         and e["joint_speed_after_1_5_s_rad_s"] < 1e-6 and e["tracking_after_release"], f"e-stop check: {e}")
    return checks.failed
