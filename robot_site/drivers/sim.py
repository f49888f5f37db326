"""``driver.kind = "sim"``: the simulated arm, in the simulated world of ``[driver.world]``.

:class:`SimDriver` is a kinematic arm: it follows each command exactly, and it checks each one
on its own against the model's limits with the limit guard (:mod:`robot_site.motion.limits`),
from the positions alone (three finite differences over the cycle ``Δt``, which hold for every
sampled trajectory within those limits). A command that breaks one is refused (the arm stays),
counted in ``violations`` and reported by ``fault()``. ``fault_after_s`` (a drill) makes the
simulated drive report a fault after that much commanded time, as a real drive's
over-temperature or lost encoder would. ``recover()`` clears a refused command's fault (the arm
stayed where it was; it restarts there at rest) and refuses the drill's, whose cause (a broken
drive) remains.

:class:`MujocoDriver` is the same driver (the same checks) whose arm is MuJoCo's
(:class:`~robot_site.worlds.mujoco_world.MujocoWorld`): an accepted command goes to the servos,
and ``read_joints`` gives MuJoCo's measured joints.

:func:`open_driver` opens the world of ``driver.world.kind`` (:mod:`robot_site.worlds`), its driver
and the EE camera rendered from it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from robot_site.camera.ee_camera import SimulatedEECamera
from robot_site.config import SiteConfig
from robot_site.drivers.base import Backend
from robot_site.drivers.sim_config import WorldConfig
from robot_site.kinematics.model import RobotModel
from robot_site.motion.limits import LimitGuard
from robot_site.worlds.kinematic import KinematicWorld

if TYPE_CHECKING:
    from robot_site.worlds.mujoco_world import MujocoWorld


class SimDriver:
    """Kinematic arm that follows each command exactly and refuses any beyond the limits."""

    #: relative tolerance of the finite-difference limit checks (floating-point rounding)
    RTOL = 1e-6

    def __init__(self, model: RobotModel, world=None, rate_hz: float = 500.0,
                 q0: np.ndarray | None = None, fault_after_s: float | None = None):
        self.model, self.world = model, world
        self.dt_s = 1.0 / rate_hz
        q0 = np.array(model.q_home if q0 is None else q0, float)
        if not model.within_limits(q0):
            raise ValueError("SimDriver: start position outside the joint limits")
        self.q, self.dq = q0, np.zeros(model.n)
        self._guard = LimitGuard(model, self.dt_s, self.RTOL, differences=3)
        self._guard.reset(q0)  # at rest before
        self.commands = 0
        self.violations = 0
        self._fault: str | None = None
        self._drill_fault = False
        #: recovery is immediate (``recover``)
        self.recovering = False
        self._fault_after_commands = None if fault_after_s is None else max(1, round(fault_after_s * rate_hz))
        self._fault_after_s = fault_after_s
        self.gripper_closed = False
        self._start(q0)

    def _start(self, q0: np.ndarray) -> None:
        """Put the arm (and the world's TCP) at ``q0``, gripper open."""
        if self.world is not None:
            self.world.update(self.model.fk(q0), False)

    def _follow(self, q: np.ndarray, dq: np.ndarray, gripper_closed: bool) -> None:
        """Move the arm to an accepted set-point: exactly, in the kinematic world."""
        if self.world is not None:
            self.world.update(self.model.fk(q), gripper_closed)

    def read_joints(self) -> tuple[np.ndarray, np.ndarray]:
        return self.q.copy(), self.dq.copy()

    def held_joints(self) -> np.ndarray:
        """The last accepted set-point (rad), where the limit guard stands: the kinematic arm's
        joints; MuJoCo's arm is servoed toward it (``read_joints`` lags it while it moves)."""
        return self.q.copy()

    def command(self, q_rad: np.ndarray, dq_rad_s: np.ndarray, gripper_closed: bool) -> None:
        q = np.array(q_rad, float)
        problem = self._guard.check(q, np.asarray(dq_rad_s, float))
        if problem is not None:
            self.violations += 1
            self._fault = f"command {self.commands} refused: {problem}"
            return
        self.commands += 1
        self.q, self.dq = q, np.array(dq_rad_s, float)
        self.gripper_closed = bool(gripper_closed)
        self._follow(self.q, self.dq, self.gripper_closed)
        if self.commands == self._fault_after_commands and self._fault is None:
            self._fault = f"simulated drive fault (drill) after {self._fault_after_s:g} s of commands"
            self._drill_fault = True

    def fault(self) -> str | None:
        return self._fault

    def recover(self) -> str | None:
        if self._drill_fault:
            return "the simulated drive's fault (drill) remains"
        self._fault = None
        self.dq = np.zeros(self.model.n)  # it stopped where it was: at rest there
        self._guard.reset(self.q)
        return None

    def close(self) -> None:
        pass


class MujocoDriver(SimDriver):
    """The sim driver's checks on MuJoCo's arm (module docstring)."""

    def __init__(self, model: RobotModel, world: MujocoWorld, rate_hz: float = 500.0,
                 fault_after_s: float | None = None):
        super().__init__(model, world, rate_hz, fault_after_s=fault_after_s)

    def _start(self, q0: np.ndarray) -> None:
        self.world.reset_arm(q0)

    def _follow(self, q: np.ndarray, dq: np.ndarray, gripper_closed: bool) -> None:
        self.world.drive(q, dq, gripper_closed)

    def read_joints(self) -> tuple[np.ndarray, np.ndarray]:
        return self.world.joints()


def open_driver(w: WorldConfig, config: SiteConfig, model: RobotModel) -> Backend:
    """The world of ``w.kind`` (the sim driver's settings, ``[driver.world]``; checked when the
    configuration was loaded) for ``model`` (block and target placed from ``w.seed``), its driver
    commanded at ``control.rate_hz`` and the EE camera rendered from it: MuJoCo's offscreen
    renderer in the MuJoCo world if GL works (else, logged, the built-in renderer, as in the
    kinematic world). ``ValueError`` if the world cannot be built."""
    rate_hz, camera = config.control.rate_hz, config.camera
    fault_after_s = w.drive_fault_after_s or None
    if w.kind == "kinematic":
        world = KinematicWorld(model.cell, seed=w.seed)
        return Backend(SimDriver(model, world, rate_hz, fault_after_s=fault_after_s), world,
                       SimulatedEECamera(world, camera))
    try:  # imports mujoco (and sets MUJOCO_GL) only when used
        from robot_site.worlds import mujoco_world
    except (ImportError, RuntimeError) as exc:  # not installed, or a bad MUJOCO_GL
        raise ValueError(f"world kind 'mujoco': cannot load MuJoCo: {exc}") from None

    world = mujoco_world.MujocoWorld(model, seed=w.seed, rate_hz=rate_hz, camera=camera, safety=config.safety)
    driver = MujocoDriver(model, world, rate_hz, fault_after_s=fault_after_s)
    return Backend(driver, world, mujoco_world.open_camera(world, camera) or SimulatedEECamera(world, camera))
