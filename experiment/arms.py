"""The arms the tests and benchmarks run: the shipped robots (``robot_site/robots``) and the UR5
and Panda URDFs of example-robot-data (the ``test`` extra), by short name."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path

#: example-robot-data's URDFs by file name → the short name the benchmarks take
EXAMPLE_URDFS = {"ur5_robot.urdf": "ur5", "panda.urdf": "panda"}
#: the arms of the collision benchmark and tests: shipped DH robots and the two URDFs
ARMS = ("grb3016", "puma560", "fr3", "ur5", "panda")


def example_urdf(name: str) -> Path:
    """Path of a URDF shipped by ``example-robot-data`` (e.g. ``ur5_robot.urdf``); ``LookupError``
    when the package (the ``test`` extra) is not installed or ships no such file."""
    try:
        files = [f for f in importlib.metadata.files("example-robot-data") or () if f.name == name]
    except importlib.metadata.PackageNotFoundError:
        raise LookupError("example-robot-data is not installed (pip install -e '.[test]')") from None
    if not files:
        raise LookupError(f"example-robot-data ships no {name}")
    return Path(files[0].locate())


def arm_model(name: str) -> str:
    """What ``robot.model`` takes for an arm of :data:`ARMS` (a shipped name, or a URDF's path)."""
    by_short = {short: file for file, short in EXAMPLE_URDFS.items()}
    return str(example_urdf(by_short[name])) if name in by_short else name
