"""Fixtures shared by the suite: a real ``hmi-router`` subprocess on a free loopback port (as shipped,
uncapped, or ``deploy/router-secure.json5`` with its logins). The network-namespace fixtures are
``tests/network/conftest.py``'s; the helpers the tests import are the ``tests.support`` package."""

from __future__ import annotations

import json
import secrets

import json5
import pytest

from experiment.processes import Router, free_port
from tests.support.deployment import DEPLOY


def pytest_sessionfinish(session, exitstatus):
    # "No tests collected" is a failure for this project's CI, not a pass.
    if exitstatus == pytest.ExitCode.NO_TESTS_COLLECTED:
        session.exitstatus = pytest.ExitCode.TESTS_FAILED


@pytest.fixture
def router_endpoint(tmp_path):
    """A running ``hmi-router`` on 127.0.0.1:<free port> with the shipped ``deploy/router.json5``
    (the hand stream capped at 50 samples a second from each station); yields its endpoint string."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Router(listen=[endpoint], log_file=tmp_path / "router.log"):
        yield endpoint


@pytest.fixture
def uncapped_router_endpoint(tmp_path):
    """:func:`router_endpoint` without the cap, for tests that send hand samples faster on purpose."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Router(listen=[endpoint], log_file=tmp_path / "router.log", capped=False):
        yield endpoint


@pytest.fixture
def secure_router(tmp_path):
    """``deploy/router-secure.json5`` on a free loopback port with fresh passwords; (endpoint, client configs)."""
    users = ("station", "site", "safety")
    passwords = {u: secrets.token_urlsafe(12) for u in users}
    (tmp_path / "users.txt").write_text("".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    cfg = json5.loads((DEPLOY / "router-secure.json5").read_text())
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg["listen"]["endpoints"] = [endpoint]
    del cfg["transport"]["link"]["tls"]  # no TLS listener here; the login and the ACL are the file's
    cfg["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(tmp_path / "users.txt")
    (tmp_path / "router.json5").write_text(json.dumps(cfg))
    clients = {}
    for user, password in passwords.items():
        clients[user] = tmp_path / f"{user}.json5"
        clients[user].write_text(json.dumps({"mode": "client", "connect": {"endpoints": [endpoint]},
                                             "scouting": {"multicast": {"enabled": False}},
                                             "transport": {"auth": {"usrpwd": {"user": user, "password": password}}}}))
    with Router(listen=[endpoint], log_file=tmp_path / "router.log", extra=["--config", str(tmp_path / "router.json5")]):
        yield clients
