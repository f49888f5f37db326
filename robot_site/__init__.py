"""Robot site: link/watchdog → AMT → IK → trajectory (Ruckig) → driver (the package table in README.md).
Imports ``shared``, never ``operator_station``."""
