"""Access per robot on one router: ``deploy/router-per-robot.json5`` as shipped,
with only its listener moved to a free loopback port and fresh passwords.

Two robots, two station users: ``station-robotA`` and ``station-robotB`` each stream a hand path
to *both* robots (and an e-stop to the other one); the sites' users ``site-robotA`` and
``site-robotB`` listen on their own robot's keys. Each site must see only its own station's
samples: A cannot drive robot B, B cannot drive robot A, and neither can stop the other's robot.
All sessions are real Zenoh clients logging in at the real ``hmi-router``.
"""

from __future__ import annotations

import json
import secrets
import subprocess
import sys

import json5
import pytest

from experiment.processes import Router, free_port
from tests.support.deployment import DEPLOY
from tests.support.json_lines import JsonLines
from tests.support.processes import TOOLS

pytestmark = pytest.mark.slow

ROBOTS = ("robotA", "robotB")
USERS = ("station-robotA", "site-robotA", "station-robotB", "site-robotB", "monitor")
BIN = sys.executable.rsplit("/", 1)[0]


@pytest.fixture
def router(tmp_path):
    """The per-robot router on a free loopback port; yields (endpoint, passwords, tmp_path)."""
    passwords = {u: secrets.token_urlsafe(12) for u in USERS}
    users = tmp_path / "users.txt"
    users.write_text("".join(f"{u}:{pw}\n" for u, pw in passwords.items()))
    cfg = json5.loads((DEPLOY / "router-per-robot.json5").read_text())
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cfg["listen"]["endpoints"] = [endpoint]
    del cfg["transport"]["link"]["tls"]  # no TLS listener here; the login and the ACL are the file's
    cfg["transport"]["auth"]["usrpwd"]["dictionary_file"] = str(users)
    (tmp_path / "router.json5").write_text(json.dumps(cfg))
    with Router(listen=[endpoint], log_file=tmp_path / "router.log", extra=["--config", str(tmp_path / "router.json5")]):
        yield endpoint, passwords, tmp_path


def client_config(tmp_path, endpoint: str, user: str, password: str):
    path = tmp_path / f"{user}.json5"
    path.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [endpoint]},
                                "scouting": {"multicast": {"enabled": False}},
                                "transport": {"auth": {"usrpwd": {"user": user, "password": password}}}}))
    return path


def test_each_station_user_drives_only_its_own_robot(router):
    endpoint, passwords, tmp = router
    config = {u: client_config(tmp, endpoint, u, pw) for u, pw in passwords.items()}
    log = open(tmp / "tools.log", "ab")
    procs = []

    def run(tool: str, *args: str) -> JsonLines:
        proc = subprocess.Popen([sys.executable, str(TOOLS / f"{tool}.py"), *args], stdout=subprocess.PIPE,
                                stderr=log, text=True)
        procs.append(proc)
        return JsonLines(proc)

    try:
        heard = {(robot, key): run("zenoh_listen", "--config", str(config[f"site-{robot}"]),
                                   "--key", f"hmi/{robot}/{key}", *(["--decode", "hand"] if key == "hand" else []))
                 for robot in ROBOTS for key in ("hand", "estop")}
        for lines in heard.values():
            first = lines.wait_for(lambda d: "ready" in d, 30)
            assert first and first["ready"], first
        # station-robotX streams to both robots: seq 0.. on its own, 1,000,000.. on the other's.
        streams = [run("hand_path_publisher", "--config", str(config[f"station-{me}"]), "--robot", robot,
                       "--duration-s", "1.5", "--seq-start", "0" if robot == me else "1000000")
                   for me in ROBOTS for robot in ROBOTS]
        for lines in streams:
            done = lines.wait_for(lambda d: "sent" in d, 30)
            assert done and done["sent"] > 30, f"a publisher did not log in and publish: {done}"
        # Each station user tries to e-stop the other's robot.
        for me, other in (ROBOTS, ROBOTS[::-1]):
            stopped = subprocess.run([f"{BIN}/hmi-estop", "--robot", other, "--zenoh-config", str(config[f"station-{me}"]),
                                      "--source", f"station-{me}", "--timeout-s", "1"],
                                     capture_output=True, text=True, timeout=60)
            assert stopped.returncode == 1, "the router let a station see another robot's e-stop subscriber"
        heard[ROBOTS[0], "hand"].wait_for(lambda d: False, 0.5)  # let the last samples arrive
    finally:
        for proc in procs:
            proc.terminate()
            proc.wait(timeout=10)
        log.close()
    for robot in ROBOTS:
        seqs = [d["msg"]["seq"] for d in heard[robot, "hand"].snapshot() if "msg" in d]
        assert len(seqs) > 30, f"{robot}'s site did not get its own station's samples"
        assert max(seqs) < 1_000_000, f"{robot}'s site got hand samples from the other robot's station user"
        assert not [d for d in heard[robot, "estop"].snapshot() if "key" in d], f"{robot} got another user's e-stop"
