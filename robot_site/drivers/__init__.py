"""The arm's drivers, one module per kind, each with its settings' dataclass beside it.

* :mod:`~robot_site.drivers.base` -- :class:`~robot_site.drivers.base.RobotDriver`, what the site
  uses of a driver, and :class:`~robot_site.drivers.base.Backend`, what opening a kind gives;
* :mod:`~robot_site.drivers.sim` -- ``kind = "sim"`` (the default): the simulated arm, checked
  against the model's limits, in the world of ``[driver.world]`` (kinematic or MuJoCo;
  :mod:`~robot_site.drivers.sim_config`);
* :mod:`~robot_site.drivers.franka` -- ``kind = "franka"``: a Franka Research 3 through libfranka
  (``pylibfranka``, the ``franka`` extra), at ``driver.host``, set up by ``[driver.franka]``
  (:mod:`~robot_site.drivers.franka_config`).

The kinds are registered in :data:`robot_site.config.DRIVERS`, which the configuration checks
``[driver] kind`` against and :func:`robot_site.site.open_driver` opens by: a new arm is a module
here with its ``open_driver(settings, config, model) -> Backend``, its settings' dataclass beside
it, and one entry there. This package's own module imports nothing, so that the configuration
may import the kinds' settings.
"""
