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
    """A running ``hmi-router`` on 127.0.0.1:<free port>; yields its endpoint string."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with Router(listen=[endpoint], log_file=tmp_path / "router.log"):
        yield endpoint
