"""``build_world``: the simulated world of a kind, its driver and its EE camera."""

from __future__ import annotations

import logging

from robot_site.driver import SimDriver
from robot_site.ee_camera import CameraConfig, SimulatedEECamera
from robot_site.model import RobotModel
from robot_site.worlds.kinematic import KinematicWorld

log = logging.getLogger(__name__)

#: ``world.kind``: the kinematic world (default, faster) or MuJoCo physics
WORLD_KINDS = ("kinematic", "mujoco")


def build_world(kind: str, model: RobotModel, seed: int, rate_hz: float, camera: CameraConfig,
                fault_after_s: float | None = None):
    """``(world, driver, sim_camera)`` of ``kind`` (:data:`WORLD_KINDS`) for ``model``, block and
    target placed from ``seed``, the driver commanded at ``rate_hz``. ``sim_camera`` renders the
    wrist camera from the world: MuJoCo's offscreen renderer in the MuJoCo world if GL works
    (else, logged, the built-in renderer, as in the kinematic world)."""
    if kind == "kinematic":
        world = KinematicWorld(model.cell, seed=seed)
        return world, SimDriver(model, world, rate_hz, fault_after_s=fault_after_s), SimulatedEECamera(world, camera)
    if kind != "mujoco":
        raise ValueError(f"world kind {kind!r}: expected one of {', '.join(WORLD_KINDS)}")
    try:  # imports mujoco (and sets MUJOCO_GL) only when used
        from robot_site.worlds import mujoco_world
    except (ImportError, RuntimeError) as exc:  # not installed, or a bad MUJOCO_GL
        raise ValueError(f"world kind 'mujoco': cannot load MuJoCo: {exc}") from None

    world = mujoco_world.MujocoWorld(model, seed=seed, rate_hz=rate_hz, camera=camera)
    driver = mujoco_world.MujocoDriver(model, world, rate_hz, fault_after_s=fault_after_s)
    sim_camera = mujoco_world.open_camera(world, camera) or SimulatedEECamera(world, camera)
    return world, driver, sim_camera
