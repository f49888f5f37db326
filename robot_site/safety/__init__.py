"""Safety in the motion, the stage between the IK and the trajectory: the collision model
(:mod:`~robot_site.safety.collision`) and the velocity damper, the singularity slow-down and the
workspace box (:mod:`~robot_site.safety.motion_safety`)."""
