"""Recovery on request, in process, on the sim driver: a FAULT whose cause is gone is cleared by
a recovery request and the site starts again from the measured joints (HOLD, then TRACK after
fresh samples), every later command within the limits the sim driver checks (position,
velocity, acceleration, jerk); a fault whose cause remains (the drill's broken drive) is refused,
with the reason in the telemetry and counted; the link admits requests on their own key."""

from __future__ import annotations

import numpy as np

from robot_site.config import SiteConfig
from robot_site.intake.link import MAX_PENDING_RECOVERIES, HandLink
from shared.messages import EStop, Mode, Rejection
from tests.support.site import T0, Rig

P0 = np.array([0.0, 0.0, 0.8])


def _request(t: float, source: str = "safety-officer", seq: int = 1) -> EStop:
    return EStop(seq=seq, t=t, engage=False, source=source, reason="cause cleared")


def _moving(rig: Rig) -> None:
    """TRACK with the arm moving along the hand's line."""
    rig.run(1.0, lambda t: P0 + np.array([0.1 * t, 0.05 * t, 0.0]))
    assert rig.controller.mode == Mode.TRACK
    assert np.abs(rig.controller.out.dq).max() > 0.01  # moving when the fault comes


def test_a_refused_command_fault_is_recovered_from_the_measured_joints_with_no_step_beyond_the_limits():
    rig = Rig(camera=False)
    _moving(rig)
    d = rig.driver
    d.command(d.q + 0.5, np.zeros(rig.model.n), False)  # a jump: the drive refuses it
    assert d.violations == 1
    assert rig.step().mode == Mode.FAULT
    commands = d.commands
    rig.run(0.2, lambda t: P0)
    assert d.commands == commands  # nothing commanded in FAULT
    measured = d.q.copy()
    out = rig.step(recover=_request(rig.now))
    assert out.mode == Mode.HOLD and "recovered from FAULT by safety-officer" in out.reason
    assert np.allclose(out.q, measured, atol=1e-9) and np.abs(out.dq).max() < 1e-9  # from there, at rest
    rig.run(3.0, lambda t: P0 + np.array([0.0, 0.1 * t, 0.0]))
    assert rig.controller.mode == Mode.TRACK, rig.controller.reason
    assert d.violations == 1 and d.fault() is None  # every command since within the limits
    assert rig.controller.recoveries == 1 and rig.controller.refused_recoveries == 0


def test_a_fault_whose_cause_remains_is_refused_with_its_reason_in_the_telemetry():
    config = SiteConfig()
    config.driver.world.drive_fault_after_s = 0.5
    rig = Rig(camera=False, config=config)
    rig.run(1.0, lambda t: P0)
    assert rig.controller.mode == Mode.FAULT
    commands = rig.driver.commands
    out = rig.step(recover=_request(rig.now))
    assert out.mode == Mode.FAULT and not out.commanded
    state = rig.controller.state_message(0, rig.now)
    assert state.mode == Mode.FAULT
    assert "simulated drive fault (drill)" in state.reason
    assert "recovery by safety-officer refused: the simulated drive's fault (drill) remains" in state.reason
    rig.run(0.2, lambda t: P0)
    assert rig.driver.commands == commands and rig.controller.refused_recoveries == 1


def test_a_request_outside_fault_changes_nothing_and_an_estop_engaged_in_fault_holds_after_recovery():
    rig = Rig(camera=False)
    rig.run(0.5, lambda t: P0)
    assert rig.step(rig.sample(P0), recover=_request(rig.now)).mode == Mode.TRACK
    assert rig.controller.recoveries == 0
    rig.driver.command(rig.driver.q + 0.5, np.zeros(rig.model.n), False)
    assert rig.step().mode == Mode.FAULT
    rig.step(estop=EStop(seq=1, t=rig.now, engage=True, source="panel"))
    out = rig.step(recover=_request(rig.now))
    assert out.mode == Mode.ESTOP and "e-stop by panel" in out.reason  # the e-stop is still engaged
    rig.run(0.3, lambda t: P0)
    assert rig.controller.mode == Mode.ESTOP
    assert rig.step(estop=EStop(seq=2, t=rig.now, engage=False, source="panel")).mode == Mode.HOLD


def test_the_link_admits_recovery_requests_as_e_stops_of_their_source():
    now = [T0]
    link = HandLink(None, clock=lambda: now[0])
    assert link.receive_recovery(b"\x93not an e-stop") is False  # dropped and counted
    assert link.rejected_by_reason[Rejection.INVALID] == 1
    assert link.receive_recovery(_request(T0 - 10.0).encode()) is False  # stale: refused
    assert link.take_recovery() is None
    assert link.receive_recovery(_request(T0, seq=5).encode())
    assert link.receive_recovery(_request(T0 + 1e-3, seq=5).encode()) is False  # replayed
    request = link.take_recovery()
    assert request is not None and request.seq == 5 and link.take_recovery() is None
    engage = EStop(seq=6, t=T0 + 2e-3, engage=True, source="safety-officer")
    assert link.receive_recovery(engage.encode())  # an engage on the recovery key is an engage
    assert link.take_estop() == engage and link.take_recovery() is None
    for seq in range(7, 8 + MAX_PENDING_RECOVERIES):
        assert link.receive_recovery(_request(T0 + seq * 1e-3, seq=seq).encode())
    assert link.counters()["dropped_recoveries"] == 1


def test_recovery_is_refused_while_the_measured_joints_are_outside_the_limits():
    rig = Rig(camera=False)
    rig.run(0.3, lambda t: P0)
    d, inside = rig.driver, rig.driver.q.copy()
    d.command(d.q + 0.5, np.zeros(rig.model.n), False)
    assert rig.step().mode == Mode.FAULT
    d.q = inside.copy()
    d.q[0] = rig.model.q_max[0] + 0.01  # the arm pushed past its limit while faulted
    out = rig.step(recover=_request(rig.now))
    assert out.mode == Mode.FAULT and "outside the joint limits" in out.reason
    d.q = inside  # moved back inside
    assert rig.step(recover=_request(rig.now, seq=2)).mode == Mode.HOLD
    rig.run(2.0, lambda t: P0 + np.array([0.0, 0.1 * t, 0.0]))
    assert rig.controller.mode == Mode.TRACK and d.violations == 1  # every command since within the limits
    assert rig.controller.refused_recoveries == 1 and rig.controller.recoveries == 1


def test_the_site_restarts_where_the_driver_holds_the_arm_not_where_it_was_last_measured():
    """MuJoCo's servoed FR3 lags its set-point while it moves: after a recovery from the site's own
    fault the trajectory restarts at the driver's held set-point (where its limit guard stands),
    not at the lagging measured joints, and every command since passes the guard."""
    config = SiteConfig()
    config.driver.world.kind = "mujoco"
    rig = Rig(robot="fr3", camera=False, config=config)
    _moving(rig)
    rig.controller.fault("a cycle raised (drill)")
    assert rig.step().mode == Mode.FAULT
    d = rig.driver
    held, measured = d.held_joints(), d.read_joints()[0]
    assert np.abs(held - measured).max() > 1e-4  # the arm behind its set-point
    out = rig.step(recover=_request(rig.now))
    assert out.mode == Mode.HOLD and out.commanded
    assert np.abs(out.q - held).max() < 1e-9 and np.abs(out.dq).max() < 1e-9  # from there, at rest
    rig.run(1.0, lambda t: P0 + np.array([0.0, 0.1 * t, 0.0]))
    assert rig.controller.mode == Mode.TRACK and d.violations == 0 and d.fault() is None
