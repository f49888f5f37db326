"""Across networks: a real ``hmi-site`` driven from the station's namespace.

The real ``hmi-router`` (``deploy/router-secure.json5``) runs in the router namespace;
``hmi-site`` (simulated arm) in the site namespace and the scripted station
(``tests/tools/hand_path_publisher.py``: a circular hand path with the station's
liveliness token) in the station namespace, both over TLS with their own user and
password. Assertions read the site's own telemetry log (``hmi-site --jsonl``). The
last test replaces the scripted station with the real ``hmi-station`` (synthetic glove
video).

"No limit violated": every telemetry sample has joint positions inside the model's
limits, joint speeds within its velocity limits, and the site never faults.
"No EE jump": in any 0.1 s the TCP moves at most what the hand's speed times the
largest AMT scale the site reported allows (×1.5 for the jerk-limited catch-up)
plus 2 mm. Re-referencing the hand wrongly after a gap would instead pull the TCP
toward where the hand went meanwhile (several cm at the IK gain).
"""

from __future__ import annotations

import json
import math
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from robot_site.config import AMTConfig
from robot_site.kinematics.loader import load_robot
from tests.support.processes import TLS_PORT, VENV_BIN, start_router, tool

pytestmark = [pytest.mark.netns, pytest.mark.slow]

ROBOT_MODEL = "grb3016"  # hmi-site's default model
RATE_HZ, RADIUS_M, PERIOD_S = 30.0, 0.05, 4.0  # hand path of the scripted station
HAND_SPEED_M_S = 2 * math.pi * RADIUS_M / PERIOD_S
HOLD_WITHIN_S = 0.200
RESUME_WITHIN_S = 3.0


class Deployed:
    """Router, site and scripted station of one test, in their namespaces."""

    def __init__(self, topo, deploy, tmp: Path):
        self.topo, self.deploy, self.tmp = topo, deploy, tmp
        self.telemetry = tmp / "site.jsonl"
        self.station_endpoint = f"tls/{topo.router_station_ip}:{TLS_PORT}"
        self.site_endpoint = f"tls/{topo.router_site_ip}:{TLS_PORT}"

    def start_routers(self) -> None:
        self.router = start_router(self.topo, self.deploy, self.tmp / "router.log")

    def start(self) -> None:
        """Router, then the site; returns once the site's telemetry reaches the station."""
        topo, deploy, tmp = self.topo, self.deploy, self.tmp
        self.start_routers()
        with open(tmp / "site.log", "ab") as log:
            self.site = topo.popen(topo.site, str(VENV_BIN / "hmi-site"), "--model", ROBOT_MODEL,
                                   "--zenoh-config", str(deploy.client_config("site", self.site_endpoint)),
                                   "--jsonl", str(self.telemetry), stdout=log, stderr=log)
        # The station's view of the robot (the station user may receive the state).
        _, self.state = tool(topo, topo.station, "zenoh_listen", "--key", "hmi/arm0/state", "--decode", "state",
                             "--config", str(deploy.client_config("station", self.station_endpoint)),
                             log=tmp / "tools.log")
        assert self.state.wait_for(lambda d: "msg" in d, 30), f"no telemetry from the site: {self.logs()}"

    def stream(self, user: str = "station", seq_start: int = 0, duration_s: float = 0.0):
        """Start the scripted station as ``user``; returns (process, its JSON lines)."""
        args = ["--config", str(self.deploy.client_config(user, self.station_endpoint)),
                "--rate-hz", str(RATE_HZ), "--radius-m", str(RADIUS_M), "--period-s", str(PERIOD_S),
                "--seq-start", str(seq_start), "--duration-s", str(duration_s)]
        return tool(self.topo, self.topo.station, "hand_path_publisher", *args, log=self.tmp / "tools.log")

    def wait_mode(self, mode: str, timeout_s: float) -> dict | None:
        since = time.time()
        return self.state.wait_for(lambda d: "msg" in d and d["msg"]["mode"] == mode and d["rx_t"] >= since,
                                   timeout_s)

    def track_through(self, fault, repair, fault_s: float = 2.0) -> tuple[list[dict], float, tuple[float, float]]:
        """Track the station's path, call ``fault()``, ``repair()`` ``fault_s`` later, go on
        tracking; the site's states, the time of the fault, and the times the repair began and
        was done (a restarted router may carry traffic before ``repair()`` returns)."""
        station, _ = self.stream("station")
        assert self.wait_mode("TRACK", 10), f"site never tracked: {self.logs()}"
        time.sleep(1.5)
        t_fault = time.time()
        fault()
        time.sleep(fault_s)
        t_repair_begun = time.time()
        repair()
        t_repaired = time.time()
        time.sleep(RESUME_WITHIN_S + 1.0)
        self.topo.stop(station)
        return self.finish(), t_fault, (t_repair_begun, t_repaired)

    def finish(self) -> list[dict]:
        """Stop the site (it then closes its telemetry log); the site's states, in order."""
        self.topo.stop(self.site)
        return [json.loads(line)["state"] for line in self.telemetry.read_text().splitlines()]

    def logs(self) -> str:
        return "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in sorted(self.tmp.glob("*.log")))


def started(d: "Deployed"):
    """Fixture body: start ``d``, yield it, stop every process of its topology afterwards."""
    try:
        d.start()
        yield d
    finally:
        d.topo.stop_all()


@pytest.fixture
def deployed(topology, deployment, tmp_path):
    yield from started(Deployed(topology, deployment, tmp_path))


# ---------------------------------------------------------------------------
# Checks on the telemetry
# ---------------------------------------------------------------------------
def assert_within_limits(states: list[dict]) -> None:
    model = load_robot(ROBOT_MODEL)
    q = np.array([s["q_rad"] for s in states])
    dq = np.array([s["dq_rad_s"] for s in states])
    assert not [s for s in states if s["mode"] == "FAULT"], "the site faulted"
    assert np.all(q >= model.q_min - 1e-9) and np.all(q <= model.q_max + 1e-9), "joint position limit violated"
    assert np.all(np.abs(dq) <= model.dq_max + 1e-9), "joint velocity limit violated"


def max_ee_travel_m(states: list[dict], window_s: float = 0.1) -> float:
    """Largest TCP displacement within any ``window_s`` of telemetry."""
    t = np.array([s["t"] for s in states])
    p = np.array([s["ee_position_m"] for s in states])
    worst = 0.0
    for i in range(len(t)):
        j = np.searchsorted(t, t[i] + window_s, side="right")
        if j > i + 1:
            worst = max(worst, float(np.max(np.linalg.norm(p[i + 1:j] - p[i], axis=1))))
    return worst


def assert_no_ee_jump(states: list[dict], window_s: float = 0.1) -> None:
    # A jump would be the hand's travel during the gap (~K · 0.16 m here) at once. Following the
    # moving hand after a resume, the jerk-limited arm first lags its virtual pose, then catches up
    # at the hand's speed plus the IK's feedback on the lag: up to about twice the hand's speed.
    scale = max(s["amt_scale"] for s in states)
    bound = 2.0 * scale * HAND_SPEED_M_S * window_s + 0.002
    travel = max_ee_travel_m(states, window_s)
    print(f"largest TCP travel in {window_s} s: {travel * 1e3:.1f} mm (bound {bound * 1e3:.1f} mm)")
    assert travel <= bound, f"TCP moved {travel * 1e3:.1f} mm in {window_s} s (bound {bound * 1e3:.1f} mm)"


def mean_direction_agreement(states: list[dict], lag: int = 5) -> float:
    """Mean cosine between the TCP's velocity and the hand path's velocity mapped to the base.

    Over TRACK windows of ``lag`` telemetry samples; the hand's direction is taken at the
    sample the site last used (``hand_seq`` → phase of the scripted circle).
    """
    R = np.asarray(AMTConfig().console_to_base, float)
    cosines = []
    for a, b in zip(states, states[lag:]):
        if a["mode"] != "TRACK" or b["mode"] != "TRACK" or b["hand_seq"] is None:
            continue
        v_ee = (np.array(b["ee_position_m"]) - np.array(a["ee_position_m"])) / (b["t"] - a["t"])
        if np.linalg.norm(v_ee) < 0.2 * HAND_SPEED_M_S:
            continue
        phase = 2 * math.pi * (b["hand_seq"] / RATE_HZ) / PERIOD_S
        v_hand = R @ np.array([-math.sin(phase), math.cos(phase), 0.0])
        cosines.append(float(v_ee @ v_hand / np.linalg.norm(v_ee)))
    assert cosines, "no TRACK window with the TCP moving"
    return float(np.mean(cosines))


def first_at_or_after(states: list[dict], t: float, mode: str) -> dict | None:
    return next((s for s in states if s["t"] >= t and s["mode"] == mode), None)


def assert_tracked_throughout(states: list[dict], min_window_s: float) -> list[dict]:
    """From the site's first TRACK to its last (at least ``min_window_s``): TRACK in >= 95 % of
    the telemetry, telemetry at >= 70 % of its 50 Hz and the station's samples at >= 70 % of
    their 30 Hz. The host's own start-up and load are not the site's: a loaded 2-core host has
    made the site's 500 Hz loop skip cycles, and its telemetry goes out every 10th cycle it runs.
    Returns the TRACK states."""
    track = [k for k, s in enumerate(states) if s["mode"] == "TRACK"]
    window = states[track[0]:track[-1] + 1]
    window_s = window[-1]["t"] - window[0]["t"]
    assert window_s >= min_window_s, f"tracked for only {window_s:.2f} s, not {min_window_s:.2f} s"
    tracking = [s for s in window if s["mode"] == "TRACK"]
    assert len(tracking) >= 0.95 * len(window), f"only {len(tracking)} of {len(window)} telemetry samples in TRACK"
    assert len(window) >= 0.7 * window_s * 50, f"only {len(window)} telemetry samples in {window_s:.2f} s"
    seqs = [s["hand_seq"] for s in tracking]
    assert seqs == sorted(seqs), "the site used the station's samples out of order"
    assert max(seqs) - min(seqs) >= 0.7 * window_s * RATE_HZ, f"only {max(seqs) - min(seqs)} samples in {window_s:.2f} s"
    return tracking


# ---------------------------------------------------------------------------
# Tests
# ---------------------------------------------------------------------------
def test_site_tracks_the_stations_hand_path_and_ignores_another_user(deployed):
    # A logged-in user other than `station` streams the same path (and declares the
    # station's liveliness token): the router never lets it reach the site.
    offender, lines = deployed.stream("monitor", seq_start=1_000_000, duration_s=2.0)
    assert lines.wait_for(lambda d: "sent" in d, 20)["sent"] > 30, deployed.logs()
    offender.wait(timeout=10)
    offender_end = time.time()
    station, _ = deployed.stream("station")
    assert deployed.wait_mode("TRACK", 10), f"site never tracked: {deployed.logs()}"
    time.sleep(4.0)
    deployed.topo.stop(station)
    states = deployed.finish()

    before = [s for s in states if s["t"] <= offender_end]
    assert before and all(s["mode"] == "HOLD" and s["hand_seq"] is None and s["rejected"] == 0
                          for s in before), "the site saw the other user's hand samples"
    tracking = assert_tracked_throughout(states, 0.9 * 4.0)
    assert max(s["hand_seq"] for s in tracking) < 1_000_000, "the site used the other user's samples"
    agreement = mean_direction_agreement(states)
    print(f"TCP velocity vs hand velocity: mean cosine {agreement:.3f}")
    assert agreement >= 0.8
    path = np.array([s["ee_position_m"] for s in tracking])
    assert np.ptp(path, axis=0).max() >= 0.5 * 2 * RADIUS_M, "the TCP did not follow the circle"
    assert_within_limits(states)
    assert_no_ee_jump(states)


def assert_holds_then_resumes(states: list[dict], t_fault: float, t_repair: tuple[float, float],
                              hold_within_s: float = HOLD_WITHIN_S) -> None:
    """HOLD within ``hold_within_s`` (200 ms) of the fault, HOLD until the repair began, TRACK
    within 3 s of its end (``t_repair``: when it began and when it was done)."""
    t_repair_begun, t_repaired = t_repair
    before = [s for s in states if t_fault - 1.0 <= s["t"] < t_fault]
    assert before and all(s["mode"] == "TRACK" for s in before), "not tracking before the fault"
    hold = first_at_or_after(states, t_fault, "HOLD")
    assert hold is not None, "the site never held"
    print(f"HOLD {(hold['t'] - t_fault) * 1e3:.0f} ms after the fault ({hold['reason']})")
    assert hold["t"] - t_fault <= hold_within_s
    left = [(round(s["t"] - t_fault, 3), s["mode"]) for s in states
            if hold["t"] <= s["t"] < t_repair_begun and s["mode"] != "HOLD"]
    assert not left, f"the site left HOLD before the repair began (s after the fault, mode): {left[:5]}"
    resumed = first_at_or_after(states, t_repair_begun, "TRACK")
    assert resumed is not None, "tracking never resumed"
    print(f"TRACK {resumed['t'] - t_repaired:.2f} s after the repair was done "
          f"({t_repaired - t_repair_begun:.2f} s to repair); {states[-1]['rejected']} samples rejected")
    assert resumed["t"] - t_repaired <= RESUME_WITHIN_S
    after = [s for s in states if s["t"] >= resumed["t"]]
    assert all(s["mode"] == "TRACK" for s in after[:50]), "tracking did not hold after resuming"
    assert after[-1]["hand_seq"] > resumed["hand_seq"], "no new hand samples after resuming"
    assert_within_limits(states)
    assert_no_ee_jump(states)


def test_link_cut_holds_within_200ms_and_resumes_without_a_jump(deployed):
    states, t_cut, t_restore = deployed.track_through(
        fault=lambda: deployed.topo.set_station_link(up=False),
        repair=lambda: deployed.topo.set_station_link(up=True))
    assert_holds_then_resumes(states, t_cut, t_restore)


def test_router_killed_and_restarted_both_sides_reconnect(deployed):
    def restart() -> None:
        deployed.router = start_router(deployed.topo, deployed.deploy, deployed.tmp / "router.log")

    states, t_kill, t_restart = deployed.track_through(
        fault=lambda: deployed.topo.stop(deployed.router, signal.SIGKILL), repair=restart)
    assert_holds_then_resumes(states, t_kill, t_restart)


def test_real_station_drives_the_site_across_the_namespaces(deployed):
    # The real hmi-station (synthetic glove video) with the shipped station config. Judged from
    # the site's first TRACK on: how long the station takes to start (its imports, the first
    # detections, the filter's convergence) is the host's, and a loaded host has taken 1.3 s more.
    duration_s = 6.0
    config = deployed.deploy.client_config("station", deployed.station_endpoint)
    with open(deployed.tmp / "station.log", "ab") as log:
        station = deployed.topo.popen(deployed.topo.station, str(VENV_BIN / "hmi-station"),
                                      "--source", "synthetic:wave", "--duration", str(duration_s), "--no-view",
                                      "--zenoh-config", str(config), stdout=log, stderr=log)
    assert station.wait(timeout=60) == 0, deployed.logs()
    states = deployed.finish()
    assert any(s["mode"] == "TRACK" for s in states), f"the site never tracked: {deployed.logs()}"
    assert_tracked_throughout(states, 0.5 * duration_s)
    assert_within_limits(states)
