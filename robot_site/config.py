"""The robot site's configuration: every section of ``site.toml`` (``deploy/site.toml`` lists
each key with its default and unit), read by :func:`shared.config.load` into :class:`SiteConfig`.

Each section is a dataclass whose ``validate()`` refuses unusable values (the loader turns the
``ValueError`` into a ``ConfigError`` naming the file and key). The choices a key may take
(:data:`DRIVERS`, :data:`MAPPINGS`, ...) are defined here, next to their check, and imported by
the stages that act on them; a choice is checked here only. Each driver kind's settings are a
dataclass in a module beside its driver (``drivers/sim_config.py``: ``[driver.world]``;
``drivers/franka_config.py``: ``[driver.franka]``), chosen by :data:`DRIVERS`. This module imports
nothing else of the site's (those two import nothing of it), so every stage may import its
section from here. The sim driver's world was the top-level ``[world]`` before it moved under
``[driver]``: a file that still has it is refused, saying where it went.
"""

from __future__ import annotations

import ipaddress
import re
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from robot_site.drivers.franka_config import FrankaConfig
from robot_site.drivers.sim_config import WorldConfig
from shared import keys
from shared.config import require_choice, require_positive
from shared.geometry import CONSOLE_TO_BASE



@dataclass(frozen=True)
class DriverKind:
    """One ``driver.kind``: ``module`` opens it (its ``open_driver(settings, config, model)``, see
    :func:`robot_site.site.open_driver`), ``settings`` is the field of :class:`DriverConfig` that
    holds its own settings (the section ``[driver.<settings>]``, its dataclass in a module beside
    the driver's), ``arm`` how messages name it, ``address`` what its ``driver.host`` is (None: it
    has no address)."""

    module: str
    settings: str
    arm: str
    address: str | None


#: ``driver.kind``: the registry of the arms' drivers. A new arm is a module of
#: ``robot_site.drivers`` with its ``open_driver``, its settings' dataclass beside it (as
#: ``drivers/sim_config.py``, ``drivers/franka_config.py``), a field of :class:`DriverConfig` for
#: them and one entry here
DRIVERS = {
    "sim": DriverKind("robot_site.drivers.sim", "world", "the simulated arm", None),
    "franka": DriverKind("robot_site.drivers.franka", "franka", "the Franka driver", "the arm's FCI address"),
}
#: ``amt.mapping``: hand → robot mapping (:mod:`robot_site.mapping.amt`, :mod:`robot_site.mapping.position`)
MAPPINGS = ("amt", "direct", "position")
#: ``amt.rotation_axes``
ROTATION_AXES = ("all", "vertical")
#: ``camera.source``: rendered from the simulated world, or ``cv2.VideoCapture(device)``
CAMERA_SOURCES = ("sim", "video")
#: ``safety.obstacle.shape``: the fixed obstacles a cell may list
OBSTACLE_SHAPES = ("box", "cylinder")
#: the highest ``stream.max_fps`` (frames/s)
MAX_STREAM_FPS = 15.0


@dataclass
class RobotConfig:
    """Which arm: ``id`` names it on the wire (``hmi/<id>/...``); ``model`` is a shipped robot
    name, a robot ``.toml`` or a ``.urdf``. A URDF's limits, TCP, home and cell come from the
    URDF (:mod:`robot_site.kinematics.loader`); ``limits`` is a robot file that overrides any of them,
    ``tcp_frame`` the URDF link of the TCP, ``tcp_offset_m`` the TCP's offset from that frame
    (or, for a DH robot, from its flange)."""

    id: str = keys.DEFAULT_ROBOT
    model: str = "grb3016"
    limits: str = ""
    tcp_frame: str = ""
    tcp_offset_m: tuple[float, ...] = ()

    def validate(self) -> None:
        keys.check_robot_id(self.id)
        if self.limits and not self.model.endswith(".urdf"):
            raise ValueError(f"limits: a limits file ({self.limits}) goes with a .urdf model, not {self.model!r} "
                             "(a robot .toml has its limits)")
        if len(self.tcp_offset_m) not in (0, 3):
            raise ValueError(f"tcp_offset_m: expected [x, y, z] in metres, got {list(self.tcp_offset_m)}")


_HOSTNAME = re.compile(r"(?!-)[A-Za-z0-9-]{1,63}(?<!-)(\.(?!-)[A-Za-z0-9-]{1,63}(?<!-))*")


def check_host(host: str) -> str:
    """``host`` if it is an IP address or a hostname, else ``ValueError`` saying what is wrong."""
    try:
        ipaddress.ip_address(host)
        return host
    except ValueError:
        pass
    if len(host) > 253 or not _HOSTNAME.fullmatch(host) or host.replace(".", "").isdigit():
        raise ValueError(f"host: {host!r} is neither an IP address nor a hostname")
    return host


@dataclass
class DriverConfig:
    """Which driver moves the arm (:func:`robot_site.site.open_driver`): ``kind`` is one of
    :data:`DRIVERS`; ``sim`` (the default) is the simulated arm in the world of ``world``
    (``[driver.world]``), ``franka`` a Franka Research 3 at ``host`` (its FCI address), set up by
    ``franka`` (``[driver.franka]``)."""

    kind: str = "sim"
    host: str = ""
    world: WorldConfig = field(default_factory=WorldConfig)
    franka: FrankaConfig = field(default_factory=FrankaConfig)

    def settings(self) -> WorldConfig | FrankaConfig:
        """The chosen kind's own settings (:data:`DRIVERS`): ``world`` for the sim driver, ``franka``
        for the FR3."""
        return getattr(self, DRIVERS[self.kind].settings)

    def validate(self) -> None:
        kind = DRIVERS.get(self.kind)
        if kind is None:
            raise ValueError(f"kind: unknown driver {self.kind!r}, expected one of {', '.join(DRIVERS)}")
        if kind.address is None:
            if self.host:
                raise ValueError(f"host: {kind.arm} has no address (host = {self.host!r} is for a real arm)")
            return
        if not self.host:
            raise ValueError(f"host: {kind.arm} needs {kind.address} (--driver {self.kind}:HOST)")
        check_host(self.host)


@dataclass
class ControlConfig:
    """The fixed-rate loop."""

    rate_hz: float = 500.0
    telemetry_rate_hz: float = 50.0
    #: anti-wind-up: the virtual pose leads the commanded TCP by at most what the arm closes from
    #: rest in this time at its limits (s; :mod:`robot_site.mapping.lead`)
    catch_up_s: float = 1.0
    #: the virtual TCP stays this far above the table top (m)
    floor_clearance_m: float = 0.01
    #: SCHED_FIFO priority of the control loop's thread, 1-99 (0: the normal scheduler); see
    #: :class:`robot_site.control.runtime.FixedRateLoop`
    rt_priority: int = 0

    def validate(self) -> None:
        if not 0 <= self.rt_priority <= 99:
            raise ValueError(f"rt_priority: {self.rt_priority} outside [0, 99] (0: the normal scheduler)")
        if not 10.0 <= self.rate_hz <= 10000.0:
            raise ValueError(f"rate_hz: {self.rate_hz} outside [10, 10000]")
        if not 0 < self.telemetry_rate_hz <= self.rate_hz:
            raise ValueError("telemetry_rate_hz: must be > 0 and <= rate_hz")
        require_positive(self, "catch_up_s")


@dataclass
class AMTConfig:
    """AMT parameters (:mod:`robot_site.mapping.amt` gives the reasons for the defaults)."""

    mapping: str = "amt"
    scale_fine: float = 0.8
    scale_coarse: float = 1.25
    scale_neutral: float = 1.25
    rot_scale_fine: float = 0.7
    rot_scale_coarse: float = 1.25
    rot_scale_neutral: float = 1.25
    distance_near_m: float = 0.13
    distance_far_m: float = 0.20
    v_min_m_s: float = 0.01
    v_max_m_s: float = 2.0
    v_min_depth_m_s: float = 0.025
    w_min_rad_s: float = 0.15
    w_min_tilt_rad_s: float = 0.5
    w_max_rad_s: float = 10.0
    velocity_window: int = 6
    #: "all": the hand's full angular velocity; "vertical": only its component about the base z
    #: axis (tool yaw), for table-top pick-and-place where the tool stays vertical
    rotation_axes: str = "all"
    max_sample_gap_s: float = 0.15
    #: rotation console → robot base (3×3, rows), a proper rotation
    console_to_base: list[list[float]] = field(default_factory=lambda: [list(r) for r in CONSOLE_TO_BASE])

    def validate(self) -> None:
        if self.mapping not in MAPPINGS:
            raise ValueError(f"mapping: expected one of {MAPPINGS}, got {self.mapping!r}")
        require_positive(self, "scale_fine", "scale_coarse", "scale_neutral", "rot_scale_fine", "rot_scale_coarse",
                    "rot_scale_neutral", "v_max_m_s", "w_max_rad_s", "max_sample_gap_s")
        if not (self.scale_fine <= self.scale_coarse and self.rot_scale_fine <= self.rot_scale_coarse):
            raise ValueError("scale_fine must be <= scale_coarse (and rot_scale_fine <= rot_scale_coarse)")
        if self.rotation_axes not in ROTATION_AXES:
            raise ValueError(f"rotation_axes: expected one of {ROTATION_AXES}, got {self.rotation_axes!r}")
        if not 2 <= self.velocity_window <= 30:
            raise ValueError(f"velocity_window: expected 2..30 samples, got {self.velocity_window}")
        if not 0 <= self.distance_near_m < self.distance_far_m:
            raise ValueError("distance_near_m must be >= 0 and < distance_far_m")
        if not all(0 <= lo < hi for lo, hi in ((self.v_min_m_s, self.v_max_m_s), (self.v_min_depth_m_s, self.v_max_m_s),
                                               (self.w_min_rad_s, self.w_max_rad_s),
                                               (self.w_min_tilt_rad_s, self.w_max_rad_s))):
            raise ValueError("thresholds: need 0 <= v_min, v_min_depth < v_max and 0 <= w_min, w_min_tilt < w_max")
        R = np.asarray(self.console_to_base, float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("console_to_base: expected a 3×3 rotation matrix (orthonormal, det +1)")


@dataclass
class IKConfig:
    """Damped-least-squares IK parameters."""

    #: pose-error feedback gain k_p (1/s): the TCP closes a pose error with time constant 1/k_p
    gain_1_s: float = 5.0
    #: largest damping λ_max (m, for the linear rows), reached at a singularity
    damping_max: float = 0.1
    #: manipulability w₀ below which damping starts (m³ for a 6-DOF arm). The shipped arms have
    #: w ≈ 0.01–0.08 in their work cells and w = 0 at wrist or elbow singularities; 0.02 keeps a
    #: straight TCP line through the PUMA's wrist singularity below a third of its joint speeds
    manipulability_threshold: float = 0.02
    #: joint-limit margin (deg): inside it, motion toward the limit is weighted down
    joint_margin_deg: float = 5.0
    #: the pose error the IK acts on is at most this long (m, rad): a goal further away is aimed
    #: at through the point on the way (the linearisation J⁺e holds locally)
    max_error_m: float = 0.05
    max_error_rad: float = 0.35

    def validate(self) -> None:
        require_positive(self, "gain_1_s", "damping_max", "manipulability_threshold", "joint_margin_deg", "max_error_m",
                         "max_error_rad")


@dataclass
class LinkConfig:
    """Dropout detection and sample admission."""

    timeout_s: float = 0.150
    resume_samples: int = 3
    max_age_s: float = 0.5
    max_future_s: float = 0.1
    restart_after_s: float = 1.0

    def validate(self) -> None:
        require_positive(self, "timeout_s", "max_age_s", "max_future_s", "restart_after_s")
        if self.resume_samples < 1:
            raise ValueError("resume_samples: must be >= 1")


@dataclass
class EECameraConfig:
    """EE camera: where it is, its intrinsics, the marker it looks for, how often it is read."""

    #: ``"sim"`` (render from the world) or ``"video"`` (``cv2.VideoCapture(device)``)
    source: str = "sim"
    device: str = "0"
    rate_hz: float = 50.0
    width_px: int = 160
    height_px: int = 120
    fx_px: float = 100.0
    fy_px: float = 100.0
    marker_size_m: float = 0.05
    min_marker_area_px: float = 16.0
    mount_xyz_m: tuple[float, float, float] = (0.03, 0.0, -0.15)
    mount_rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def validate(self) -> None:
        require_choice("source", self.source, CAMERA_SOURCES)
        require_positive(self, "rate_hz", "width_px", "height_px", "fx_px", "fy_px", "marker_size_m",
                         "min_marker_area_px")


@dataclass
class StreamConfig:
    """The camera stream to the operator (``[stream]`` in site.toml)."""

    enabled: bool = True
    max_fps: float = MAX_STREAM_FPS
    width_px: int = 320
    height_px: int = 240
    max_bitrate_mbit_s: float = 2.0
    quality_max: int = 80
    quality_min: int = 20

    def validate(self) -> None:
        if not 0 < self.max_fps <= MAX_STREAM_FPS:
            raise ValueError(f"max_fps: {self.max_fps} outside (0, {MAX_STREAM_FPS:g}]")
        if not (16 <= self.width_px <= 4096 and 16 <= self.height_px <= 4096):
            raise ValueError("width_px, height_px: expected 16..4096 pixels")
        if not self.max_bitrate_mbit_s > 0:
            raise ValueError(f"max_bitrate_mbit_s: {self.max_bitrate_mbit_s} must be > 0")
        if not 1 <= self.quality_min <= self.quality_max <= 100:
            raise ValueError("quality_min, quality_max: expected 1 ≤ quality_min ≤ quality_max ≤ 100")


@dataclass
class ObstacleConfig:
    """A fixed obstacle of the cell (``[[safety.obstacle]]``), in the robot base frame: a ``box``
    of full edge lengths ``size_m`` or a ``cylinder`` of ``radius_m`` and ``length_m`` along its
    own z, centred at ``xyz_m`` and turned by fixed-axis roll-pitch-yaw ``rpy_deg``."""

    name: str = "obstacle"
    shape: str = "box"
    size_m: tuple[float, float, float] = (0.1, 0.1, 0.1)
    radius_m: float = 0.05
    length_m: float = 0.1
    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def validate(self) -> None:
        if self.shape not in OBSTACLE_SHAPES:
            raise ValueError(f"obstacle '{self.name}': shape expected one of {', '.join(OBSTACLE_SHAPES)}, "
                             f"got {self.shape!r}")
        if len(self.size_m) != 3 or not all(s > 0 for s in self.size_m):
            raise ValueError(f"obstacle '{self.name}': size_m expected [x, y, z] > 0 in metres")
        require_positive(self, "radius_m", "length_m")
        for key in ("xyz_m", "rpy_deg"):
            if len(getattr(self, key)) != 3 or not np.all(np.isfinite(getattr(self, key))):
                raise ValueError(f"obstacle '{self.name}': {key} expected three finite numbers")


@dataclass
class SafetyConfig:
    """What keeps a real arm off itself and its cell (``[safety]``; :mod:`robot_site.safety.collision`,
    :mod:`robot_site.safety.motion_safety`). Margins in the manner of MoveIt Servo's safety parameters.

    Collision avoidance, a velocity damper (Faverjon & Tournassoud 1987): within
    ``slowdown_margin_m`` beyond a pair's stop margin, the speed at which the pair closes is
    limited so that it reaches zero at the stop margin; motion along or away stays free."""

    #: check and avoid collisions (off: the benchmark's comparison; never on a real arm)
    collision: bool = True
    #: link against link of the arm: stop this far apart (m; MoveIt Servo's
    #: self_collision_proximity_threshold, 1 cm)
    self_stop_margin_m: float = 0.01
    #: the arm against the table and the obstacles (m; MoveIt Servo's scene_collision_proximity_threshold, 2 cm)
    scene_stop_margin_m: float = 0.02
    #: the tool (gripper, held object) against the table (m): the tool must reach what lies on the
    #: table, and a held object is set down on it, so only the fingers' own clearance is kept
    tool_table_stop_margin_m: float = 0.003
    #: the damper acts this far beyond a pair's stop margin (m): room to brake from the arm's speed
    slowdown_margin_m: float = 0.10
    #: the fastest a held object may meet the table it is set down on (m/s): the one contact
    #: allowed; the descent slows to it over the last centimetres (:mod:`robot_site.safety.set_down`)
    set_down_speed_m_s: float = 0.02
    #: radius of the capsules round a DH arm's links (m; a URDF has its own collision geometry)
    link_radius_m: float = 0.05
    #: the tool's bounding box on the TCP frame (m): full edge lengths, and its centre's offset
    #: (the simulated gripper: palm 55–75 mm behind the TCP, open fingers 130 mm apart, tips 5 mm past it)
    tool_box_m: tuple[float, float, float] = (0.04, 0.15, 0.08)
    tool_box_offset_m: tuple[float, float, float] = (0.0, 0.0, -0.035)
    #: a held object's bounding box on the TCP frame while the gripper is closed (m; the simulated
    #: world's 180 × 90 × 50 mm block, grasped across its 90 mm)
    held_box_m: tuple[float, float, float] = (0.18, 0.09, 0.05)
    #: fixed obstacles of the cell besides the table
    obstacle: list[ObstacleConfig] = field(default_factory=list)
    #: singularity slow-down by the Jacobian's condition number: moving toward a singularity, the
    #: speed falls linearly from 1 at ``singularity_slowdown_condition`` to 0 at
    #: ``singularity_stop_condition`` (MoveIt Servo's lower_singularity_threshold 17 and
    #: hard_stop_singularity_threshold 30)
    singularity_slowdown_condition: float = 17.0
    singularity_stop_condition: float = 30.0
    #: the TCP's box in the base frame, [low, high] (m), applied to the desired pose; [] = the
    #: cell's region widened by ``WORKSPACE_MARGIN_M`` (x, y) and from the floor clearance to
    #: ``WORKSPACE_HEIGHT_M`` above the table (z)
    workspace_x_m: tuple[float, ...] = ()
    workspace_y_m: tuple[float, ...] = ()
    workspace_z_m: tuple[float, ...] = ()

    def validate(self) -> None:
        require_positive(self, "self_stop_margin_m", "scene_stop_margin_m", "tool_table_stop_margin_m",
                         "slowdown_margin_m", "link_radius_m", "set_down_speed_m_s")
        for key in ("tool_box_m", "held_box_m"):
            if len(getattr(self, key)) != 3 or not all(s > 0 for s in getattr(self, key)):
                raise ValueError(f"{key}: expected [x, y, z] > 0 in metres")
        if len(self.tool_box_offset_m) != 3:
            raise ValueError("tool_box_offset_m: expected [x, y, z] in metres")
        if not 1.0 < self.singularity_slowdown_condition < self.singularity_stop_condition:
            raise ValueError("singularity_slowdown_condition, singularity_stop_condition: expected "
                             "1 < slowdown < stop")
        for key in ("workspace_x_m", "workspace_y_m", "workspace_z_m"):
            box = getattr(self, key)
            if box and (len(box) != 2 or not box[0] < box[1]):
                raise ValueError(f"{key}: expected [low, high] with low < high (m), or [] for the default")
        names = [o.name for o in self.obstacle]
        if len(set(names)) != len(names):
            raise ValueError("obstacle: names must be unique")
        for obstacle in self.obstacle:
            obstacle.validate()


@dataclass
class SiteConfig:
    """Everything the robot site reads from ``site.toml`` (see ``deploy/site.toml``)."""

    robot: RobotConfig = field(default_factory=RobotConfig)
    driver: DriverConfig = field(default_factory=DriverConfig)
    control: ControlConfig = field(default_factory=ControlConfig)
    amt: AMTConfig = field(default_factory=AMTConfig)
    ik: IKConfig = field(default_factory=IKConfig)
    link: LinkConfig = field(default_factory=LinkConfig)
    camera: EECameraConfig = field(default_factory=EECameraConfig)
    stream: StreamConfig = field(default_factory=StreamConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)

    #: sections that moved: a file that still has one is refused with where it went
    #: (:func:`shared.config.from_dict`)
    moved: ClassVar[dict[str, str]] = {"world": "driver.world"}
