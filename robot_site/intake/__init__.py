"""Intake, the first stage of the site's cycle: what comes in from the station and what it means
for the mode. :mod:`~robot_site.intake.link` (``HandLink``: the hand samples, e-stops and the
station's liveliness, admitted or refused) and :mod:`~robot_site.intake.modes` (the mode machine)."""
