"""Mapping, the hand's motion to the desired TCP pose (paper §5.1): :mod:`~robot_site.mapping.amt`
(the adaptive multispace transformation, a velocity mapping), :mod:`~robot_site.mapping.position`
(the paper's baseline, position mapping) and :mod:`~robot_site.mapping.lead` (how far the virtual
pose may lead the arm)."""
