"""The FR3's own processes: libfranka (``pylibfranka``) connected to the arm and to its hand.

:class:`robot_site.drivers.franka.FrankaDriver` starts ``python -m robot_site.drivers.franka_bridge
arm HOST ...`` and ``... hand HOST`` and talks to them through a shared-memory block
(:class:`SharedState`, a file under ``/dev/shm``) and JSON lines on their stdin/stdout. Why
processes of their own: ``pylibfranka`` keeps Python's GIL while it waits for the arm
(``Robot.read_once`` waits up to libfranka's 1 s UDP timeout once the connection is lost; the
hand's ``grasp`` for the whole grasp), which would stop every thread of the site. Here only this
process waits; the site sees the heartbeat stop and faults.

The 1 kHz loop libfranka needs is libfranka's own: ``AsyncPositionControlHandler`` runs joint
position control in libfranka's C++ thread and moves the arm toward the newest target with its
trajectory generator, within ``maximum_joint_velocities``. The arm process only hands it the
site's newest set-point (the site's Ruckig output) every ``period_s`` and publishes the state.
"""

from __future__ import annotations

import argparse
import enum
import json
import mmap
import os
import sys
import time

import numpy as np

N_JOINTS = 7


class Slot(enum.IntEnum):
    """Offsets into the shared block (float64). Each half has a sequence counter, odd while its
    writer writes (a seqlock: a reader retries until it saw the same even count before and after)."""

    TARGET_SEQ = 0  # site -> arm
    TARGET = 1  # commanded joint positions (rad), 7
    STOP = 8  # 1.0: end control and the process
    STATE_SEQ = 9  # arm -> site
    Q = 10  # measured joint positions (rad), 7
    DQ = 17  # measured joint velocities (rad/s), 7
    Q_D = 24  # the position libfranka last commanded (rad), 7
    HEARTBEAT = 31  # time.monotonic() of the last state read (s)
    ROBOT_TIME = 32  # the arm's own clock (s)
    SIZE = 33


class SharedState:
    """The shared block of one arm, mapped from the file ``path`` (created by the site)."""

    def __init__(self, path: str, create: bool = False):
        size = 8 * int(Slot.SIZE)
        with open(path, "w+b" if create else "r+b") as f:
            if create:
                f.truncate(size)
            self._map = mmap.mmap(f.fileno(), size)
        self.values = np.frombuffer(self._map, dtype=np.float64)

    def write(self, seq: Slot, items: dict[Slot, object]) -> None:
        v = self.values
        v[seq] += 1.0
        for slot, value in items.items():
            v[slot:slot + np.size(value)] = value
        v[seq] += 1.0

    def read(self, seq: Slot, first: Slot, n: int) -> np.ndarray:
        v = self.values
        while True:
            before = v[seq]
            out = v[first:first + n].copy()
            if before == v[seq] and before % 2.0 == 0.0:
                return out


def _errors(state) -> list[str]:
    """Names of the errors libfranka reports in a state (current and from the last motion)."""
    names = []
    for errors in (state.current_errors, state.last_motion_errors):
        names += [n for n in dir(errors) if not n.startswith("_") and getattr(errors, n) is True]
    return sorted(set(names))


def _state_problem(franka, state) -> str | None:
    """Why the arm cannot be commanded in this state (None when it can)."""
    mode = state.robot_mode
    if mode == franka.RobotMode.UserStopped:
        return "the arm is user-stopped: release the external activation device (the stop button)"
    if mode == franka.RobotMode.Reflex or _errors(state):
        return f"the arm is in {mode.name} with errors {_errors(state) or 'none listed'}"
    if mode not in (franka.RobotMode.Idle, franka.RobotMode.Move):
        return f"the arm is in mode {mode.name}: unlock the brakes and enable FCI in Desk"
    return None


def _say(*message) -> None:
    print(json.dumps(message), flush=True)


def _publish(shared: SharedState, state) -> None:
    shared.write(Slot.STATE_SEQ, {Slot.Q: state.q, Slot.DQ: state.dq, Slot.Q_D: state.q_d,
                                  Slot.ROBOT_TIME: state.time.to_sec(), Slot.HEARTBEAT: time.monotonic()})


def serve_arm(args: argparse.Namespace) -> None:
    """Connect, check, start asynchronous position control, then pass targets until stopped.

    Says ``["ready", q]`` once control runs, ``["refused", text]`` when the arm cannot start
    (an error state), ``["error", text]`` for libfranka's exceptions, at start or later."""
    import pylibfranka as franka

    shared = SharedState(args.shm)
    try:
        mode = franka.RealtimeConfig.kEnforce if args.realtime == "enforce" else franka.RealtimeConfig.kIgnore
        robot = franka.Robot(args.host, mode)
        robot.read_once()
        state = robot.read_once()  # the first packet after an idle pause can be a stale one
        problem = _state_problem(franka, state)
        if problem is not None and args.recover:
            robot.automatic_error_recovery()
            state = robot.read_once()
            problem = _state_problem(franka, state)
        if problem is not None:
            return _say("refused", problem)
        configured = franka.AsyncPositionControlHandler.configure(
            robot, franka.AsyncPositionControlHandler.Configuration(args.max_dq, 10.0))
        if configured.error_message:
            return _say("error", f"libfranka: {configured.error_message}")
        _publish(shared, state)
        _say("ready", list(state.q))
        _control(franka, robot, configured.handler, args.period, shared)
    except Exception as exc:  # libfranka's NetworkException, ControlException, ...: reported
        _say("error", f"libfranka: {type(exc).__name__}: {exc}")


def _control(franka, robot, handler, period_s: float, shared: SharedState) -> None:
    """Every ``period_s``: the site's newest target to libfranka, the arm's state to the site,
    until the site says stop or is gone."""
    Target = franka.AsyncPositionControlHandler.JointPositionTarget
    sent_seq = -1.0
    site = os.getppid()
    try:
        while shared.values[Slot.STOP] == 0.0 and os.getppid() == site:  # a killed site ends control too
            seq = shared.values[Slot.TARGET_SEQ]
            if seq != sent_seq:
                target = shared.read(Slot.TARGET_SEQ, Slot.TARGET, N_JOINTS)
                result = handler.set_joint_position_target(Target(target.tolist()))
                if not result.was_successful:
                    return _say("error", f"libfranka: {result.error_message}")
                sent_seq = seq
            state = robot.read_once()
            _publish(shared, state)
            problem = _state_problem(franka, state)
            feedback = handler.get_target_feedback(state)
            if problem is None and feedback.status.name == "kAborted":
                problem = feedback.error_message or "position control aborted"
            if problem is not None:
                return _say("error", f"libfranka: {problem}")
            time.sleep(period_s)
    finally:
        handler.stop_control()


def serve_hand(args: argparse.Namespace) -> None:
    """The Franka Hand: ``["grasp", width_m, speed_m_s, force_n, epsilon_m]`` and
    ``["move", width_m, speed_m_s]`` lines on stdin, each answered ``[kind, ok, width_m]`` or
    ``["error", text]``; end of input ends the process."""
    import pylibfranka as franka

    try:
        gripper = franka.Gripper(args.host)
        _say("ready", gripper.read_once().width)
    except Exception as exc:
        return _say("error", f"libfranka gripper: {type(exc).__name__}: {exc}")
    for line in sys.stdin:
        kind, *values = json.loads(line)
        try:
            if kind == "grasp":
                width, speed, force, epsilon = values
                ok = gripper.grasp(width, speed, force, epsilon, epsilon)
            else:
                ok = gripper.move(*values)
            _say(kind, bool(ok), gripper.read_once().width)
        except Exception as exc:
            _say("error", f"libfranka gripper: {type(exc).__name__}: {exc}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m robot_site.drivers.franka_bridge",
                                description="libfranka's side of the site's Franka driver (started by it)")
    sub = p.add_subparsers(dest="part", required=True)
    arm = sub.add_parser("arm")
    arm.add_argument("host")
    arm.add_argument("--shm", required=True, help="the shared-memory file the site created")
    arm.add_argument("--realtime", choices=("enforce", "ignore"), default="enforce")
    arm.add_argument("--recover", action="store_true")
    arm.add_argument("--period", type=float, default=0.002, metavar="S")
    arm.add_argument("--max-dq", type=float, nargs=N_JOINTS, required=True, metavar="RAD_S")
    hand = sub.add_parser("hand")
    hand.add_argument("host")
    args = p.parse_args(argv)
    (serve_arm if args.part == "arm" else serve_hand)(args)


if __name__ == "__main__":
    main()
