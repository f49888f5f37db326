"""The FR3 driver's link to its bridge process cannot hang the control loop
(``robot_site/drivers/franka_bridge.py``: the bounded seqlock, the message kinds, the memory
ordering it relies on).

In-process: the shared block's bounded read. Against franky-sim (a separate process), with the
real bridge: a bridge stopped in the middle of a write (SIGSTOP with its sequence count odd) is a
FAULT within ``state_timeout_s`` while the loop keeps stepping; a bridge killed (SIGKILL) is a
FAULT at once, from its pipe closing, not from the age of its state. Recovery on request: a
killed bridge is replaced (libfranka's automatic error recovery) and the site tracks again from
the measured joints, no command step beyond the limits; a bridge still stopped is refused (the
cause remains), then recovered once its state is fresh; a killed Franka Hand process is started
again by the same request, and the hand follows the glove again.
"""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import time

import numpy as np
import pytest

from robot_site.drivers.franka_bridge import MAX_READ_TRIES, STATE_LEN, Kind, SharedState, Slot, machine_problem
from shared.messages import EStop, Mode


def test_a_read_under_a_write_that_never_ends_gives_up_at_once(tmp_path):
    shared = SharedState(str(tmp_path / "shm"), create=True)
    shared.write(Slot.STATE_SEQ, {Slot.Q: np.arange(7.0)})
    assert shared.read(Slot.STATE_SEQ, Slot.Q, 7).tolist() == list(range(7))
    shared.values[Slot.STATE_SEQ] += 1.0  # a writer stopped half way
    start = time.perf_counter()
    assert shared.read(Slot.STATE_SEQ, Slot.Q, STATE_LEN) is None
    assert time.perf_counter() - start < 0.01  # MAX_READ_TRIES copies of 23 doubles, not a spin
    assert MAX_READ_TRIES <= 1000


def test_the_link_names_its_message_kinds_and_its_memory_model():
    assert json.loads(json.dumps([Kind.READY, 1.0])) == ["ready", 1.0]  # the JSON lines carry the values
    assert machine_problem("x86_64") is None
    assert "this machine is aarch64" in machine_problem("aarch64")  # refused: its loads and stores reorder


needs_sim = pytest.mark.skipif(importlib.util.find_spec("franky_sim") is None
                               or importlib.util.find_spec("pylibfranka") is None,
                               reason="franky-sim and pylibfranka (the test and franka extras) are needed")


@pytest.fixture
def site(tmp_path):
    from experiment.franka_sim import FrankySim
    from tests.support.franka import RealTimeSite

    with FrankySim(log_file=tmp_path / "sim.log") as sim:
        rig = RealTimeSite(sim)
        try:
            yield rig
        finally:
            if rig.driver._arm.alive():
                os.kill(rig.driver._arm.process.pid, signal.SIGCONT)  # a stopped bridge cannot end
            rig.close()


@pytest.fixture
def loaded_site(tmp_path):
    """As ``site``, with the state timeout of the process tests (0.3 s), so that franky-sim paused
    by a loaded host is not a FAULT of its own while the recovery is judged."""
    from experiment.franka_sim import FrankySim
    from tests.support.franka import RealTimeSite

    with FrankySim(log_file=tmp_path / "sim.log") as sim:
        rig = RealTimeSite(sim, state_timeout_s=0.3)
        try:
            yield rig
        finally:
            rig.close()


def _track(site) -> None:
    from tests.support.franka import circle

    site.run(1.5, circle(0.03, 4.0))
    assert site.log[-1][1] == Mode.TRACK


@pytest.mark.slow
@needs_sim
def test_a_bridge_stopped_in_the_middle_of_a_write_faults_within_the_state_timeout_and_the_loop_goes_on(site):
    from tests.support.franka import circle

    _track(site)
    timeout_s = site.driver.config.state_timeout_s
    bridge = site.driver._arm.process.pid
    os.kill(bridge, signal.SIGSTOP)
    time.sleep(0.01)  # its last write is over
    site.driver._shared.values[Slot.STATE_SEQ] += 1.0  # ... and it stopped inside the next one
    stopped = time.perf_counter()
    before = len(site.log)
    site.run(0.5, circle(0.03, 4.0))
    after = site.log[before:]
    late = [mode for t, mode, *_ in after if t > stopped + timeout_s]
    assert late and set(late) == {Mode.FAULT}, late[:5]  # FAULT by the state timeout, whatever the loop's lag
    assert site.driver.torn_reads > 0 and "no state from the FR3" in site.controller.reason
    steps = np.diff([t for t, *_ in after])
    # no hang: every cycle stepped, none took as long as the state timeout (a read gives up in µs)
    assert len(after) >= 0.5 * 500 * 0.8 and steps.max() < timeout_s, (len(after), steps.max())
    assert site.controller.state_message(0, time.time()).mode == Mode.FAULT  # what the telemetry says


@pytest.mark.slow
@needs_sim
def test_a_killed_bridge_faults_at_once_from_its_pipe(site):
    from tests.support.franka import circle

    _track(site)
    site.driver._arm.process.kill()
    killed = time.perf_counter()
    site.run(1.0, circle(0.03, 4.0), until=lambda out: out.mode == Mode.FAULT)
    assert site.log[-1][1] == Mode.FAULT
    latency_s = site.log[-1][0] - killed
    print(json.dumps({"fault_after_bridge_sigkill_ms": round(1e3 * latency_s, 2)}))
    # from the pipe, not from the state's age ("no state from the FR3"), which would take state_timeout_s
    assert "libfranka's process ended" in site.controller.reason
    assert latency_s < site.driver.config.state_timeout_s, latency_s


def _recovery_request() -> EStop:
    return EStop(seq=1, t=time.time(), engage=False, source="safety-officer", reason="bridge restarted")


@pytest.mark.slow
@needs_sim
def test_a_killed_bridge_is_recovered_on_request_from_the_measured_joints_with_no_step_beyond_the_limits(loaded_site):
    from tests.support.franka import circle

    site = loaded_site
    _track(site)
    old_bridge = site.driver._arm.process
    old_bridge.kill()
    site.run(1.0, circle(0.03, 4.0), until=lambda out: out.mode == Mode.FAULT)
    assert site.log[-1][1] == Mode.FAULT
    faulted = len(site.log)
    requested = time.perf_counter()
    site.run(0.01, circle(0.03, 4.0), recover=_recovery_request())
    assert "recovery by safety-officer under way" in site.controller.state_message(0, time.time()).reason
    site.run(10.0, circle(0.03, 4.0), until=lambda out: out.mode != Mode.FAULT)
    assert site.log[-1][1] == Mode.HOLD, site.controller.reason
    assert site.driver._arm.process is not old_bridge and site.driver._arm.alive()  # a new libfranka process
    held = len(site.log)
    cycles = np.diff([t for t, *_ in site.log[faulted:held]])
    site.run(3.0, circle(0.03, 4.0), until=lambda out: out.mode == Mode.TRACK)
    site.run(1.5, circle(0.03, 4.0))
    print(json.dumps({"recovery_request_to_hold_ms": round(1e3 * (site.log[held - 1][0] - requested), 1),
                      "longest_cycle_while_recovering_ms": round(1e3 * cycles.max(), 2)}))
    after = site.log[held - 1:]
    assert {mode for _, mode, *_ in after[-100:]} == {Mode.TRACK}, site.controller.reason
    _, _, commanded, first, measured, *_ = after[0]
    assert commanded and np.abs(first - measured).max() < 1e-3  # restarted where the arm was: no jump
    steps = np.abs(np.diff([q for _, _, c, q, *_ in after if c], axis=0)).max(axis=0)
    assert np.all(steps <= site.model.dq_max / 500.0 * (1 + 1e-6)), steps  # never a step beyond the limits
    assert site.driver.violations == 0 and site.controller.recoveries == 1
    assert cycles.max() < 0.08  # the restart never waited in the loop (as long as the default state timeout)


@pytest.mark.slow
@needs_sim
def test_a_bridge_still_stopped_is_refused_recovery_and_recovered_once_its_state_is_fresh(site):
    from tests.support.franka import circle

    _track(site)
    bridge = site.driver._arm.process.pid
    os.kill(bridge, signal.SIGSTOP)
    site.run(1.0, circle(0.03, 4.0), until=lambda out: out.mode == Mode.FAULT)
    site.run(0.05, recover=_recovery_request())
    assert site.log[-1][1] == Mode.FAULT
    assert "recovery by safety-officer refused: no state from the FR3" in site.controller.reason
    assert "the cause remains" in site.controller.state_message(0, time.time()).reason  # in the telemetry
    os.kill(bridge, signal.SIGCONT)
    site.run(0.2)  # its state fresh again (or, if libfranka lost the arm meanwhile, the bridge ended)
    site.run(10.0, recover=EStop(seq=2, t=time.time(), engage=False, source="safety-officer"),
             until=lambda out: out.mode != Mode.FAULT)
    assert site.log[-1][1] == Mode.HOLD, site.controller.reason
    site.run(3.0, circle(0.03, 4.0), until=lambda out: out.mode == Mode.TRACK)
    site.run(1.0, circle(0.03, 4.0))
    assert site.log[-1][1] == Mode.TRACK and site.driver.violations == 0
    assert site.controller.refused_recoveries == 1 and site.controller.recoveries == 1


@pytest.mark.slow
@needs_sim
def test_a_recovery_starts_a_killed_hand_process_again_and_the_hand_then_follows_the_glove(loaded_site):
    """The arm's and the Franka Hand's libfranka processes killed: the recovery request starts
    both again (the arm's recovery does not wait for the hand), and the hand then closes on the
    glove's grip as before the kill."""
    from tests.support.franka import circle

    site = loaded_site
    driver = site.driver
    _track(site)
    old_hand = driver._hand.process
    open_width_m = driver.gripper_width_m
    old_hand.kill()
    old_hand.wait(timeout=5.0)  # ended, not only signalled: a SIGKILLed process takes a moment to exit
    driver._arm.process.kill()
    site.run(1.0, circle(0.03, 4.0), until=lambda out: out.mode == Mode.FAULT)
    assert site.log[-1][1] == Mode.FAULT
    site.run(0.01, circle(0.03, 4.0), recover=_recovery_request())
    site.run(10.0, circle(0.03, 4.0), until=lambda out: out.mode != Mode.FAULT)
    assert site.log[-1][1] == Mode.HOLD, site.controller.reason
    assert driver.hand_restarts == 1 and driver._hand.process is not old_hand and driver._hand.alive()
    site.run(3.0, circle(0.03, 4.0), until=lambda out: out.mode == Mode.TRACK)
    site.run(4.0, circle(0.03, 4.0), grip=lambda t: True,
             until=lambda out: driver.gripper_width_m is not None and driver.gripper_width_m < 0.5 * open_width_m)
    assert driver.gripper_closed and driver.gripper_width_m < 0.5 * open_width_m, (driver.gripper_width_m, open_width_m)
