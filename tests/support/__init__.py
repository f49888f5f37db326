"""Helpers the tests import (never fixtures: those are in the ``conftest.py`` files).

``site`` (hand samples, the simulated-time controller rig, telemetry over Zenoh, a URDF test arm),
``franka`` (the FR3's limits written out, the controller in real time on franky-sim),
``collision`` (distances rebuilt with plain Coal), ``realsense`` (SDK recordings),
``page`` (the operator page through WebDriver), ``namespaces`` (network namespaces and their
links), ``deployment`` (certificates, passwords, the shipped configs), ``processes`` (processes in
a namespace; ``hmi-estop`` and a site's telemetry on loopback), ``json_lines`` (a subprocess's
JSON lines as they come).
"""
