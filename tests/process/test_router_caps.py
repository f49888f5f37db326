"""The routers' cap on the hand stream (docs/networks.md, "The hand stream is capped"): the shipped configs'
``downsampling`` in real ``hmi-router`` processes, with real Zenoh sessions on loopback.

A flood of hand samples reaches a subscriber at no more than the cap, an ordinary 30 Hz stream
passes whole, e-stops, telemetry, video and liveliness are not capped; through a station-side and
a site-side router linked to each other the stream is capped once, not twice; a bad rule stops
``hmi-router`` with exit status 2 and a message.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import json5
import pytest

from experiment.processes import Router, free_port
from shared import keys, session

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"
CAP_HZ = 50.0
ROBOT = "cap0"
#: arrivals counted over a window may see one sample more (or fewer) than the router passed in it
SLACK = 1


class Arrivals:
    """Arrival times (``time.perf_counter``) of the samples on each key."""

    def __init__(self, zs, key_exprs: list[str]):
        self.times: dict[str, list[float]] = {k: [] for k in key_exprs}
        self._lock = threading.Lock()
        self._subs = [zs.declare_subscriber(k, self._on_sample) for k in key_exprs]

    def _on_sample(self, sample) -> None:
        with self._lock:
            self.times[str(sample.key_expr)].append(time.perf_counter())

    def count(self, key: str, since: float = 0.0) -> int:
        with self._lock:
            return sum(t >= since for t in self.times[key])

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def _put_at(publishers: dict[str, object], rates_hz: dict[str, float], seconds: float) -> dict[str, int]:
    """Put 100-byte payloads on each publisher at its rate for ``seconds``, paced every 1 ms; how many each."""
    sent = dict.fromkeys(publishers, 0)
    t0 = time.perf_counter()
    k = 0
    while (elapsed := time.perf_counter() - t0) < seconds:
        for key, pub in publishers.items():
            while sent[key] < elapsed * rates_hz[key]:
                pub.put(b"x" * 100)
                sent[key] += 1
        k += 1
        time.sleep(max(0.0, t0 + k * 0.001 - time.perf_counter()))
    return sent


def _wait_until_routed(pub, arrivals: Arrivals, key: str, timeout_s: float = 10.0) -> None:
    """Put on ``key`` every 0.1 s until one arrives (the subscription has crossed the routers)."""
    deadline = time.monotonic() + timeout_s
    while arrivals.count(key) == 0:
        assert time.monotonic() < deadline, f"nothing on {key} crossed the router(s) in {timeout_s} s"
        pub.put(b"probe")
        time.sleep(0.1)


def _flood_through(station_endpoint: str, site_endpoint: str, seconds: float = 2.0) -> tuple[dict, dict, int, float]:
    """A station session floods the hand key (2,000/s) and puts e-stops, telemetry and video at
    200/s each through the router(s); a site session receives, and a third session on the
    station's router receives the hand samples there. (sent, received at the site, hand samples
    received on the station's router, seconds)."""
    station, site, beside = (session.open_session(session.ZenohSettings(connect=[e]))
                             for e in (station_endpoint, site_endpoint, station_endpoint))
    hand = keys.hand(ROBOT)
    flooded = [hand, keys.estop(ROBOT), keys.state(ROBOT), keys.camera(ROBOT)]
    try:
        arrivals, there = Arrivals(site, flooded), Arrivals(beside, [hand])
        pubs = {k: station.declare_publisher(k) for k in flooded}
        for key in flooded:
            _wait_until_routed(pubs[key], arrivals, key)
        _wait_until_routed(pubs[hand], there, hand)
        time.sleep(0.2)  # the probes' window closes
        t0 = time.perf_counter()
        sent = _put_at(pubs, {hand: 2000.0, **{k: 200.0 for k in flooded[1:]}}, seconds)
        elapsed = time.perf_counter() - t0
        time.sleep(0.3)  # the last samples arrive
        received = {k: arrivals.count(k, since=t0) for k in flooded}
        received_there = there.count(hand, since=t0)
        arrivals.close()
        there.close()
    finally:
        for zs in (station, site, beside):
            zs.close()
    return sent, received, received_there, elapsed


def _assert_capped(sent: dict, received: dict, elapsed: float) -> None:
    hand = keys.hand(ROBOT)
    assert CAP_HZ * elapsed / 2 <= received[hand] <= CAP_HZ * elapsed + SLACK, \
        f"{received[hand]} hand samples in {elapsed:.2f} s: {received}"
    for key in (keys.estop(ROBOT), keys.state(ROBOT), keys.camera(ROBOT)):
        assert received[key] == sent[key], f"{key} was capped: {received[key]} of {sent[key]}"


def test_the_shipped_router_caps_a_flood_of_hand_samples_and_nothing_else(router_endpoint):
    sent, received, _, elapsed = _flood_through(router_endpoint, router_endpoint)
    print(f"sent {sent}, received {received} in {elapsed:.2f} s")
    _assert_capped(sent, received, elapsed)


def test_a_camera_rate_stream_and_liveliness_pass_the_shipped_router_whole(router_endpoint):
    station = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    site = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    tokens = []
    try:
        arrivals = Arrivals(site, [keys.hand(ROBOT)])
        site.liveliness().declare_subscriber(keys.alive(ROBOT, "station"), lambda s: tokens.append(str(s.kind)))
        pub = station.declare_publisher(keys.hand(ROBOT))
        _wait_until_routed(pub, arrivals, keys.hand(ROBOT))
        time.sleep(0.2)
        t0 = time.perf_counter()
        sent = _put_at({"hand": pub}, {"hand": 30.0}, 2.0)["hand"]
        token = station.liveliness().declare_token(keys.alive(ROBOT, "station"))
        time.sleep(0.3)
        token.undeclare()
        time.sleep(0.3)
        assert arrivals.count(keys.hand(ROBOT), since=t0) == sent
        assert tokens == ["SampleKind.PUT", "SampleKind.DELETE"], tokens
    finally:
        station.close()
        site.close()


def _linked_config(tmp_path: Path, name: str, endpoint: str, connect: str | None = None) -> Path:
    """A plain-TCP router config with the ``downsampling`` of the shipped ``name`` (its TLS,
    logins and access control are the netns tests'), optionally linking to ``connect``."""
    config = {"mode": "router", "listen": {"endpoints": [endpoint]},
              "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
              "downsampling": json5.loads((DEPLOY / name).read_text())["downsampling"]}
    if connect:
        config["connect"] = {"endpoints": [connect]}
    path = tmp_path / name
    path.write_text(json.dumps(config))
    return path


def test_linked_routers_cap_the_hand_stream_once_and_nothing_else(tmp_path):
    # station → station-side router (its ingress cap, 50/s) → link → site-side router (its egress
    # backstop, 100/s) → site
    a, b = (f"tcp/127.0.0.1:{free_port()}" for _ in range(2))
    config_a = _linked_config(tmp_path, "router-station-side.json5", a)
    config_b = _linked_config(tmp_path, "router-site-side.json5", b, connect=a)
    with Router(listen=[a], log_file=tmp_path / "router-a.log", extra=["--config", str(config_a)]), \
            Router(listen=[b], log_file=tmp_path / "router-b.log", extra=["--config", str(config_b)]):
        sent, received, passed_a, elapsed = _flood_through(a, b)
    print(f"sent {sent}, received {received} in {elapsed:.2f} s; {passed_a} passed router A's cap")
    _assert_capped(sent, received, elapsed)
    # capped once: what router A let through reaches the site whole (a second 50/s on the way
    # would drop about every other one, its 20 ms measured from its own arrival times)
    assert received[keys.hand(ROBOT)] >= passed_a - SLACK, f"{received}, {passed_a} passed router A"
    assert "downsampling: hmi/*/hand: 50/s ingress" in (tmp_path / "router-a.log").read_text()
    assert "downsampling: hmi/*/hand: 100/s egress" in (tmp_path / "router-b.log").read_text()


@pytest.mark.parametrize("rule, says", [
    ('{ key_expr: "hmi/*/hand", frequency: 50 }', "unknown field `frequency`, expected `key_expr` or `freq`"),
    ('{ key_expr: "hmi/*/hand/", freq: 50 }', "Invalid Key Expr `hmi/*/hand/`"),
    ('{ key_expr: "hmi/*/hand", freq: 0 }', "downsampling[0].rules[0] (hmi/*/hand): freq must be a positive number"),
    ('{ key_expr: "hmi/*/hand", freq: -50 }', "downsampling[0].rules[0] (hmi/*/hand): freq must be a positive number"),
])
def test_hmi_router_refuses_a_bad_downsampling_rule_and_exits_2(tmp_path, rule, says):
    bad = tmp_path / "router.json5"
    bad.write_text(f'{{ mode: "router", downsampling: [ {{ messages: ["put"], flows: ["ingress"], rules: [ {rule} ] }} ] }}')
    result = subprocess.run([sys.executable, "-c", "import sys; from shared.router import main; sys.exit(main())",
                             "--config", str(bad), "--listen", f"tcp/127.0.0.1:{free_port()}"],
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 2, result.stderr
    assert f"cannot start the router: {bad}" in result.stderr and says in result.stderr, result.stderr
    assert ".rs:" not in result.stderr  # Zenoh's own words, not its source location
