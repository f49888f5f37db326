"""Across networks: isolation, transports, login and access control.

Three network namespaces (tests/support/namespaces.py): the station and the site each reach only
the router's namespace, where the real ``hmi-router`` runs with the shipped
``deploy/router-secure.json5`` (TLS + QUIC + loopback TCP, user/password, ACL).
Clients are real Zenoh sessions in tool processes inside the namespaces, with
configs made from the shipped ``deploy/*-zenoh.json5``.
"""

from __future__ import annotations

import time

import pytest

from tests.support.processes import TCP_PORT, TLS_PORT, connect_error, start_router, tool


pytestmark = pytest.mark.netns

OPEN_TIMEOUT_S = "3"


@pytest.fixture(scope="module")
def router(topology, deployment, tmp_path_factory):
    log = tmp_path_factory.mktemp("router") / "router.log"
    proc = start_router(topology, deployment, log)
    yield proc
    topology.stop(proc)


def station_endpoint(topo, proto: str = "tls") -> str:
    return f"{proto}/{topo.router_station_ip}:{TLS_PORT}"


def site_endpoint(topo) -> str:
    return f"tls/{topo.router_site_ip}:{TLS_PORT}"


def logins(topo, attempts: list[tuple[str, str]]) -> list[dict]:
    """Open sessions concurrently, one per ``(namespace, config)``; their first lines."""
    started = [tool(topo, ns, "zenoh_listen", "--config", str(cfg), "--liveliness", "hmi/none/alive/*",
                    "--open-timeout-s", OPEN_TIMEOUT_S) for ns, cfg in attempts]
    firsts = [lines.wait_for(lambda d: "ready" in d, timeout_s=15) for _, lines in started]
    for proc, _ in started:
        topo.stop(proc)
    return firsts


def test_station_and_site_reach_each_other_only_through_the_router(topology, router):
    t = topology
    assert connect_error(t, t.station, t.router_station_ip, TLS_PORT) == "ok"
    assert connect_error(t, t.site, t.router_site_ip, TLS_PORT) == "ok"
    # No route from one side to the other, not even to the router's far interface.
    assert connect_error(t, t.station, t.site_ip, TLS_PORT) == "ENETUNREACH"
    assert connect_error(t, t.station, t.router_site_ip, TLS_PORT) == "ENETUNREACH"
    assert connect_error(t, t.site, t.station_ip, TLS_PORT) == "ENETUNREACH"
    assert connect_error(t, t.site, t.router_station_ip, TLS_PORT) == "ENETUNREACH"
    assert t.read_sysctl(t.router, "net/ipv4/ip_forward") == "0"


def test_router_serves_tls_and_quic_and_plain_tcp_only_on_its_loopback(topology, deployment, router):
    t, d = topology, deployment
    tls, quic, loop_tcp = logins(t, [
        (t.station, d.client_config("station", station_endpoint(t, "tls"))),
        (t.station, d.client_config("station", station_endpoint(t, "quic"))),
        (t.router, d.client_config("monitor", f"tcp/127.0.0.1:{TCP_PORT}")),
    ])
    assert tls["ready"] is True, tls
    assert quic["ready"] is True, quic
    assert loop_tcp["ready"] is True, loop_tcp
    assert connect_error(t, t.station, t.router_station_ip, TCP_PORT) == "ECONNREFUSED"


def test_wrong_password_and_unknown_user_are_refused(topology, deployment, router):
    t, d = topology, deployment
    good, wrong, unknown, no_ca = logins(t, [
        (t.station, d.client_config("station", station_endpoint(t))),
        (t.station, d.client_config("station", station_endpoint(t), password=d.passwords["station"] + "x")),
        (t.station, d.client_config("mallory", station_endpoint(t), password=d.passwords["station"])),
        (t.site, d.client_config("site", site_endpoint(t), ca=False)),
    ])
    assert good["ready"] is True, good
    for refused in (wrong, unknown, no_ca):
        assert refused["ready"] is False, refused
        assert "Unable to connect" in refused["error"]


def test_only_the_station_user_drives_the_hand_key_and_only_the_site_user_the_state_key(
        topology, deployment, router, tmp_path):
    t, d = topology, deployment
    st_ep, si_ep = station_endpoint(t), site_endpoint(t)
    log = tmp_path / "tools.log"
    listeners = {
        "hand": tool(t, t.site, "zenoh_listen", "--config", str(d.client_config("site", si_ep)),
                     "--key", "hmi/arm0/hand", "--decode", "hand", log=log),
        "state": tool(t, t.site, "zenoh_listen", "--config", str(d.client_config("monitor", si_ep)),
                      "--key", "hmi/arm0/state", "--decode", "hand", log=log),
        "alive": tool(t, t.site, "zenoh_listen", "--config", str(d.client_config("site", si_ep)),
                      "--liveliness", "hmi/arm0/alive/station", log=log),
    }
    for name, (_, lines) in listeners.items():
        first = lines.wait_for(lambda doc: "ready" in doc, 15)
        assert first and first["ready"], f"{name} listener did not start: {first}"

    def publish(user: str, seq_start: int, *extra: str):
        return tool(t, t.station, "hand_path_publisher", "--config", str(d.client_config(user, st_ep)),
                    "--duration-s", "1.5", "--seq-start", str(seq_start), *extra, log=log)

    def finish(publishers) -> None:
        for proc, lines in publishers:
            done = lines.wait_for(lambda doc: "sent" in doc, 20)
            assert done and done["sent"] > 30, f"a publisher did not log in and publish: {done}"
            proc.wait(timeout=10)

    # Logged-in users without the right: monitor and site on the hand key; each also
    # declares the station's liveliness token.
    finish([publish("monitor", 1_000_000), publish("site", 2_000_000)])
    # The rightful publishers, and the station user on the state key.
    rightful_start = time.time()
    finish([publish("station", 0), publish("site", 4_000_000, "--key", "hmi/arm0/state"),
            publish("station", 3_000_000, "--key", "hmi/arm0/state")])
    listeners["hand"][1].wait_for(lambda doc: False, 0.5)  # let the last samples arrive

    hand_seqs = [doc["msg"]["seq"] for doc in listeners["hand"][1].snapshot() if "msg" in doc]
    assert hand_seqs, "the site saw none of the station's hand samples"
    assert max(hand_seqs) < 1_000_000, "the site saw hand samples of a user other than station"
    state_seqs = [doc["msg"]["seq"] for doc in listeners["state"][1].snapshot() if "msg" in doc]
    assert state_seqs and min(state_seqs) >= 4_000_000, "state key: expected only the site user's samples"
    token_puts = [doc for doc in listeners["alive"][1].snapshot() if doc.get("kind") == "PUT"]
    assert token_puts, "the rightful station's liveliness token was not seen"
    assert all(doc["rx_t"] >= rightful_start for doc in token_puts), "another user's station token was seen"
