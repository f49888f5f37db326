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

This module is the link's one contract, imported by both processes: the shared block's layout
(:class:`Slot`), the kinds of the JSON lines on the pipes (:class:`Kind`), and the bounded
seqlock (:meth:`SharedState.read`). No read waits: a reader tries ``MAX_READ_TRIES`` times (a
few µs; a write takes about as long) and otherwise gets None, and the driver keeps the last
whole state, whose heartbeat then ages, so a bridge that stops in the middle of a write (killed,
or descheduled) is a stale state: FAULT within ``state_timeout_s``. A bridge that ends closes
its stdout: the driver sees end of file at its next poll, a FAULT at once.

Memory ordering, stated: the seqlock is correct when (1) each float64 slot is written and read
whole (8-byte aligned stores and loads are single-copy atomic on x86-64 and AArch64; numpy
copies aligned doubles with such moves), and (2) the writer's stores become visible in program
order and the reader's loads are not reordered with each other: x86-64's TSO model guarantees
both. CPython issues each numpy assignment as a separate C call, so the compiler cannot reorder
them either. On a weakly ordered CPU (AArch64, e.g. a Jetson) (2) does not hold without fences,
which Python cannot issue: there a torn read could pass the check. The site runs on x86-64 (the
FCI's real-time PC); the driver refuses another machine architecture (:data:`ORDERED_MACHINES`).
"""

from __future__ import annotations

import argparse
import enum
import json
import mmap
import os
import platform
import sys
import time

import numpy as np

from robot_site.drivers.franka_config import FRANKA_REALTIME, FrankaConfig

N_JOINTS = 7
#: attempts of one seqlock read before it gives up (module docstring)
MAX_READ_TRIES = 64
#: machines whose memory model the seqlock relies on (module docstring)
ORDERED_MACHINES = ("x86_64", "amd64", "AMD64")


class Kind(enum.StrEnum):
    """The first element of every JSON line between the driver and a bridge."""

    READY = "ready"  #: bridge → driver: connected; the arm's joints (rad) or the hand's width (m)
    REFUSED = "refused"  #: bridge → driver: the arm is in a state it cannot be commanded from
    ERROR = "error"  #: bridge → driver: libfranka's exception, at start or later; the bridge ends
    GRASP = "grasp"  #: driver → hand and its answer: width_m, speed_m_s, force_n, epsilon_m
    MOVE = "move"  #: driver → hand and its answer: width_m, speed_m_s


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


#: the arm → site half, read whole: Q, DQ, Q_D, HEARTBEAT, ROBOT_TIME
STATE_LEN = int(Slot.SIZE) - int(Slot.Q)


def machine_problem(machine: str | None = None) -> str | None:
    """Why the seqlock's ordering assumption fails on ``machine`` (default this one), or None."""
    machine = machine or platform.machine()
    if machine in ORDERED_MACHINES:
        return None
    return (f"the FR3 driver's shared memory relies on x86-64's store and load order; this machine is {machine} "
            "(robot_site/drivers/franka_bridge.py, memory ordering)")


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

    def read(self, seq: Slot, first: Slot, n: int) -> np.ndarray | None:
        """A whole copy of ``n`` slots from ``first`` guarded by ``seq``, or None if every one of
        ``MAX_READ_TRIES`` attempts met a write under way (never waits longer)."""
        v = self.values
        for _ in range(MAX_READ_TRIES):
            before = v[seq]
            out = v[first:first + n].copy()
            if before == v[seq] and before % 2.0 == 0.0:
                return out
        return None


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


def _say(kind: Kind, *detail) -> None:
    print(json.dumps([kind, *detail]), flush=True)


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
            return _say(Kind.REFUSED, problem)
        configured = franka.AsyncPositionControlHandler.configure(
            robot, franka.AsyncPositionControlHandler.Configuration(args.max_dq, 10.0))
        if configured.error_message:
            return _say(Kind.ERROR, f"libfranka: {configured.error_message}")
        _publish(shared, state)
        _say(Kind.READY, list(state.q))
        _control(franka, robot, configured.handler, args.period, shared)
    except Exception as exc:  # libfranka's NetworkException, ControlException, ...: reported
        _say(Kind.ERROR, f"libfranka: {type(exc).__name__}: {exc}")


def _control(franka, robot, handler, period_s: float, shared: SharedState) -> None:
    """Every ``period_s``: the site's newest target to libfranka, the arm's state to the site,
    until the site says stop or is gone."""
    Target = franka.AsyncPositionControlHandler.JointPositionTarget
    sent_seq = -1.0
    site = os.getppid()
    try:
        while shared.values[Slot.STOP] == 0.0 and os.getppid() == site:  # a killed site ends control too
            seq = shared.values[Slot.TARGET_SEQ]
            target = shared.read(Slot.TARGET_SEQ, Slot.TARGET, N_JOINTS) if seq != sent_seq else None
            if target is not None:  # None: the site is writing it; taken next period
                result = handler.set_joint_position_target(Target(target.tolist()))
                if not result.was_successful:
                    return _say(Kind.ERROR, f"libfranka: {result.error_message}")
                sent_seq = seq
            state = robot.read_once()
            _publish(shared, state)
            problem = _state_problem(franka, state)
            feedback = handler.get_target_feedback(state)
            if problem is None and feedback.status.name == "kAborted":
                problem = feedback.error_message or "position control aborted"
            if problem is not None:
                return _say(Kind.ERROR, f"libfranka: {problem}")
            time.sleep(period_s)
    finally:
        handler.stop_control()


def serve_hand(args: argparse.Namespace) -> None:
    """The Franka Hand: ``[Kind.GRASP, width_m, speed_m_s, force_n, epsilon_m]`` and
    ``[Kind.MOVE, width_m, speed_m_s]`` lines on stdin, each answered ``[kind, ok, width_m]`` or
    ``[Kind.ERROR, text]``; end of input ends the process."""
    import pylibfranka as franka

    try:
        gripper = franka.Gripper(args.host)
        _say(Kind.READY, gripper.read_once().width)
    except Exception as exc:
        return _say(Kind.ERROR, f"libfranka gripper: {type(exc).__name__}: {exc}")
    for line in sys.stdin:
        kind, *values = json.loads(line)
        try:
            if kind == Kind.GRASP:
                width, speed, force, epsilon = values
                ok = gripper.grasp(width, speed, force, epsilon, epsilon)
            else:
                ok = gripper.move(*values)
            _say(kind, bool(ok), gripper.read_once().width)
        except Exception as exc:
            _say(Kind.ERROR, f"libfranka gripper: {type(exc).__name__}: {exc}")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m robot_site.drivers.franka_bridge",
                                description="libfranka's side of the site's Franka driver (started by it)")
    sub = p.add_subparsers(dest="part", required=True)
    arm = sub.add_parser("arm")
    arm.add_argument("host")
    arm.add_argument("--shm", required=True, help="the shared-memory file the site created")
    arm.add_argument("--realtime", choices=FRANKA_REALTIME, default=FrankaConfig.realtime)
    arm.add_argument("--recover", action="store_true")
    arm.add_argument("--period", type=float, default=FrankaConfig.period_s, metavar="S")
    arm.add_argument("--max-dq", type=float, nargs=N_JOINTS, required=True, metavar="RAD_S")
    hand = sub.add_parser("hand")
    hand.add_argument("host")
    args = p.parse_args(argv)
    (serve_arm if args.part == "arm" else serve_hand)(args)


if __name__ == "__main__":
    main()
