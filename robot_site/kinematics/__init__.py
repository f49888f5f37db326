"""Kinematics: the arm's model and its cell (:mod:`~robot_site.kinematics.model`,
:mod:`~robot_site.kinematics.loader`, :mod:`~robot_site.kinematics.workspace`) and the inverse
kinematics stage (:mod:`~robot_site.kinematics.ik`, paper §5.2)."""
