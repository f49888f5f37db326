"""``franky-sim`` as a separate process: a simulated FR3 that speaks libfranka's own protocol.

franky-sim (Apache-2.0, a test dependency) simulates the arm in MuJoCo at 1 ms steps and serves it
as a real FR3 does: the robot on TCP 1337 (its state by UDP at 1 kHz), the Franka Hand on 1338, at
the loopback address it is given (``127.0.0.N``: one simulator per address). It is the clock of
the simulated arm, so libfranka never misses a cycle, however slowly it runs. It simulates no
safety behaviour (no limit checks, no reflexes): the site's own limits are what keep the arm in.

A real FR3's controller is a computer of its own, which the site's load never slows; franky-sim
shares the host with the site under test, and at the normal priority a busy host paused its
state for up to 0.6 s (a robot that does not answer). As root it runs at nice :data:`SIM_NICE`, so
that the site's processes do not starve the arm they are tested against.

franky-sim's own command starts the arm at its default posture; ``FrankySim(initial_q=...)``
starts it instead through this module's :func:`main` (``python -m experiment.franka_sim``), the
same simulator and server with the arm at rest at the posture given (franky-sim's
``MujocoSimulator.add_robot(initial_q=...)``), e.g. near the joint limits.

Used by the tests (``tests/support/franka.py``) and the benchmark, as :class:`~experiment.processes.Router` is.
"""

from __future__ import annotations

import argparse
import logging
import os
import random
import signal
import socket
import subprocess
import sys
from pathlib import Path

from experiment.processes import wait_for_port

log = logging.getLogger("hmi.franka_sim")

ROBOT_PORT, GRIPPER_PORT = 1337, 1338
#: where franky-sim's arm starts (rad; its ``DEFAULT_INITIAL_JOINT_POS``), not the model's home
START_Q_RAD = (0.0, 0.0, 0.0, -1.57, 0.0, 1.57, 0.785)
#: franky-sim's nice value when started as root (module docstring)
SIM_NICE = -10


def free_loopback_host() -> str:
    """A ``127.0.0.N`` address (N in 20..250) with nothing on the robot's and the hand's ports."""
    for n in random.sample(range(20, 251), 231):
        host = f"127.0.0.{n}"
        try:
            for port in (ROBOT_PORT, GRIPPER_PORT):
                with socket.socket() as s:
                    s.bind((host, port))
            return host
        except OSError:
            continue
    raise RuntimeError("no free 127.0.0.N address for franky-sim")


class FrankySim:
    """``franky-sim --simulator mujoco --hostname HOST`` (with ``initial_q``, 7 joint positions in
    rad: ``python -m experiment.franka_sim``, the arm starting there); a context manager that stops it."""

    def __init__(self, host: str | None = None, log_file: Path | None = None, initial_q=None):
        self.host = host or free_loopback_host()
        self.log_file = log_file
        self.initial_q = None if initial_q is None else [float(v) for v in initial_q]
        self.proc: subprocess.Popen | None = None

    def start(self, timeout_s: float = 60.0) -> FrankySim:
        out = open(self.log_file, "ab") if self.log_file else subprocess.DEVNULL
        # always --simulator mujoco: the default ("auto") tries Genesis first and exits without it
        nice = ["nice", "-n", str(SIM_NICE)] if os.geteuid() == 0 else []
        if self.initial_q is None:
            command = [str(Path(sys.executable).with_name("franky-sim")), "--simulator", "mujoco"]
        else:
            command = ["-m", "experiment.franka_sim", "--initial-q", *map(repr, self.initial_q)]
        self.proc = subprocess.Popen([*nice, sys.executable, *command, "--hostname", self.host],
                                     stdout=out, stderr=subprocess.STDOUT, start_new_session=True)
        if out is not subprocess.DEVNULL:
            out.close()
        try:
            for port in (ROBOT_PORT, GRIPPER_PORT):
                wait_for_port(port, timeout_s, self.host)
        except TimeoutError:
            self.stop()
            raise
        log.info("franky-sim at %s (pid %d)", self.host, self.proc.pid)
        return self

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def kill(self) -> None:
        """SIGKILL: the arm's connection is lost mid-motion, as a cut cable or a dead controller."""
        if self.alive():
            self.proc.send_signal(signal.SIGKILL)
            self.proc.wait()

    def stop(self, timeout_s: float = 5.0) -> None:
        if self.proc is None or self.proc.poll() is not None:
            return
        self.proc.send_signal(signal.SIGINT)  # its Ctrl+C shutdown closes the servers
        try:
            self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def __enter__(self) -> FrankySim:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    """franky-sim's server (MuJoCo) at ``--hostname`` with the arm at rest at ``--initial-q``."""
    parser = argparse.ArgumentParser(prog="python -m experiment.franka_sim",
                                     description="franky-sim (MuJoCo) with the FR3 starting at a given posture")
    parser.add_argument("--hostname", required=True, help="the loopback address to serve the arm at (127.0.0.N)")
    parser.add_argument("--initial-q", type=float, nargs=7, required=True, metavar="RAD",
                        help="the 7 joint positions (rad) the arm starts at rest at")
    args = parser.parse_args(argv)
    import franky_sim  # a test dependency: only this process needs it
    from franky_sim.mujoco_simulator import MujocoSimulator

    with MujocoSimulator(enable_visualization=False) as simulator:
        simulator.add_robot(initial_q=tuple(args.initial_q))
        with franky_sim.SimulationServer(simulator, hostname_candidates=[args.hostname]) as server:
            try:
                server.run_forever()
            except KeyboardInterrupt:  # FrankySim.stop's SIGINT
                pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
