"""Zenoh key expressions of the system, in one place (docs/design.md).

Several robots share one router by robot id: every key starts with ``hmi/<robot>/``.
"""

from __future__ import annotations

import re

PREFIX = "hmi"
DEFAULT_ROBOT = "arm0"
ROLES = ("station", "site")
#: site cameras streamed to the operator: the end-effector camera and a fixed view of the cell
CAMERAS = ("ee", "scene")
_ROBOT_ID = re.compile(r"^[A-Za-z0-9_-]{1,64}$")


def check_robot_id(robot: str) -> str:
    """Return ``robot`` if it is a valid id (letters, digits, ``_``, ``-``; 1-64), else raise ValueError."""
    if not isinstance(robot, str) or not _ROBOT_ID.match(robot):
        raise ValueError(
            f"invalid robot id {robot!r}: use 1-64 letters, digits, '_' or '-' (no '/', '*', '$', '?', '#')"
        )
    return robot


def hand(robot: str = DEFAULT_ROBOT) -> str:
    """``HandSample`` at frame rate, station → site."""
    return f"{PREFIX}/{check_robot_id(robot)}/hand"


def state(robot: str = DEFAULT_ROBOT) -> str:
    """``RobotState`` telemetry, site → any."""
    return f"{PREFIX}/{check_robot_id(robot)}/state"


def scene(robot: str = DEFAULT_ROBOT) -> str:
    """``SceneState``, simulated world → simulated operator."""
    return f"{PREFIX}/{check_robot_id(robot)}/scene"


def estop(robot: str = DEFAULT_ROBOT) -> str:
    """``EStop`` engage / release, any authorised → site."""
    return f"{PREFIX}/{check_robot_id(robot)}/estop"


def estop_override(robot: str = DEFAULT_ROBOT) -> str:
    """``EStop`` release that clears every source's e-stop, override identities only → site. The
    right to put here is the router's access control (``deploy/router-secure.json5``)."""
    return f"{PREFIX}/{check_robot_id(robot)}/estop/override"


def estop_recover(robot: str = DEFAULT_ROBOT) -> str:
    """``EStop`` release that asks the site to clear FAULT where its cause is gone (an engage
    there is an ordinary engage), override identities only → site: the same right as
    :func:`estop_override`, the router's access control."""
    return f"{PREFIX}/{check_robot_id(robot)}/estop/recover"


def alive(robot: str = DEFAULT_ROBOT, role: str = "station") -> str:
    """Liveliness token of a ``station`` or ``site``."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}; expected one of {ROLES}")
    return f"{PREFIX}/{check_robot_id(robot)}/alive/{role}"


def camera(robot: str = DEFAULT_ROBOT, name: str = "ee") -> str:
    """JPEG frames of a site camera (``ee`` or ``scene``), site → any; metadata in the attachment."""
    if name not in CAMERAS:
        raise ValueError(f"unknown camera {name!r}; expected one of {CAMERAS}")
    return f"{PREFIX}/{check_robot_id(robot)}/camera/{name}"


def model(robot: str = DEFAULT_ROBOT) -> str:
    """Queryable of the robot's description (kinematics, limits, cell), answered by the site."""
    return f"{PREFIX}/{check_robot_id(robot)}/model"
