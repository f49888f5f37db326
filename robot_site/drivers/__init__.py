"""The arm's drivers, one module per kind, and :func:`open_driver`, the one way to open one.

* :mod:`~robot_site.drivers.base` -- :class:`RobotDriver`, what the site uses of a driver, and
  :class:`Backend`, what opening a kind gives;
* :mod:`~robot_site.drivers.sim` -- ``kind = "sim"`` (the default): the simulated arm, checked
  against the model's limits, in the world of ``[world]`` (kinematic or MuJoCo);
* :mod:`~robot_site.drivers.franka` -- ``kind = "franka"``: a Franka Research 3 through libfranka
  (``pylibfranka``, the ``franka`` extra), at ``driver.host``, set up by ``[driver.franka]``.

A new arm is a module here with its driver, a kind in :data:`robot_site.config.DRIVER_KINDS`
(its settings in the ``[driver]`` section, :class:`robot_site.config.DriverConfig`) and a branch
of :func:`open_driver`.
"""

from __future__ import annotations

from robot_site.config import DRIVER_KINDS, SiteConfig
from robot_site.drivers.base import ArmUnavailable, Backend, RobotDriver
from robot_site.drivers.sim import open_simulated
from robot_site.kinematics.model import RobotModel
from shared.config import ConfigError

__all__ = ["ArmUnavailable", "Backend", "RobotDriver", "open_driver"]


def open_driver(config: SiteConfig, model: RobotModel) -> Backend:
    """The driver of ``config.driver.kind`` for ``model``, commanded at ``config.control.rate_hz``.
    Raises ``ConfigError`` for an unknown kind (naming the known ones), ``ValueError`` for
    settings the driver cannot use, :class:`ArmUnavailable` for a real arm that cannot be
    driven (unreachable, in an error state, outside its limits)."""
    kind = config.driver.kind
    if kind == "sim":
        return open_simulated(config, model)
    if kind == "franka":  # imported only when used: the bridge needs pylibfranka
        from robot_site.drivers.franka import FrankaDriver

        return Backend(FrankaDriver(model, config.driver.host, config.driver.franka, config.control.rate_hz))
    raise ConfigError(f"driver.kind: unknown driver {kind!r}, expected one of {', '.join(DRIVER_KINDS)}")
