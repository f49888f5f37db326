"""``hmi-site --driver franka:HOST`` as a real process: its arguments, and a real station process
driving the simulated FR3 (franky-sim, a separate process) through a real router."""

from __future__ import annotations

import importlib.util
import json
import re
import time

import numpy as np
import pytest

from experiment.franka_sim import FrankySim, free_loopback_host
from experiment.processes import Process
from robot_site.cli import main as site_main
from shared import keys, messages, session
from shared.messages import Mode

# the franka extra, used by the driver's own processes: not imported here (pylibfranka and franky,
# which tests/hardware/test_franka.py imports, cannot share one process: both register libfranka's types)
if importlib.util.find_spec("pylibfranka") is None:
    pytest.skip("pylibfranka (the franka extra) is not installed", allow_module_level=True)

ROBOT = "fr3sim"
#: the driver's settings for franky-sim on this shared host: no realtime kernel, and the
#: simulator pauses up to ~0.15 s under load (its state stops as an arm's that does not answer)
SIM_TOML = """[driver.franka]
realtime = "ignore"
state_timeout_s = 0.3
"""


@pytest.mark.parametrize("argv, message", [
    (["--driver", "franka"], "needs the arm's FCI address"),
    (["--driver", "franka:"], "needs the arm's FCI address"),
    (["--driver", "franka:bad host"], "neither an IP address nor a hostname"),
    (["--driver", "franka:1.2.3"], "neither an IP address nor a hostname"),
    (["--driver", "sim:172.16.0.2"], "the simulated arm has no address"),
])
def test_bad_driver_settings_exit_2_before_anything_opens(argv, message, caplog):
    start = time.monotonic()
    assert site_main(argv + ["--model", "fr3"]) == 2
    assert message in caplog.text
    assert time.monotonic() - start < 2.0  # refused at once: no connection was tried


def test_an_unknown_driver_kind_exits_2(capsys):
    with pytest.raises(SystemExit) as exc:
        site_main(["--driver", "ur5:172.16.0.2"])
    assert exc.value.code == 2
    assert "unknown driver 'ur5'" in capsys.readouterr().err


def test_an_unreachable_arm_exits_1_within_5_s_with_a_clear_message(tmp_path, caplog):
    toml = tmp_path / "site.toml"
    toml.write_text(SIM_TOML)
    host = free_loopback_host()
    start = time.monotonic()
    assert site_main(["--driver", f"franka:{host}", "--model", "fr3", "--config", str(toml)]) == 1
    assert time.monotonic() - start < 5.0
    assert f"the FR3 at {host}" in caplog.text and "Connection to FCI refused" in caplog.text


def test_the_franka_driver_refuses_a_model_that_is_not_the_fr3(tmp_path, caplog):
    toml = tmp_path / "site.toml"
    toml.write_text(SIM_TOML)
    assert site_main(["--driver", "franka:127.0.0.2", "--model", "grb3016", "--config", str(toml)]) == 2
    assert "give --model fr3" in caplog.text


#: how long the station drives the arm at least, from the site's first TRACK (s): the wave's
#: first pinch closes the hand within 4 s; the TRACK share is judged on every state from 5 s
#: after the site's first, the station's start-up included
TRACKED_S = 12.0


def _hand_widths(log_text: str) -> list[tuple[str, float]]:
    """The hand's (grasp | move, width m) answers the site logged, as libfranka read them back."""
    return [(kind, float(w)) for kind, w in re.findall(r"Franka Hand: (grasp|move) \S+.*?, width ([0-9.]+) m", log_text)]


def _closed_then_opened(widths: list[tuple[str, float]]) -> bool:
    """A grasp closed on nothing (< 1 cm) and, after it, a move that opened the hand (> 7 cm)."""
    closed = [i for i, (kind, w) in enumerate(widths) if kind == "grasp" and w < 0.01]
    return bool(closed) and any(kind == "move" and w > 0.07 for kind, w in widths[closed[0]:])


@pytest.mark.slow
def test_a_station_drives_the_simulated_fr3_through_a_router_and_its_hand_closes_and_opens(router_endpoint,
                                                                                            tmp_path):
    toml = tmp_path / "site.toml"
    toml.write_text(SIM_TOML)
    with FrankySim(log_file=tmp_path / "sim.log") as sim:
        site = Process("hmi-site", ["--connect", router_endpoint, "--robot", ROBOT, "--driver", f"franka:{sim.host}",
                                    "--model", "fr3", "--config", str(toml), "--duration", "120",
                                    "--jsonl", str(tmp_path / "telemetry.jsonl")], log_file=tmp_path / "site.log")
        station = Process("hmi-station", ["--connect", router_endpoint, "--robot", ROBOT, "--source",
                                          "synthetic:wave", "--duration", "25"], log_file=tmp_path / "station.log")
        zs = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
        states: list[messages.RobotState] = []
        sub = zs.declare_subscriber(keys.state(ROBOT), lambda s: states.append(
            messages.decode(s.payload.to_bytes(), messages.RobotState)))
        try:
            site.start()
            deadline = time.monotonic() + 30.0
            while not states and time.monotonic() < deadline:
                time.sleep(0.1)
            assert states, (tmp_path / "site.log").read_text()
            first = states[-1]
            station.start()
            # until the site has tracked for TRACKED_S and the hand has closed on nothing and opened
            # again (the station's wave lasts 25 s: the upper bound)
            deadline = time.monotonic() + 40.0
            while time.monotonic() < deadline and station.alive():
                tracked = [s.t for s in list(states) if s.mode == Mode.TRACK]
                if tracked and tracked[-1] - tracked[0] >= TRACKED_S and \
                        _closed_then_opened(_hand_widths((tmp_path / "site.log").read_text())):
                    break
                time.sleep(0.2)
        finally:
            station.stop()
            rc = site.stop()
            sub.undeclare()
            zs.close()
        log_text = (tmp_path / "site.log").read_text()
        assert rc == 0, log_text
    modes = [s.mode for s in states]
    assert Mode.FAULT not in modes, log_text
    tracking = [s for s in states if s.mode == Mode.TRACK]
    assert len(tracking) > 0.5 * len([s for s in states if s.t > first.t + 5.0]), set(modes)
    tcp = np.array([s.ee_position_m for s in tracking])  # measured: FK of libfranka's joints
    assert np.ptp(tcp, axis=0).max() > 0.05
    assert states[-1].violations == 0
    assert {s.gripper_closed for s in tracking} == {True, False}
    # the hand's widths after each grasp and release, as the driver read them back through libfranka
    # (franky-sim's hand serves one client: the site's)
    widths = _hand_widths(log_text)
    assert _closed_then_opened(widths), widths
    lines = (tmp_path / "telemetry.jsonl").read_text().splitlines()
    assert json.loads(lines[-1])["counters"]["violations"] == 0
