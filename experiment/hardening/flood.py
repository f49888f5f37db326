"""Flooding a running robot site with hand samples.

:func:`run_flood` publishes valid ``HandSample`` s at ``rate_hz`` (default 20,000 per second) for
``seconds`` (default 10 s) through the real router at a running ``hmi-site`` (a
:class:`~experiment.live.LiveSite`), with the station's liveliness token, each sample the newest
(``seq`` + 1, captured now) and the palm on a slow 5 cm circle, after ``baseline_s`` of an
ordinary 30 Hz stream on the same path. The router is the shipped one, which caps the hand stream
(``deploy/router.json5``: 50 samples a second from each station, ``cap_hz``), unless the live site
was started without the cap. :func:`failures` checks the result; the test suite (short) and
``hmi-bench flood`` (long) both use the two.

Measured, from the site's own counters (its ``--jsonl`` log) and telemetry:

* deadline misses: control cycles that overran, over the cycles run, during the flood and during
  the baseline (target ≤ 1 % during the flood), against a bare loop's in the same run;
* what reached the site: hand payloads it took in, and their rate (``site_received_hz``: at most
  the cap);
* acting only on the newest sample: the site steps with at most one sample per cycle (``taken`` =
  accepted − superseded ≤ cycles), the sample a command used lags the newest one it could have
  used by a bounded time that does not grow over the flood (``hand_seq`` in the telemetry against
  this module's send log: median, p99, first and last second), and the very last sample sent is
  the one used after the flood;
* memory: the site's and the router's RSS every second; growth from 1 s into the flood to its
  end (target: none beyond 5 %);
* TRACK throughout, 0 limit violations, and the CPU of the site, the router and this process
  (the flooder) per second.

The used-sample lag, per telemetry state: how much older (by the two samples' send times) the
sample that the last command used is than the newest sample *that could reach the site* by then.
Without a cap every sample sent could, so that is the newest sent. With the cap the router drops
all but one sample in 20 ms by design, and a command can only use a sample that reached the site;
what counts for the operator is whether the site used the newest of those, so the reference is
the newest sample the capped stream delivered: the samples that a second session of this process
receives through the same router (the cap on the station's ingress decides for every subscriber;
the egress backstop at 100 a second never drops a sample that one let through), sent by the
state's time. A sample held up in the router or in the site's transport, or one that reached the
site and waited there, counts as lag; a sample the cap dropped does not. The lag behind the newest
sample sent, which the cap alone makes up to 20 ms, is reported beside it
(``used_sample_lag_vs_sent_*``).

The samples go out with the station's QoS (real-time, express, dropped under congestion): a
sample that the router or the site's transport drops is one fewer to supersede.
"""

from __future__ import annotations

import collections
import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass

import msgpack
import numpy as np

from experiment.bench.samples import CIRCLE_CENTRE_M, on_circle_m
from experiment.bench.stats import percentile
from experiment.live import Checklist, LiveSite, cpu_s
from robot_site.config import LinkConfig
from shared import keys, messages
from shared import session as zsession
from shared.messages import Mode

BATCH_S = 0.001
MAX_MISS_PCT = 1.0
MAX_RSS_GROWTH_PCT = 5.0
#: a sample is "the newest" if the one used lags the newest sent by less than this (ms): the
#: transport's latency plus one control period, with room for the machine's noise
MAX_LAG_P99_MS = 10.0
#: an e-stop sent into the flood shows as ESTOP in the telemetry within this (ms)
MAX_ESTOP_LATENCY_MS = 20.0
#: the site's deadline misses during the flood against a bare loop's in the same run
MAX_MISS_TO_IDLE = 2.0
#: hand payloads the site may take in above the cap (its counters are read from its log every 20 ms)
CAP_TOLERANCE = 1.05
#: without the cap, the flood reaches the site at no less than this (samples/s): ten times what the
#: shipped router lets through from a station (50/s)
MIN_UNCAPPED_HZ = 500.0


@dataclass
class FloodConfig:
    rate_hz: float = 20_000.0
    seconds: float = 10.0
    baseline_s: float = 3.0
    #: e-stops (each then released) sent into the flood after ``seconds``
    estop_probes: int = 5
    #: SCHED_FIFO priority of the idle loop, the site's own (``--rt-priority``; 0: normal scheduler)
    rt_priority: int = 0
    #: nice value of the flooding thread (this process's main thread) once the flood starts, so that
    #: the site, the router and the idle loop get the CPU first (0: as it is)
    flooder_nice: int = 0


class EStopProbes:
    """Engage, wait for ESTOP in the telemetry (its latency), release, wait for TRACK; ``n`` times,
    one step per ``poll()`` so that the caller keeps flooding meanwhile."""

    def __init__(self, live: LiveSite, n: int, timeout_s: float = 2.0):
        self.tel, self.n, self.timeout_s = live.telemetry, n, timeout_s
        self.pub = zsession.declare_publisher(live.session, keys.estop(live.robot), messages.EStop)
        self.seq = 0
        self.engaged_at: list[float] = []  # when each engage was sent (UNIX s)
        #: how many states had come when the first engage was sent (None: none sent yet)
        self.first_sent_index: int | None = None
        self._sent_at: float | None = None
        self._start = 0
        self._waiting_for: Mode | None = None

    @property
    def done(self) -> bool:
        return len(self.engaged_at) >= self.n and self._waiting_for is None

    def _send(self, engage: bool) -> None:
        self.seq += 1
        self._start, self._sent_at = self.tel.count(), time.time()
        if self.first_sent_index is None:
            self.first_sent_index = self._start
        self.pub.put(messages.EStop(seq=self.seq, t=self._sent_at, engage=engage, source="flood-probe").encode())
        self._waiting_for = Mode.ESTOP if engage else Mode.TRACK
        if engage:
            self.engaged_at.append(self._sent_at)

    def poll(self) -> None:
        if self._waiting_for is None:
            if len(self.engaged_at) < self.n:
                self._send(engage=True)
            return
        seen = self.tel.wait_for(lambda s: s.mode == self._waiting_for, 0.0, self._start)
        late = time.time() - self._sent_at > self.timeout_s
        if seen is None and not late:
            return
        if self._waiting_for == Mode.ESTOP:
            self._send(engage=False)
        else:
            self._waiting_for = None

    def latencies_ms(self, period_s: float) -> list[float | None]:
        """Per engage: sent → the site's first state in ESTOP, by that state's own stamp (the
        site's clock follows this machine's), so that the watching session's own delay under the
        flood does not count. A state is stamped at the start of its control cycle, so the figure
        can be up to one period (``period_s``) short; None: no ESTOP state after it at all."""
        states = self.tel.since(0)
        out = []
        for sent in self.engaged_at:
            t = next((s.t for s in states if s.mode == Mode.ESTOP and s.t >= sent - period_s), None)
            out.append(None if t is None else round((t - sent) * 1e3, 2))
        return out

    def close(self) -> None:
        self.pub.undeclare()


class Flooder:
    """Station token and a HandSample publisher with the station's QoS; ``send`` stamps the next."""

    def __init__(self, zs, robot: str):
        self.token = zs.liveliness().declare_token(keys.alive(robot, "station"))
        self.pub = zsession.declare_publisher(zs, keys.hand(robot), messages.HandSample)
        self.seq = -1
        body = messages.HandSample(seq=0, t=1.0, t_capture=1.0, frame=0, tracking=True, position_m=CIRCLE_CENTRE_M,
                                   orientation_wxyz=(1.0, 0.0, 0.0, 0.0), grip_closed=False, aperture_m=0.08,
                                   markers_m=(CIRCLE_CENTRE_M, CIRCLE_CENTRE_M, CIRCLE_CENTRE_M))
        self._body = messages.to_dict(body)

    def send(self, now: float, position: list[float]) -> None:
        """Publish the next sample, captured ``now`` (or 1 µs after the previous one, whichever is later)."""
        self.seq += 1
        b = self._body
        b["seq"] = b["frame"] = self.seq
        b["t"] = b["t_capture"] = max(now, b["t_capture"] + 1e-6)
        b["position_m"] = position
        b["markers_m"] = (position, position, position)
        self.pub.put(msgpack.packb(b))

    def stream(self, t_start: float, seconds: float) -> None:
        """An ordinary 30 Hz stream on the circle for ``seconds``."""
        end = time.time() + seconds
        while (now := time.time()) < end:
            self.send(now, on_circle_m(now - t_start))
            time.sleep(1.0 / 30.0)

    def close(self) -> None:
        self.token.undeclare()
        self.pub.undeclare()


class Delivered:
    """The ``seq`` of every hand sample that the router hands to a session of its own: what the
    capped stream delivered (module docstring)."""

    def __init__(self, endpoint: str, robot: str):
        self.seqs: list[int] = []
        self.session = zsession.open_session(zsession.ZenohSettings(connect=[endpoint]))
        self._sub = self.session.declare_subscriber(keys.hand(robot), self._on_hand)

    def _on_hand(self, sample) -> None:
        self.seqs.append(msgpack.unpackb(sample.payload.to_bytes())["seq"])

    def sorted(self) -> np.ndarray:
        return np.unique(np.array(self.seqs, dtype=np.int64))

    def close(self) -> None:
        self._sub.undeclare()
        self.session.close()


def _miss_pct(c0: dict, c1: dict) -> float | None:
    cycles = c1["cycles"] - c0["cycles"]
    return round(100.0 * (c1["overruns"] - c0["overruns"]) / cycles, 3) if cycles > 0 else None


def run_flood(live: LiveSite, config: FloodConfig) -> dict:
    """Baseline at 30 Hz, then the flood; the measured figures (module docstring)."""
    tel = live.telemetry
    flooder = Flooder(live.session, live.robot)
    delivered = Delivered(live.endpoint, live.robot) if live.cap_hz is not None else None
    probes = None
    pids = {"site": live.site.proc.pid, "router": live.router.proc.pid, "flooder": os.getpid()}
    try:
        t_start = time.time()
        flooder.stream(t_start, max(1.0, config.baseline_s))  # the site starts tracking here
        c_base0 = live.counters()
        flooder.stream(t_start, config.baseline_s)
        c0, cpu0 = live.counters(), {name: cpu_s(pid) for name, pid in pids.items()}
        # the flood: batches of rate·BATCH_S samples every BATCH_S
        batch = max(1, round(config.rate_hz * BATCH_S))
        sent_log_t, sent_log_seq, rss = [], [], []
        t1 = c1 = cpu1 = sent = None
        seq0 = flooder.seq + 1
        idle = subprocess.Popen([sys.executable, "-m", "experiment.bench.idle_loop", "--rate", str(live.rate_hz),
                                 "--seconds", str(config.seconds), "--rt-priority", str(config.rt_priority)], stdout=subprocess.PIPE, text=True)
        if config.flooder_nice:  # this thread only: the idle loop has started, Zenoh's threads keep theirs
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), config.flooder_nice)
        t0 = time.time()
        mono0 = time.perf_counter()
        k = 0
        next_rss = 0.0
        probes = EStopProbes(live, config.estop_probes)
        while (elapsed := time.perf_counter() - mono0) < config.seconds or not probes.done:
            position = on_circle_m(time.time() - t_start)
            for _ in range(batch):
                flooder.send(time.time(), position)
            sent_log_t.append(time.time())
            sent_log_seq.append(flooder.seq)
            if elapsed < config.seconds and elapsed >= next_rss:
                rss.append((round(elapsed, 2), live.rss_kib()))
                next_rss += 1.0
            if elapsed >= config.seconds:
                if t1 is None:  # the flood's measured part ends; e-stops sent into the going flood
                    t1 = time.time()
                    c1, cpu1 = live.counters(), {name: cpu_s(pid) for name, pid in pids.items()}
                    rss.append((round(elapsed, 2), live.rss_kib()))
                    sent = flooder.seq + 1 - seq0
                probes.poll()
            k += 1
            delay = mono0 + k * BATCH_S - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        idle_result = json.loads(idle.communicate(timeout=30)[0])
        flooder.stream(t_start, 0.15)  # after the flood: the last sample sent must be the one used
        last_seq = flooder.seq
        used_last = tel.wait_for(lambda s: s.hand_seq == last_seq, 1.0, start=0) is not None
        # the flood's states: stamped within it, and come before the first e-stop was sent (a state
        # is stamped at the start of its cycle, which may begin before the engage and take it in)
        states = tel.between(t0, t1, received_before=probes.first_sent_index)
    finally:
        flooder.close()
        if probes is not None:
            probes.close()
        if delivered is not None:
            delivered.close()
    alive = live.site.alive()
    code = live.stop_site()
    sent_t, sent_seq = np.array(sent_log_t), np.array(sent_log_seq)
    delivered_seqs = None if delivered is None else delivered.sorted()
    lag_ms = _lags_ms(states, sent_t, sent_seq, delivered_seqs)
    lag_vs_sent_ms = lag_ms if delivered is None else _lags_ms(states, sent_t, sent_seq, None)
    estops = probes.latencies_ms(1.0 / live.rate_hz)
    holds = _holds(live.jsonl_records(), t0, t1, LinkConfig().timeout_s)
    growth = {name: _growth_pct(rss, name) for name in ("site", "router")}
    delta = {name: c1[name] - c0[name] for name in ("accepted", "superseded", "unexamined", "rejected", "cycles")}
    received = c1["received"]["hand"] - c0["received"]["hand"]
    miss_pct = _miss_pct(c0, c1)
    per_second = len(lag_ms) // max(1, round(config.seconds))  # the lags of one second of the flood
    cpu_pct = {name: None if cpu0[name] is None or cpu1[name] is None else round(100.0 * (cpu1[name] - cpu0[name]) / (t1 - t0), 1)
               for name in pids}
    return {
        "config": {"rate_hz": config.rate_hz, "seconds": config.seconds, "baseline_s": config.baseline_s,
                   "estop_probes": config.estop_probes, "rt_priority": config.rt_priority,
                   "flooder_nice": config.flooder_nice},
        "cap_hz": live.cap_hz,
        "samples_sent": sent,
        "flood_s": round(t1 - t0, 3),
        "rate_achieved_hz": round(sent / (t1 - t0), 1),
        "site_received": received,
        "site_received_hz": round(received / (t1 - t0), 1),
        # what the capped stream delivered to this process's second session during the flood
        "delivered_seen": None if delivered_seqs is None else int(np.count_nonzero(
            (delivered_seqs >= seq0) & (delivered_seqs < seq0 + sent))),
        "site_accepted": delta["accepted"],
        "site_superseded": delta["superseded"],
        "site_unexamined": delta["unexamined"],
        "site_cycles": delta["cycles"],
        "site_rejected": delta["rejected"],
        "deadline_miss_pct": miss_pct,
        "deadline_miss_baseline_pct": _miss_pct(c_base0, c0),
        "idle_loop_miss_pct": idle_result["miss_pct"],
        "idle_loop": idle_result,
        "deadline_miss_to_idle_ratio": _ratio(miss_pct, idle_result["miss_pct"]),
        "deadline_miss_baseline_to_idle_ratio": _ratio(_miss_pct(c_base0, c0), idle_result["miss_pct"]),
        "estop_latency_ms": estops,
        "estop_latency_median_ms": percentile(np.array([x for x in estops if x is not None]), 50),
        "estop_latency_max_ms": None if None in estops else max(estops, default=None),
        "overruns": c1["overruns"] - c0["overruns"],
        "site_cpu_pct": cpu_pct["site"],
        "router_cpu_pct": cpu_pct["router"],
        "flooder_cpu_pct": cpu_pct["flooder"],
        # the flooder's own longest pause between two batches (this process descheduled, a GC)
        "flooder_max_gap_ms": round(float(np.max(np.diff(sent_log_t))) * 1e3, 2) if len(sent_log_t) > 1 else None,
        "used_sample_lag_median_ms": percentile(lag_ms, 50),
        "used_sample_lag_p99_ms": percentile(lag_ms, 99),
        "used_sample_lag_first_second_median_ms": percentile(lag_ms[:per_second], 50),
        "used_sample_lag_last_second_median_ms": percentile(lag_ms[-per_second:], 50),
        "used_sample_lag_vs_sent_median_ms": percentile(lag_vs_sent_ms, 50),
        "used_sample_lag_vs_sent_p99_ms": percentile(lag_vs_sent_ms, 99),
        "last_sample_used_after_flood": used_last,
        "holds_with_samples_arriving": holds["with_samples_arriving"],
        "holds_with_nothing_arriving": holds["with_nothing_arriving"],
        "modes": dict(collections.Counter(s.mode for s in states)),
        "violations": max((s.violations or 0) for s in states) if states else None,
        "rss_kib_every_1_s": [{"t_s": t, **r} for t, r in rss],
        "rss_growth_pct": growth,
        "site_alive_at_end": alive,
        "site_exit_code": code,
    }


def _ratio(value: float | None, idle: float | None) -> float | None:
    return None if value is None or not idle else round(value / idle, 2)


def _holds(records: list[dict], t0: float, t1: float, timeout_s: float) -> dict[str, int]:
    """The site's entries into HOLD within ``[t0, t1]`` (its ``--jsonl`` log, a line every 20 ms),
    split by what reached it over the watchdog's ``timeout_s`` before: hand payloads arriving
    (its ``received`` counter rose: the intake failed to use them) or nothing at all (the
    payloads were held up before the site -- the flooder, the router, the loopback -- and the
    watchdog rightly held)."""
    out = {"with_samples_arriving": 0, "with_nothing_arriving": 0}
    for prev, rec in zip(records, records[1:]):
        t = rec["state"]["t"]
        if not t0 <= t <= t1 or rec["state"]["mode"] != Mode.HOLD or prev["state"]["mode"] == Mode.HOLD:
            continue
        window = [r["counters"]["received"]["hand"] for r in records if t - timeout_s <= r["state"]["t"] <= t]
        out["with_samples_arriving" if window and window[-1] > window[0] else "with_nothing_arriving"] += 1
    return out


def _lags_ms(states, sent_t: np.ndarray, sent_seq: np.ndarray, delivered: np.ndarray | None) -> np.ndarray:
    """Per telemetry state: how far (ms, by the send times) the sample the last command used was
    behind the newest sample sent by then that could reach the site: the newest sent
    (``delivered`` None), or the newest of the sorted ``delivered`` seqs (module docstring).
    ``sent_t`` and ``sent_seq``: each batch's send time and its last ``seq``."""
    def sent_at(seq: int) -> float:
        return float(sent_t[min(int(np.searchsorted(sent_seq, seq, side="left")), len(sent_t) - 1)])

    lags = []
    for s in states:
        i = int(np.searchsorted(sent_t, s.t, side="right")) - 1
        if i < 0 or s.hand_seq is None:
            continue
        newest = int(sent_seq[i])
        if delivered is not None:
            j = int(np.searchsorted(delivered, newest, side="right")) - 1
            if j < 0:
                continue
            newest = int(delivered[j])
        lags.append(max(0.0, sent_at(newest) - sent_at(s.hand_seq)) * 1e3)
    return np.array(lags)


def _growth_pct(rss: list[tuple[float, dict]], name: str) -> float | None:
    """RSS growth of process ``name`` from the first sample at least 1 s into the flood to the last."""
    later = [r[name] for t, r in rss if t >= 1.0 and r[name]]
    return round(100.0 * (later[-1] - later[0]) / later[0], 2) if len(later) >= 2 else None


def failures(result: dict, targets: bool = True) -> list[str]:
    """What the flood's result breaks (empty: all pass); ``targets=False`` leaves out the timing
    and rate targets that only a benchmark on a quiet machine can judge, and accepts a HOLD in
    which no hand payload reached the site for the watchdog's timeout (held up before it: the
    watchdog's correct answer); a HOLD while payloads kept arriving fails either way."""
    r, checks = result, Checklist()
    need = checks.need
    checks.site_survived(r)
    if targets:
        need(set(r["modes"]) == {Mode.TRACK}, f"modes during the flood: {r['modes']}")
    else:  # a test on a loaded machine: a hold is the site's fault only if samples kept arriving
        need(set(r["modes"]) <= {Mode.TRACK, Mode.HOLD} and r["holds_with_samples_arriving"] == 0,
             f"modes during the flood: {r['modes']}, {r['holds_with_samples_arriving']} holds while samples arrived")
    need(r["site_rejected"] == 0, f"{r['site_rejected']} valid samples rejected")
    need(r["site_accepted"] <= r["site_cycles"], f"{r['site_accepted']} samples stepped in {r['site_cycles']} cycles")
    if r["cap_hz"] is None:  # how much of the flood gets through is the host's (Zenoh drops hand samples
        # under congestion, the site's ring overwrites while its loop is held up): a target
        need(r["site_received_hz"] >= MIN_UNCAPPED_HZ, f"only {r['site_received_hz']} hand samples a second reached "
             f"the site without the cap (a flood: >= {MIN_UNCAPPED_HZ:g})")
        if targets:
            need(r["site_received"] >= 0.5 * r["samples_sent"], f"only {r['site_received']} of {r['samples_sent']} arrived")
    else:  # the cap lets about one sample in 1/cap_hz through, no more
        need(r["site_received_hz"] <= CAP_TOLERANCE * r["cap_hz"],
             f"{r['site_received_hz']} hand samples a second reached the site through a cap of {r['cap_hz']:g}")
        need(r["site_received_hz"] >= 0.5 * r["cap_hz"],
             f"only {r['site_received_hz']} hand samples a second reached the site (cap {r['cap_hz']:g})")
    need(len(r["estop_latency_ms"]) == r["config"]["estop_probes"] and None not in r["estop_latency_ms"],
         f"e-stops sent into the flood did not all show ESTOP: {r['estop_latency_ms']}")
    need(r["last_sample_used_after_flood"], "the last sample sent was not the one used")
    growth = r["rss_growth_pct"]["site"]
    need(growth is not None and growth <= MAX_RSS_GROWTH_PCT, f"site RSS grew {growth} % during the flood")
    if targets:
        need(r["rate_achieved_hz"] >= 0.98 * r["config"]["rate_hz"], f"flood rate only {r['rate_achieved_hz']} Hz")
        need(r["deadline_miss_pct"] is not None and r["deadline_miss_pct"] <= MAX_MISS_PCT,
             f"deadline misses {r['deadline_miss_pct']} % > {MAX_MISS_PCT} %")
        need(r["used_sample_lag_p99_ms"] is not None and r["used_sample_lag_p99_ms"] <= MAX_LAG_P99_MS,
             f"used sample lags the newest by {r['used_sample_lag_p99_ms']} ms (p99)")
        need(r["estop_latency_max_ms"] is not None and r["estop_latency_max_ms"] <= MAX_ESTOP_LATENCY_MS,
             f"e-stop latency up to {r['estop_latency_max_ms']} ms > {MAX_ESTOP_LATENCY_MS} ms")
        need(r["deadline_miss_pct"] is not None and r["deadline_miss_pct"] <= MAX_MISS_TO_IDLE * r["idle_loop_miss_pct"],
             f"deadline misses {r['deadline_miss_pct']} % > {MAX_MISS_TO_IDLE} × the idle loop's {r['idle_loop_miss_pct']} %")
    return checks.failed
