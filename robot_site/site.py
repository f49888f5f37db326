"""What a site opens from its configuration, and who closes it: :func:`open_site` gives a
:class:`Site`, the robot model, its driver (:func:`open_driver`, with the world a simulated arm
moves) and the EE camera. The controller (:class:`robot_site.control.controller.SiteController`) is handed them and
closes none; the :class:`Site`'s opener closes them (:meth:`Site.close`)."""

from __future__ import annotations

import importlib
import logging
from dataclasses import dataclass

from robot_site.camera.ee_camera import EECamera, VideoCaptureCamera
from robot_site.config import DRIVERS, SiteConfig
from robot_site.drivers.base import Backend, RobotDriver
from robot_site.kinematics.loader import load_robot
from robot_site.kinematics.model import RobotModel
from robot_site.worlds.base import World

log = logging.getLogger(__name__)


@dataclass
class Site:
    """The opened resources of a site: ``world`` is None for a real arm, ``camera`` None where
    there is no EE camera."""

    model: RobotModel
    driver: RobotDriver
    world: World | None
    camera: EECamera | None

    def close(self) -> None:
        """Close the EE camera and the driver (a real arm's stops)."""
        if self.camera is not None:
            self.camera.close()
        self.driver.close()


def open_driver(config: SiteConfig, model: RobotModel) -> Backend:
    """The driver of ``config.driver.kind`` (checked when the configuration was loaded) for
    ``model``, commanded at ``config.control.rate_hz``, handed its own settings
    (:meth:`~robot_site.config.DriverConfig.settings`) by the registry
    :data:`robot_site.config.DRIVERS`. Its module is imported only when used (the FR3's processes
    need pylibfranka). Raises ``ValueError`` for settings the driver cannot use,
    :class:`~robot_site.drivers.base.ArmUnavailable` for a real arm that cannot be driven
    (unreachable, in an error state, outside its limits)."""
    module = importlib.import_module(DRIVERS[config.driver.kind].module)
    return module.open_driver(config.driver.settings(), config, model)


def open_site(config: SiteConfig) -> Site:
    """The site on the arm of ``config.driver`` (:func:`open_driver`): the
    ``config.robot`` model, its driver at the control rate and the EE camera of
    ``config.camera.source`` (None: a real arm and ``source = "sim"``); with the world the driver
    moves (None for a real arm). Raises ``ConfigError``/``ValueError`` for unusable settings,
    :class:`~robot_site.drivers.base.ArmUnavailable` for a real arm that cannot be driven."""
    r = config.robot
    model = load_robot(r.model, r.limits or None, r.tcp_frame, r.tcp_offset_m)
    backend = open_driver(config, model)
    try:
        camera = backend.sim_camera if config.camera.source == "sim" else VideoCaptureCamera(config.camera)
    except BaseException:
        backend.driver.close()
        raise
    if camera is None:
        log.warning("no EE camera: camera.source = 'sim' renders the simulated world, which a real arm has none "
                    "of (camera.source = 'video' uses a wrist camera); AMT runs at its neutral scale")
    return Site(model, backend.driver, backend.world, camera)
