"""What the site needs of an arm's driver (:class:`RobotDriver`), and what opening a driver kind
gives (:class:`Backend`).

A driver streams joint positions at the control rate over its arm's own interface. The site uses
exactly this of it:

* ``read_joints() -> (q_rad, dq_rad_s)``: the measured joints;
* ``command(q_rad, dq_rad_s, gripper_closed)``: the next joint set-point, once per cycle;
* ``fault() -> str | None``: why the arm cannot move (None when it can); the controller latches
  FAULT on it;
* ``recover() -> str | None``: begin clearing the fault on an authorised request (the site in
  FAULT, whether the driver's or the site's own): why it cannot while the cause remains, or None
  when clearing is done or under way; ``recovering`` is true while it is under way, and then
  ``fault()`` says how it ended (None: cleared, the arm at rest at its measured joints, its limit
  check restarted there);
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
