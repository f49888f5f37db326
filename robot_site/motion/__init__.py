"""Motion, the jerk-limited joint command: :mod:`~robot_site.motion.trajectory` (Ruckig's
velocity interface, position-limit braking, the limit check)."""
