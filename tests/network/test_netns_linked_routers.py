"""Linked routers: a station LAN and a site LAN joined by two routers over TLS.

Four network namespaces (``tests/support/namespaces.py``, :class:`~tests.support.namespaces.LinkedTopology`), in a line:
station — router A (``deploy/router-station-side.json5``) — router B
(``deploy/router-site-side.json5``, which links to A over TLS -- or QUIC, with
``hmi-router --connect`` -- as user ``site-router`` and knows A by its certificate's common name)
— site. The scripted station logs in at A, the real
``hmi-site`` at B; neither can reach the other's router. The platform's e-stop button is
``hmi-estop`` in the site's namespace, logged in at B as ``estop``.

The HOLD bound: when the link goes, hand samples stop; the site holds once it has had no fresh
sample for its watchdog timeout (``LinkConfig.timeout_s``, 150 ms), which is what the target of
"HOLD within 200 ms" rests on. The tests assert HOLD within that configured timeout plus a
generous scheduling margin (telemetry every 20 ms, a 2–3× slower machine) and print the figure.
"""

from __future__ import annotations

import json
import signal
import time

import pytest

from robot_site.config import LinkConfig
from tests.support.processes import TLS_PORT, VENV_BIN, start_router
from test_netns_site import (RESUME_WITHIN_S, Deployed, assert_holds_then_resumes, assert_no_ee_jump,
                             assert_within_limits, first_at_or_after, mean_direction_agreement, started)

pytestmark = [pytest.mark.netns, pytest.mark.slow]

SCHEDULING_MARGIN_S = 0.2
HOLD_WITHIN_S = LinkConfig().timeout_s + SCHEDULING_MARGIN_S
ESTOP_WITHIN_S = 5.0  # from starting hmi-estop (a Python process) to ESTOP in the telemetry


class LinkedDeployed(Deployed):
    """:class:`~test_netns_site.Deployed` with two linked routers: the station at A, the site at B."""

    def start_routers(self) -> None:
        self.topo.set_router_link(up=True)
        self.router = start_router(self.topo, self.deploy, self.tmp / "router-a.log")
        self.router_b = self.start_router_b()

    link: tuple[str, ...] = ()  # hmi-router flags of router B (e.g. --connect another endpoint)

    def start_router_b(self):
        t = self.topo
        return start_router(t, self.deploy, self.tmp / "router-b.log", ns=t.router_b,
                            config=self.deploy.site_router_config, probe_ip=t.router_site_ip, extra=self.link)

    def estop(self, *args: str) -> tuple[dict, float]:
        """``hmi-estop`` in the site's namespace, logged in at router B as ``estop``; what it
        printed and when it started."""
        config = self.deploy.client_config("estop", self.site_endpoint)
        started = time.time()
        done = self.topo.run(self.topo.site, str(VENV_BIN / "hmi-estop"), "--robot", "arm0", "--zenoh-config",
                             str(config), "--source", "platform-button", *args, timeout_s=60)
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout.splitlines()[-1]), started

    def site_state(self, mode: str, since: float, timeout_s: float) -> dict | None:
        """The first state in ``mode`` stamped at or after ``since`` in the site's own telemetry log."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for line in self.telemetry.read_text().splitlines():
                try:
                    state = json.loads(line)["state"]
                except (ValueError, KeyError):
                    continue  # the line being written
                if state["t"] >= since and state["mode"] == mode:
                    return state
            time.sleep(0.05)
        return None


@pytest.fixture
def deployed(linked_topology, linked_deployment, tmp_path):
    yield from started(LinkedDeployed(linked_topology, linked_deployment, tmp_path))


def test_site_tracks_through_both_routers_and_holds_while_their_link_is_cut(deployed):
    t = deployed.topo
    states, t_cut, t_restore = deployed.track_through(fault=lambda: t.set_router_link(up=False),
                                                      repair=lambda: t.set_router_link(up=True))
    before = [s for s in states if s["t"] < t_cut]
    agreement = mean_direction_agreement(before)
    print(f"TCP direction agreement with the hand path through both routers: {agreement:.3f}")
    assert agreement >= 0.8
    assert_holds_then_resumes(states, t_cut, t_restore, hold_within_s=HOLD_WITHIN_S)


def test_site_side_router_restarted_both_sides_reconnect(deployed):
    def restart() -> None:
        deployed.router_b = deployed.start_router_b()

    states, t_kill, t_restart = deployed.track_through(
        fault=lambda: deployed.topo.stop(deployed.router_b, signal.SIGKILL), repair=restart)
    assert_holds_then_resumes(states, t_kill, t_restart, hold_within_s=HOLD_WITHIN_S)
    # The station's side sees the site again (telemetry through B, the link, then A).
    after = [d for d in deployed.state.snapshot() if "msg" in d and d["rx_t"] > t_restart[1]]
    assert after, "the station-side listener got no telemetry after router B restarted"


def test_local_estop_reaches_the_site_while_the_link_is_cut(deployed):
    t = deployed.topo
    station, _ = deployed.stream("station")
    assert deployed.wait_mode("TRACK", 10), f"site never tracked: {deployed.logs()}"
    time.sleep(1.0)
    t_cut = time.time()
    t.set_router_link(up=False)
    held = deployed.site_state("HOLD", t_cut, 5)
    assert held, "the site did not hold when the link was cut"
    sent, t_pressed = deployed.estop("--reason", "pressed on the platform")
    assert sent["engage"] is True and sent["matched"] is True
    engaged = deployed.site_state("ESTOP", t_pressed, ESTOP_WITHIN_S)
    assert engaged is not None, f"the local e-stop did not reach the site during the cut: {deployed.logs()}"
    print(f"ESTOP {engaged['t'] - t_pressed:.2f} s after starting hmi-estop, link cut")
    assert engaged["reason"] == "e-stop by platform-button: pressed on the platform"
    # The link returns and fresh hand samples flow again: the e-stop stays latched.
    t_restore = time.time()
    t.set_router_link(up=True)
    time.sleep(RESUME_WITHIN_S)
    _, t_release = deployed.estop("--release")
    resumed = deployed.site_state("TRACK", t_release, RESUME_WITHIN_S + 2.0)
    t.stop(station)
    states = deployed.finish()
    latched = [s for s in states if engaged["t"] <= s["t"] < t_release]
    assert latched and all(s["mode"] == "ESTOP" for s in latched), "the e-stop did not stay latched"
    assert any(s["hand_age_s"] is not None and s["t"] > t_restore + 1.0 and s["hand_age_s"] < 0.5
               for s in latched), "no fresh hand samples reached the site after the link came back"
    assert resumed is not None, "tracking did not resume after the release"
    assert first_at_or_after(states, held["t"], "TRACK")["t"] >= t_release, "tracked before the release"
    assert_within_limits(states)
    assert_no_ee_jump(states)


def test_routers_linked_over_quic_carry_both_ways(linked_topology, linked_deployment, tmp_path):
    # Router B's link endpoint from the command line (`hmi-router --connect`), over QUIC (UDP).
    t = linked_topology
    d = LinkedDeployed(t, linked_deployment, tmp_path)
    d.link = ("--connect", f"quic/{t.router_a_link_ip}:{TLS_PORT}")
    try:
        d.start()  # returns once the site's telemetry reached the station through both routers
        station, _ = d.stream("station")
        assert d.wait_mode("TRACK", 10), f"the site did not track over the QUIC link: {d.logs()}"
        # No TCP connection between the two routers: the link is the QUIC one (UDP 7448).
        for ns, peer in ((t.router, t.router_b_link_ip), (t.router_b, t.router_a_link_ip)):
            tcp = t.run(ns, "ss", "-Htn", "state", "established").stdout
            assert peer not in tcp, f"a TCP connection between the routers: {tcp!r}"
        t.stop(station)
    finally:
        t.stop_all()
