"""Robot site: link/watchdog → AMT → IK → trajectory (Ruckig) → driver (DESIGN.md §4).
Imports ``shared``, never ``operator_station``."""
