"""The e-stop through the router to the simulated FR3: ``hmi-estop`` (a process of its own) stops
the arm that a station's hand stream is moving, and it stays stopped while the stream goes on.

All real processes: franky-sim, ``hmi-router``, ``hmi-site --driver franka``, ``hmi-station`` with
the synthetic wave, ``hmi-estop``. A module of its own so that only one simulator runs. Prints the
time from the e-stop's send to the arm's measured joints at rest.
"""

from __future__ import annotations

import importlib.util
import json
import time

import numpy as np
import pytest

from experiment.franka_sim import FrankySim
from experiment.processes import Process
from shared import keys, messages, session
from shared.messages import Mode
from tests.support.processes import estop

if importlib.util.find_spec("pylibfranka") is None or importlib.util.find_spec("franky_sim") is None:
    pytest.skip("pylibfranka and franky-sim (the franka and test extras) are needed", allow_module_level=True)

pytestmark = pytest.mark.slow

ROBOT = "fr3stop"
SIM_TOML = '[driver.franka]\nrealtime = "ignore"\nstate_timeout_s = 0.3\nhand = false\n'
#: how close to its final pose every joint stays once the arm is at rest (rad)
REST_RAD = 0.005
#: measured joint speed of an arm that the hand moves (rad/s)
MOVING_RAD_S = 0.05


def _speed(state: messages.RobotState) -> float:
    return float(np.abs(state.dq_rad_s).max())


def test_hmi_estop_through_the_router_stops_the_fr3_under_a_hand_stream(router_endpoint, tmp_path):
    toml = tmp_path / "site.toml"
    toml.write_text(SIM_TOML)
    states: list[tuple[float, messages.RobotState]] = []
    with FrankySim(log_file=tmp_path / "sim.log") as sim:
        site = Process("hmi-site", ["--connect", router_endpoint, "--robot", ROBOT, "--driver", f"franka:{sim.host}",
                                    "--model", "fr3", "--config", str(toml), "--duration", "120",
                                    "--no-camera-stream"], log_file=tmp_path / "site.log")
        station = Process("hmi-station", ["--connect", router_endpoint, "--robot", ROBOT, "--source",
                                          "synthetic:wave", "--duration", "60", "--no-view"],
                          log_file=tmp_path / "station.log")
        zs = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
        sub = zs.declare_subscriber(keys.state(ROBOT), lambda s: states.append(
            (time.time(), messages.decode(s.payload.to_bytes(), messages.RobotState))))
        try:
            site.start()
            station.start()
            deadline = time.monotonic() + 60.0
            while not any(st.mode == Mode.TRACK and _speed(st) > MOVING_RAD_S for _, st in states[-5:]):
                assert time.monotonic() < deadline and site.alive(), (tmp_path / "site.log").read_text()[-3000:]
                time.sleep(0.05)
            rc, sent, err = estop("--robot", ROBOT, "--connect", router_endpoint, "--source", "panel",
                                  "--reason", "drill")
            assert rc == 0 and sent["matched"], err
            sent_t = sent["seq"] / 1e6  # hmi-estop's seq is its clock at the put, in µs
            time.sleep(2.5)  # the station keeps streaming
        finally:
            station.stop()
            site.stop()
            sub.undeclare()
            zs.close()
    after = [st for _, st in states if st.t >= sent_t]
    assert after and after[0].mode in (Mode.TRACK, Mode.ESTOP)
    first_estop = next(i for i, st in enumerate(after) if st.mode == Mode.ESTOP)
    assert after[-1].t - after[first_estop].t > 2.0
    # at rest: from then on every joint stays within REST_RAD of where the arm ends
    # (franky-sim's wrist chatters about its set-point at ~0.08 rad/s, 3 mrad peak to peak)
    final = np.asarray(after[-1].q_rad)
    off = [float(np.abs(np.asarray(st.q_rad) - final).max()) for st in after]
    at_rest = next(i for i in range(len(after)) if max(off[i:]) < REST_RAD)
    rest_s = after[at_rest].t - sent_t
    print(json.dumps({"estop_send_to_estop_ms": round(1e3 * (after[first_estop].t - sent_t), 1),
                      "estop_send_to_fr3_at_rest_ms": round(1e3 * rest_s, 1),
                      "speed_at_send_rad_s": round(_speed(after[0]), 3)}))
    assert rest_s < 2.0, rest_s  # stopped (a jerk-limited stop from the wave's speed), not drifting: the time is printed
    assert {st.mode for st in after[first_estop:]} == {Mode.ESTOP}  # the hand stream does not move it again
    assert after[-1].violations == 0
