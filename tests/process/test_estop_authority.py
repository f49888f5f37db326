"""E-stop authority (docs/protocol.md, "E-stop authority"): anyone may engage; a release is taken
only from the source that engaged, each engaged source releases its own, and an override release
on ``hmi/<robot>/estop/override`` clears them all -- a right the router's access control gives.

In-process: the intake's bookkeeping (:class:`robot_site.intake.link.EStopAuthority` through
:class:`~robot_site.intake.link.HandLink`) feeding the mode machine. Through a real router: the shipped
``deploy/router-secure.json5`` (its login and access control; the listener moved to a free
loopback port, no TLS), a real ``hmi-site`` logged in as ``site`` and ``hmi-estop`` processes as
two stations (user ``station``) and as the override identity (user ``safety``).
"""

from __future__ import annotations

import json

import pytest

from experiment.processes import Process
from robot_site.config import LinkConfig
from robot_site.intake.link import MAX_ESTOP_SOURCES, HandLink
from robot_site.intake.modes import ModeMachine
from shared.messages import EStop, Mode
from tests.support.processes import TIMEOUT_S, estop, wait_mode

NOW = 1_700_000_000.0


class Intake:
    """A link without Zenoh and the mode machine it feeds, one cycle per message."""

    def __init__(self):
        self.link = HandLink(None, "arm0", LinkConfig(), clock=lambda: NOW)
        self.modes = ModeMachine(LinkConfig())
        self.seq = 0

    def send(self, source: str, engage: bool, override: bool = False) -> bool:
        self.seq += 1
        msg = EStop(seq=self.seq, t=NOW + 1e-5 * self.seq, engage=engage, source=source)
        return self.link.receive_estop(msg.encode(), override=override)

    def mode(self) -> Mode:
        while (estop := self.link.take_estop()) is not None:
            self.modes.update(NOW, estop=estop)
        return self.modes.update(NOW)


def test_each_engaged_source_releases_its_own_and_no_other():
    rig = Intake()
    rig.send("station-1", engage=True)
    rig.send("station-2", engage=True)
    assert rig.mode() == Mode.ESTOP
    assert rig.send("station-3", engage=False)  # admitted (valid, fresh) but refused: it engaged nothing
    assert rig.send("station-2", engage=False)  # its own: station-1's still holds
    assert rig.mode() == Mode.ESTOP and rig.link.authority.engaged == {"station-1": None}
    assert rig.send("station-2", engage=False)  # no longer engaged: refused
    assert rig.mode() == Mode.ESTOP
    counters = rig.link.counters()
    assert counters["refused_releases"] == 2 and counters["estop_engaged_by"] == ["station-1"]
    rig.send("station-1", engage=False)
    assert rig.mode() == Mode.HOLD and rig.link.counters()["estop_engaged_by"] == []


def test_an_override_release_clears_every_source():
    rig = Intake()
    for source in ("station-1", "station-2", "button"):
        rig.send(source, engage=True)
    assert rig.mode() == Mode.ESTOP
    rig.send("safety-officer", engage=False, override=True)
    assert rig.mode() == Mode.HOLD
    assert rig.link.counters()["override_releases"] == 1 and rig.link.authority.engaged == {}


def test_more_engaged_sources_than_are_named_leave_only_the_override():
    rig = Intake()
    for k in range(MAX_ESTOP_SOURCES + 5):
        rig.send(f"s{k}", engage=True)
    for k in range(MAX_ESTOP_SOURCES + 5):  # every named one releases its own: the unnamed ones still hold
        rig.send(f"s{k}", engage=False)
    assert rig.mode() == Mode.ESTOP and len(rig.link.authority.engaged) == 0
    rig.send("safety", engage=False, override=True)
    assert rig.mode() == Mode.HOLD


def _modes(telemetry) -> list[tuple[str, str]]:
    return [(d["state"]["mode"], d["state"]["reason"]) for d in map(json.loads, telemetry.read_text().splitlines()[:-1])]


@pytest.mark.slow
def test_a_second_station_cannot_release_the_firsts_estop_and_the_override_identity_can(secure_router, tmp_path):
    clients = secure_router
    telemetry = tmp_path / "site.jsonl"
    with Process("hmi-site", ["--zenoh-config", str(clients["site"]), "--robot", "arm7", "--duration", "90",
                              "--no-camera-stream", "--jsonl", str(telemetry)], log_file=tmp_path / "site.log"):
        assert wait_mode(telemetry, "HOLD", TIMEOUT_S), (tmp_path / "site.log").read_text()[-3000:]

        def send(user: str, source: str, *flags: str):
            return estop("--robot", "arm7", "--zenoh-config", str(clients[user]), "--source", source, *flags)

        rc, _, err = send("station", "station-1", "--reason", "first")
        assert rc == 0, err
        assert wait_mode(telemetry, "ESTOP", 10)
        rc, _, err = send("station", "station-2", "--reason", "second")
        assert rc == 0, err
        rc, _, err = send("station", "station-2", "--release")  # its own: station-1's holds
        assert rc == 0, err
        rc, _, err = send("station", "station-3", "--release")  # engaged nothing: refused
        assert rc == 0, err
        # the station user has no right on the override key: the router drops the put (and hides the site)
        rc, sent, err = send("station", "station-2", "--override", "--timeout-s", "1")
        assert rc == 1 and sent["matched"] is False and sent["key"] == "hmi/arm7/estop/override", err
        wait_mode(telemetry, "never", 1.0)  # a second of telemetry after the last release
        after = _modes(telemetry)
        first_estop = next(i for i, (mode, _) in enumerate(after) if mode == "ESTOP")
        assert {mode for mode, _ in after[first_estop:]} == {"ESTOP"}, after[first_estop:]
        site_log = (tmp_path / "site.log").read_text()
        assert "e-stop released by station-2; still engaged by station-1" in site_log
        assert "e-stop release #1 by station-3 refused: engaged by station-1" in site_log
        assert "OVERRIDE" not in site_log

        rc, sent, err = send("safety", "safety-officer", "--override")
        assert rc == 0 and sent["matched"] is True, err
        for _ in range(100):  # up to 10 s
            if _modes(telemetry)[-1][0] == "HOLD":
                break
            wait_mode(telemetry, "never", 0.1)
        assert _modes(telemetry)[-1][0] == "HOLD", _modes(telemetry)[-3:]
        site_log = (tmp_path / "site.log").read_text()
        assert "e-stop OVERRIDE release by safety-officer clears station-1" in site_log
        assert "ESTOP -> HOLD: released by safety-officer" in site_log
