"""Robot site: intake (link, modes) → mapping (AMT, the virtual pose) → kinematics (IK) → safety →
motion (Ruckig, the limit guard) → driver; the package table in ``docs/design.md``.
Imports ``shared``, never ``operator_station``."""
