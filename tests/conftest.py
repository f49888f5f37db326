"""Fixtures shared by the suite: a real ``hmi-router`` subprocess on a free loopback port."""

from __future__ import annotations

import pytest

from experiment.processes import Router, free_port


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
