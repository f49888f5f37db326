"""Helpers for the robot-site tests: hand samples and a controller rig in simulated time."""

from __future__ import annotations

import threading
import time
import numpy as np

from robot_site.config import SiteConfig
from robot_site.control.controller import SiteController
from robot_site.site import open_site
from shared import keys, messages
from shared.messages import HandSample

T0 = 1_700_000_000.0  # simulated wall-clock start (UNIX s)

def hand_sample(seq: int, t: float, position=(0.0, 0.0, 0.8), orientation=(1.0, 0.0, 0.0, 0.0),
                tracking: bool = True, grip_closed: bool = False) -> HandSample:
    """A HandSample captured at ``t`` with the palm at ``position`` (console frame, m)."""
    p = tuple(float(x) for x in position)
    return HandSample(seq=seq, t=t, t_capture=t, frame=seq, tracking=tracking, position_m=p,
                      orientation_wxyz=tuple(orientation), grip_closed=grip_closed, aperture_m=0.05,
                      markers_m=(p, p, p))


class Rig:
    """Model, world, sim driver, EE camera and controller, stepped at the control rate."""

    def __init__(self, robot: str = "grb3016", mapping: str = "direct", seed: int = 0, camera: bool = True,
                 config: SiteConfig | None = None):
        self.config = config or SiteConfig()
        self.config.robot.model, self.config.amt.mapping, self.config.driver.world.seed = robot, mapping, seed
        site = open_site(self.config)
        self.site = site
        self.model, self.driver, self.world = site.model, site.driver, site.world
        self.controller = SiteController(self.config, self.model, self.driver, site.camera if camera else None)
        self.dt = 1.0 / self.config.control.rate_hz
        self.now = T0
        self.seq = 0
        self.cycles = 0
        self.R_bc = np.asarray(self.config.amt.console_to_base)

    def ee(self) -> np.ndarray:
        """Measured TCP pose (4×4)."""
        return self.model.fk(self.driver.q).copy()

    def step(self, sample: HandSample | None = None, **kw):
        self.now += self.dt
        self.cycles += 1
        return self.controller.step(self.now, sample, **kw)

    def sample(self, position, **kw) -> HandSample:
        """A sample captured at the time of the next cycle (the next ``step``)."""
        self.seq += 1
        return hand_sample(self.seq, self.now + self.dt, position, **kw)

    def run(self, duration_s: float, path=None, rate_hz: float = 30.0, record: bool = False, **step_kw):
        """Step ``duration_s``; ``path(t_rel) -> position`` (None: no samples) is sampled at
        ``rate_hz``. Returns the TCP position of every cycle when ``record``."""
        out = []
        start = next_sample = self.now + self.dt
        for _ in range(int(round(duration_s / self.dt))):
            s = None
            if path is not None and self.now + self.dt >= next_sample - 1e-9:
                s = self.sample(path(self.now + self.dt - start))
                next_sample += 1.0 / rate_hz
            self.step(s, **step_kw)
            if record:
                out.append(self.ee()[:3, 3])
        return np.array(out)


class StateLog:
    """RobotState telemetry received over Zenoh, with the receive time."""

    def __init__(self, zs, robot: str):
        self.states: list[messages.RobotState] = []
        self.lock = threading.Lock()
        self.sub = zs.declare_subscriber(keys.state(robot), self._on_state)

    def _on_state(self, sample) -> None:
        msg = messages.decode(sample.payload.to_bytes(), messages.RobotState)
        with self.lock:
            self.states.append(msg)

    def wait_for(self, predicate, timeout_s: float) -> messages.RobotState | None:
        deadline = time.monotonic() + timeout_s
        seen = 0
        while time.monotonic() < deadline:
            with self.lock:
                new = self.states[seen:]
            for s in new:
                if predicate(s):
                    return s
            seen += len(new)
            time.sleep(0.01)
        return None

    def between(self, t0: float, t1: float) -> list[messages.RobotState]:
        with self.lock:
            return [s for s in self.states if t0 <= s.t <= t1]


URDF_ARM = """<robot name="urdf_arm">
  <link name="base"><visual><geometry><mesh filename="package://not_shipped/base.stl"/></geometry></visual></link>
  <link name="l1"/>
  <link name="l2"><visual><origin xyz="0.175 0 0" rpy="0 1.5708 0"/><geometry><cylinder radius="0.03" length="0.35"/></geometry></visual></link>
  <link name="l3"><visual><origin xyz="0.15 0 0"/><geometry><box size="0.3 0.05 0.05"/></geometry></visual>
    <visual><origin xyz="0.3 0 0"/><geometry><sphere radius="0.035"/></geometry></visual></link>
  <link name="l4"/><link name="l5"/>
  <link name="flange"/>
  <joint name="yaw" type="revolute"><parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="shoulder" type="revolute"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="elbow" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.35 0 0" rpy="0 0 0"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="tilt" type="revolute"><parent link="l3"/><child link="l4"/>
    <origin xyz="0.3 0 0" rpy="0.2 0 0"/><axis xyz="0 0.6 0.8"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="roll" type="revolute"><parent link="l4"/><child link="l5"/>
    <origin xyz="0.05 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="flange_fixed" type="fixed"><parent link="l5"/><child link="flange"/>
    <origin xyz="0.05 0 0" rpy="0 1.5708 0"/></joint>
</robot>
"""

URDF_ARM_LIMITS = """name = "urdf_arm"
description = "a 5-joint URDF test arm (one joint axis not along x, y or z)"
flange_frame = "flange"
home_q_deg = [0.0, 30.0, 60.0, 0.0, 0.0]
[tool]
xyz_m = [0.0, 0.0, 0.1]
[cell]
table_z_m = -0.45
region_x_m = [0.3, 0.45]
region_y_m = [-0.2, 0.2]
""" + "".join(f"""[[joint]]
name = "{name}"
q_min_deg = -150.0
q_max_deg = 150.0
dq_max_deg_s = 90.0
ddq_max_deg_s2 = 300.0
dddq_max_deg_s3 = 3000.0
""" for name in ("yaw", "shoulder", "elbow", "tilt", "roll"))


def write_urdf_arm(directory) -> tuple:
    """The URDF test arm and its limits file in ``directory``: (urdf path, limits path)."""
    from pathlib import Path

    urdf, limits = Path(directory) / "urdf_arm.urdf", Path(directory) / "urdf_arm.toml"
    urdf.write_text(URDF_ARM)
    limits.write_text(URDF_ARM_LIMITS)
    return urdf, limits
