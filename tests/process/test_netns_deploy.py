"""Across networks: the shipped deployment files themselves (no root needed).

The network-namespace tests use these files with only paths, addresses and passwords
replaced; here they are checked as shipped: Zenoh's own parser reads them, the
access-control policies name existing rules and subjects, every router config caps the hand
stream and nothing else where it should (``tests/process/test_router_caps.py`` runs the caps), ``make-certs.sh`` makes
certificates that a TLS client accepts for exactly the given names and refuses bad
arguments without writing anything, and the systemd units pass ``systemd-analyze verify``.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import json5
import pytest
import zenoh

from shared import keys
from shared.router import downsampling_caps, tightest_cap_hz
from tests.support.deployment import DEPLOY

ZENOH_FILES = ["router.json5", "router-secure.json5", "router-station-side.json5", "router-site-side.json5",
               "router-per-robot.json5",
               "station-zenoh.json5", "site-zenoh.json5"]
#: router config with access control -> its example users file
SECURE_ROUTERS = {"router-secure.json5": "users.example.txt",
                  "router-station-side.json5": "users-station-side.example.txt",
                  "router-site-side.json5": "users-site-side.example.txt",
                  "router-per-robot.json5": "users-per-robot.example.txt"}
UNITS = sorted((DEPLOY / "systemd").glob("*.service"))
#: router config -> its caps on a robot's hand stream (flows, samples a second): 50 from each
#: station where stations log in, the 100 backstop toward each site where sites log in
HAND_CAPS = {"router.json5": {(("ingress",), 50.0), (("egress",), 100.0)},
             "router-secure.json5": {(("ingress",), 50.0), (("egress",), 100.0)},
             "router-per-robot.json5": {(("ingress",), 50.0), (("egress",), 100.0)},
             "router-station-side.json5": {(("ingress",), 50.0)},
             "router-site-side.json5": {(("egress",), 100.0)}}


@pytest.mark.parametrize("name", ZENOH_FILES)
def test_zenoh_reads_the_shipped_config_as_it_is(name):
    cfg = zenoh.Config.from_file(str(DEPLOY / name))
    expected_mode = "router" if name.startswith("router") else "client"
    assert cfg.get_json("mode") == f'"{expected_mode}"'


@pytest.mark.parametrize("name", HAND_CAPS)
def test_router_configs_cap_the_hand_stream_and_nothing_else(name):
    caps = downsampling_caps(DEPLOY / name)
    robots = ["robotA", "robotB"] if name == "router-per-robot.json5" else ["arm0", "robotA"]
    for robot in robots:
        hand = keys.hand(robot)
        mine = [c for c in caps if zenoh.KeyExpr(c.key_expr).intersects(zenoh.KeyExpr(hand))]
        assert {(c.flows, c.freq) for c in mine} == HAND_CAPS[name], f"{name}: {robot}'s hand stream: {mine}"
        others = [keys.estop(robot), keys.state(robot), keys.scene(robot), keys.model(robot),
                  *(keys.alive(robot, role) for role in keys.ROLES), *(keys.camera(robot, cam) for cam in keys.CAMERAS)]
        for key in others:
            assert tightest_cap_hz(caps, key) is None, f"{name} caps {key}"
    # each robot its own rule: a rule is one cap per session, shared by every key it matches
    per_rule = [c.key_expr for c in caps]
    assert len(per_rule) == len(HAND_CAPS[name]) * (2 if name == "router-per-robot.json5" else 1), per_rule
    for item in json5.loads((DEPLOY / name).read_text())["downsampling"]:
        assert item["messages"] == ["put"]


def access_control(name: str) -> dict:
    return json5.loads((DEPLOY / name).read_text())["access_control"]


@pytest.mark.parametrize("name", SECURE_ROUTERS)
def test_access_control_policies_name_existing_rules_and_subjects(name):
    acl = access_control(name)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rules = {r["id"] for r in acl["rules"]}
    subjects = {s["id"]: s.get("usernames", []) for s in acl["subjects"]}
    users = {line.split(":", 1)[0] for line in (DEPLOY / SECURE_ROUTERS[name]).read_text().splitlines()}
    assert set().union(*subjects.values()) == users
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= rules and set(policy["subjects"]) <= set(subjects)
    used = set().union(*(set(p["rules"]) for p in acl["policies"]))
    assert used == rules, f"rules no policy uses: {rules - used}"


@pytest.mark.parametrize("name", ["router-station-side.json5", "router-site-side.json5"])
def test_linked_routers_give_station_and_site_the_rights_of_router_secure(name):
    # The rules both files share with router-secure.json5 are the same rules, and the station's
    # (station side) or the site's (site side) policy is the same list.
    secure, linked = access_control("router-secure.json5"), access_control(name)
    secure_rules = {r["id"]: r for r in secure["rules"]}
    shared = [r for r in linked["rules"] if r["id"] in secure_rules]
    assert len(shared) >= 7 and all(r == secure_rules[r["id"]] for r in shared)
    user = "station" if "station-side" in name else "site"
    [mine] = [p["rules"] for p in linked["policies"] if p["subjects"] == [user]]
    [theirs] = [p["rules"] for p in secure["policies"] if p["subjects"] == [user]]
    assert mine == theirs


def test_per_robot_rules_are_router_secure_s_with_the_robot_id_in_place_of_the_wildcard():
    secure, per_robot = access_control("router-secure.json5"), access_control("router-per-robot.json5")
    for robot in ("robotA", "robotB"):
        expected = [{**r, "id": f"{robot}: {r['id']}", "key_exprs": [k.replace("hmi/*/", f"hmi/{robot}/")
                                                                     for k in r["key_exprs"]]}
                    for r in secure["rules"]]
        assert [r for r in per_robot["rules"] if r["id"].startswith(f"{robot}: ")] == expected
        for role in ("station", "site"):
            [mine] = [p["rules"] for p in per_robot["policies"] if p["subjects"] == [f"{role}-{robot}"]]
            [theirs] = [p["rules"] for p in secure["policies"] if p["subjects"] == [role]]
            assert mine == [f"{robot}: {rule}" for rule in theirs]


def test_site_side_router_links_to_the_station_side_router_and_knows_it_by_its_certificate():
    cfg = json5.loads((DEPLOY / "router-site-side.json5").read_text())
    [endpoint] = cfg["connect"]["endpoints"]
    assert endpoint.startswith("tls/") and cfg["connect"]["exit_on_failure"] is False
    assert cfg["transport"]["auth"]["usrpwd"]["user"] == "site-router"
    assert "site-router" in {line.split(":")[0] for line in (DEPLOY / "users-station-side.example.txt").read_text().splitlines()}
    [link] = [s for s in cfg["access_control"]["subjects"] if "cert_common_names" in s]
    assert link["cert_common_names"] == ["station-router"]
    station_side = json5.loads((DEPLOY / "router-station-side.json5").read_text())
    assert station_side["transport"]["link"]["tls"]["listen_certificate"].endswith("/station-router.pem")


def test_client_configs_log_in_as_their_own_user_over_tls():
    for side in ("station", "site"):
        cfg = json5.loads((DEPLOY / f"{side}-zenoh.json5").read_text())
        assert cfg["transport"]["auth"]["usrpwd"]["user"] == side
        [endpoint] = cfg["connect"]["endpoints"]
        assert endpoint.startswith("tls/")
        assert cfg["connect"]["timeout_ms"] == -1 and cfg["connect"]["exit_on_failure"] is False


def make_certs(out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", str(DEPLOY / "make-certs.sh"), "-o", str(out), *args],
                          capture_output=True, text=True, timeout=60)


def openssl(*args: str) -> str:
    return subprocess.run(["openssl", *args], capture_output=True, text=True, check=True).stdout


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_make_certs_issues_a_router_certificate_for_the_given_names(tmp_path):
    out = tmp_path / "certs"
    made = make_certs(out, "router.example.org", "10.20.30.1", "fd00::1")
    assert made.returncode == 0, made.stderr
    assert {p.name for p in out.iterdir()} == {"ca.pem", "ca.key", "router.pem", "router.key"}
    assert (out / "router.key").stat().st_mode & 0o077 == 0
    text = openssl("x509", "-in", str(out / "router.pem"), "-noout", "-text")
    assert "DNS:router.example.org, IP Address:10.20.30.1, IP Address:FD00:0:0:0:0:0:0:1" in text
    assert "CA:FALSE" in text and "TLS Web Server Authentication" in text
    assert "OK" in openssl("verify", "-CAfile", str(out / "ca.pem"), str(out / "router.pem"))
    ca = (out / "ca.pem").read_bytes()
    assert make_certs(out, "other.example.org").returncode == 2  # keeps the certificate...
    again = make_certs(out, "-f", "other.example.org")           # ...unless told to replace it
    assert again.returncode == 0 and (out / "ca.pem").read_bytes() == ca, "the CA must be reused"
    assert "DNS:other.example.org" in openssl("x509", "-in", str(out / "router.pem"), "-noout", "-ext",
                                              "subjectAltName")


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")
def test_make_certs_names_each_linked_router_under_one_ca(tmp_path):
    out = tmp_path / "certs"
    assert make_certs(out, "-n", "station-router", "10.20.30.1").returncode == 0
    assert make_certs(out, "-n", "site-router", "10.20.40.1").returncode == 0
    assert {p.name for p in out.iterdir()} == {"ca.pem", "ca.key", "station-router.pem", "station-router.key",
                                                "site-router.pem", "site-router.key"}
    for name in ("station-router", "site-router"):
        assert f"CN = {name}" in openssl("x509", "-in", str(out / f"{name}.pem"), "-noout", "-subject")
        assert "OK" in openssl("verify", "-CAfile", str(out / "ca.pem"), str(out / f"{name}.pem"))


@pytest.mark.parametrize("args", [[], ["bad name"], ["300.1.1.1"], ["-d", "soon", "host"], ["-x", "host"],
                                  ["-n", "bad name", "host"]])
def test_make_certs_refuses_bad_arguments_and_writes_nothing(tmp_path, args):
    made = make_certs(tmp_path / "certs", *args)
    assert made.returncode == 2
    assert made.stderr.strip().splitlines()[-1].startswith("make-certs: ")
    assert not (tmp_path / "certs").exists()


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="needs systemd-analyze")
@pytest.mark.parametrize("unit", UNITS, ids=[u.name for u in UNITS])
def test_systemd_unit_verifies(unit, tmp_path):
    # The units name the installed venv; point them at this one so that verify finds the scripts.
    name = unit.name.replace("@.", "@arm0.")
    (tmp_path / name).write_text(unit.read_text().replace("/opt/hmi-teleop/venv/bin", str(Path(sys.executable).parent)))
    checked = subprocess.run(["systemd-analyze", "verify", "--man=no", str(tmp_path / name)],
                             capture_output=True, text=True, timeout=60)
    problems = [line for line in checked.stderr.splitlines() if str(tmp_path) in line]
    assert checked.returncode == 0 and not problems, checked.stderr
