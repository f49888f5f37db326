"""Operator station: RGB-D source → CamShift tracker → markers → particle filter → hand pose →
publisher (DESIGN.md §3). Imports ``shared``, never ``robot_site``."""
