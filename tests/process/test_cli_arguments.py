"""Every CLI refuses bad arguments and configuration at once, with exit status 2, before it opens
Zenoh or waits for anything. Each command is pointed at a router endpoint where nothing
listens: a command that got as far as Zenoh would wait there for ever (the timeout fails it)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from experiment.processes import free_port

BIN = Path(sys.executable).parent
NOWHERE = f"tcp/127.0.0.1:{free_port()}"
#: generous: a slow machine imports Pinocchio, OpenCV and Zenoh in a few seconds
TIMEOUT_S = 60.0

CASES = [
    ("hmi-station", ["--source", "bogus", "--connect", NOWHERE, "--no-view"], "bad source"),
    ("hmi-station", ["--source", "replay:/nonexistent/rec", "--connect", NOWHERE, "--no-view"], "no such directory"),
    ("hmi-station", ["--source", "synthetic:wave", "--robot", "a/b", "--connect", NOWHERE, "--no-view"], "invalid robot id"),
    ("hmi-station", ["--source", "synthetic:operator", "--operator-log", "/nonexistent/dir/log.json",
                     "--connect", NOWHERE, "--no-view"], "--operator-log"),
    ("hmi-station", ["--source", "synthetic:wave", "--zenoh-config", "/nonexistent.json5", "--no-view"], "/nonexistent.json5"),
    ("hmi-site", ["--model", "bogus", "--connect", NOWHERE], "unknown robot"),
    ("hmi-site", ["--limits", "/nonexistent.toml", "--connect", NOWHERE], "goes with a .urdf model"),
    ("hmi-site", ["--robot", "a b", "--connect", NOWHERE], "invalid robot id"),
    ("hmi-site", ["--rate", "5", "--connect", NOWHERE], "rate_hz"),
    ("hmi-site", ["--rt-priority", "100", "--connect", NOWHERE], "rt_priority"),
    ("hmi-site", ["--zenoh-config", "/nonexistent.json5"], "/nonexistent.json5"),
    ("hmi-router", ["--listen", "bogus"], "bogus"),
    ("hmi-router", ["--connect", "bogus"], "bogus"),
    ("hmi-estop", ["--connect", NOWHERE], "--robot"),
    ("hmi-estop", ["--robot", "a/b", "--connect", NOWHERE], "invalid robot id"),
    ("hmi-estop", ["--robot", "arm0", "--reason", "x" * 300, "--connect", NOWHERE], "estop.reason"),
    ("hmi-estop", ["--robot", "arm0", "--timeout-s", "0", "--connect", NOWHERE], "--timeout-s"),
    ("hmi-estop", ["--robot", "arm0", "--zenoh-config", "/nonexistent.json5"], "/nonexistent.json5"),
    ("hmi-demo", ["--seed", "-1"], "--seed"),
    ("hmi-demo", ["--out", "/proc/no/such/dir"], "--out"),
    ("hmi-bench", ["flood", "--rate", "5"], "--rate"),
    ("hmi-bench", ["flood", "--flooder-nice", "20"], "--flooder-nice"),
    ("hmi-bench", ["fleet", "--robots", "1,0"], "--robots"),
    ("hmi-bench", ["amt-study", "--seeds", "1-5"], "training seeds"),
    ("hmi-bench", ["amt-study", "--candidates", "c99"], "unknown candidates"),
    ("hmi-station", ["--source", "realsense-file:/nonexistent.db3", "--connect", NOWHERE, "--no-view"], "no such file"),
    ("hmi-station", ["--source", "synthetic:wave", "--calibrate", "/nonexistent/dir/glove.toml", "--connect", NOWHERE,
                     "--no-view"], "no such directory"),
    ("hmi-station", ["--source", "synthetic:wave", "--calibrate", "glove.json", "--connect", NOWHERE, "--no-view"],
     "needs the .toml suffix"),
    ("hmi-station", ["--source", "synthetic:operator", "--calibrate", "glove.toml", "--connect", NOWHERE, "--no-view"],
     "--calibrate needs a camera"),
    ("hmi-bench", ["calibration", "--duration", "2"], "--duration"),
    ("hmi-record", ["--out", "/nonexistent/dir/x.mcap", "--connect", NOWHERE], "no such directory"),
    ("hmi-record", ["--robot", "a/b", "--out", "x.mcap", "--connect", NOWHERE], "invalid robot id"),
    ("hmi-replay", ["/nonexistent.mcap", "--connect", NOWHERE], "cannot read it"),
]


@pytest.mark.parametrize("command, args, says", CASES, ids=[f"{c} {' '.join(a[:2])}" for c, a, _ in CASES])
def test_bad_arguments_are_refused_at_once(command, args, says):
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    result = subprocess.run([str(BIN / command), *args], capture_output=True, text=True, timeout=TIMEOUT_S, env=env)
    assert result.returncode == 2, (result.returncode, result.stderr[-2000:])
    assert says in result.stderr, result.stderr[-2000:]
    assert "Traceback" not in result.stderr
