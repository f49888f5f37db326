"""Fixtures of the network-namespace tests (``tests/support/namespaces.py``): module-scoped; the
namespaces and every process started in them are removed even when a test fails."""

from __future__ import annotations

import pytest

from tests.support.deployment import make_deployment, make_linked_deployment
from tests.support.namespaces import listed, make_linked_topology, make_topology, unavailable_reason
from tests.support.processes import TLS_PORT



def _namespaces_for_module(make):
    reason = unavailable_reason()
    if reason:
        pytest.skip(reason)
    topo = make()
    try:
        yield topo
    finally:
        problems = topo.remove()
        left = listed() & set(topo.namespaces)
        assert not left, f"namespaces not removed: {left}"
        if problems:
            print("netns teardown:", "; ".join(problems))


@pytest.fixture(scope="module")
def topology():
    """Fresh station/router/site namespaces for one test module; always removed after it."""
    yield from _namespaces_for_module(make_topology)


@pytest.fixture(scope="module")
def deployment(topology, tmp_path_factory):
    """Certificates for both router addresses, fresh passwords, the router config."""
    return make_deployment(tmp_path_factory.mktemp("deployment"),
                           (topology.router_station_ip, topology.router_site_ip))


@pytest.fixture(scope="module")
def linked_topology():
    """Fresh station / router A / router B / site namespaces (prefix ``hmi17-``)."""
    yield from _namespaces_for_module(lambda: make_linked_topology("hmi17-"))


@pytest.fixture(scope="module")
def linked_deployment(linked_topology, tmp_path_factory):
    """Both routers' certificates, users and configs; router B links to A over TLS."""
    t = linked_topology
    return make_linked_deployment(tmp_path_factory.mktemp("linked"), (t.router_station_ip, t.router_a_link_ip),
                                  (t.router_site_ip,), f"tls/{t.router_a_link_ip}:{TLS_PORT}")
