"""What the site needs of an arm's driver (:class:`RobotDriver`), and what opening a driver kind
gives (:class:`Backend`).

A driver streams joint positions at the control rate over its arm's own interface. The site uses
exactly this of it:

* ``read_joints() -> (q_rad, dq_rad_s)``: the measured joints;
* ``held_joints() -> q_rad``: the set-point the driver holds the arm at, where its limit check
  stands (the last set-point it accepted or re-based on, at rest): the site starts its
  trajectory there, at start and after a recovery, so that its first command is judged against
  the very point the limit check holds, as every later one is. Starting from a fresh reading of
  the arm instead would step from the held point by however far the arm moved between the two
  readings (franky-sim's arm sags under gravity before control starts): near a limit, where the
  velocity bound is small, a step the check refuses;
* ``command(q_rad, dq_rad_s, gripper_closed)``: the next joint set-point, once per cycle;
* ``fault() -> str | None``: why the arm cannot move (None when it can); the controller latches
  FAULT on it;
* ``recover() -> str | None``: begin clearing the fault on an authorised request (the site in
  FAULT, whether the driver's or the site's own): why it cannot while the cause remains, or None
  when clearing is done or under way; ``recovering`` is true while it is under way, and then
  ``fault()`` says how it ended (None: cleared, the arm at rest, its limit check and
  ``held_joints`` restarted where it is held: the FR3 at its measured joints, a simulated arm
  at its last accepted set-point);
* ``close()``;
* ``commands``: set-points accepted so far, and ``violations``: set-points refused for breaking a
  limit (both in the telemetry and the ``--jsonl`` counters).

A real arm's driver that cannot start raises :class:`ArmUnavailable`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from robot_site.camera.ee_camera import EECamera
from robot_site.worlds.base import World


class ArmUnavailable(RuntimeError):
    """A real arm cannot be driven: unreachable, in an error state, or outside its limits (the
    message says which, and what to do). ``hmi-site`` exits 1 on it."""


class RobotDriver(Protocol):
    """An arm's driver (module docstring)."""

    #: set-points accepted since the driver was opened
    commands: int
    #: set-points refused for breaking a limit
    violations: int
    #: a recovery is under way (``recover``)
    recovering: bool

    def read_joints(self) -> tuple[np.ndarray, np.ndarray]: ...

    def held_joints(self) -> np.ndarray: ...

    def command(self, q_rad: np.ndarray, dq_rad_s: np.ndarray, gripper_closed: bool) -> None: ...

    def fault(self) -> str | None: ...

    def recover(self) -> str | None: ...

    def close(self) -> None: ...


@dataclass
class Backend:
    """An opened driver kind: the driver, and for a simulated arm the world it moves (whose scene
    the site publishes) and the EE camera rendered from that world (``camera.source = "sim"``)."""

    driver: RobotDriver
    world: World | None = None
    sim_camera: EECamera | None = None
