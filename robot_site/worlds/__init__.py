"""The simulated worlds of the robot site: the paper's pick-and-place cell (§6.1).

* :mod:`~robot_site.worlds.base` -- what every world shares: block size, seeded placement of block
  and target in the robot's cell, the scene message, the placement error;
* :mod:`~robot_site.worlds.kinematic` -- the block attaches to the TCP when the claws close near it
  (no contact, friction or gravity; the default, and the faster);
* :mod:`~robot_site.worlds.mujoco_world` -- MuJoCo physics: servoed arm, parallel gripper, a block
  held by contact and friction, EE camera rendered offscreen;
* :func:`robot_site.drivers.sim.open_driver` opens the world of ``driver.world.kind``, its driver and
  its EE camera.
"""
