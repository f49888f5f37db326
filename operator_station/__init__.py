"""Operator station: RGB-D source → CamShift tracker → markers → particle filter → hand pose →
publisher (docs/design.md). Imports ``shared``, never ``robot_site``."""
