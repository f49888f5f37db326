"""The arm's drivers, one module per kind, and :func:`open_driver`, the one way to open one.

* :mod:`~robot_site.drivers.base` -- :class:`RobotDriver`, what the site uses of a driver, and
  :class:`Backend`, what opening a kind gives;
* :mod:`~robot_site.drivers.sim` -- ``kind = "sim"`` (the default): the simulated arm, checked
  against the model's limits, in the world of ``[world]`` (kinematic or MuJoCo);
* :mod:`~robot_site.drivers.franka` -- ``kind = "franka"``: a Franka Research 3 through libfranka
  (``pylibfranka``, the ``franka`` extra), at ``driver.host``, set up by ``[driver.franka]``.

The kinds are registered in :data:`robot_site.config.DRIVERS`, which the configuration checks
``[driver] kind`` against: a new arm is a module here with its ``open_driver(settings, config,
model) -> Backend`` and one entry there.
"""

from __future__ import annotations

import importlib

from robot_site.config import DRIVERS, SiteConfig
from robot_site.drivers.base import ArmUnavailable, Backend, RobotDriver
from robot_site.kinematics.model import RobotModel

__all__ = ["ArmUnavailable", "Backend", "RobotDriver", "open_driver"]


def open_driver(config: SiteConfig, model: RobotModel) -> Backend:
    """The driver of ``config.driver.kind`` (checked when the configuration was loaded) for
    ``model``, commanded at ``config.control.rate_hz``, handed its own settings
    (:meth:`SiteConfig.driver_settings`). Its module is imported only when used (the FR3's
    processes need pylibfranka). Raises ``ValueError`` for settings the driver cannot use,
    :class:`ArmUnavailable` for a real arm that cannot be driven (unreachable, in an error
    state, outside its limits)."""
    module = importlib.import_module(DRIVERS[config.driver.kind].module)
    return module.open_driver(config.driver_settings(), config, model)
