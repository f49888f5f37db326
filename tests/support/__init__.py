"""Helpers the tests import (never fixtures: those are in the ``conftest.py`` files).

``site`` (hand samples, the simulated-time controller rig, telemetry over Zenoh, a URDF test arm),
``franka`` (the FR3's limits written out, the controller in real time on franky-sim),
``collision`` (distances rebuilt with plain Coal), ``realsense`` (SDK recordings),
``page`` (the operator page through WebDriver), ``namespaces`` (network namespaces).
"""
