"""The MuJoCo world: the arm built from the site's model, gravity, grasp by contact and friction,
release, the offscreen EE camera, the driver's limit checks, lock-step trials, and the site's
collision avoidance measured by MuJoCo's own distance query."""

from __future__ import annotations

import math
import os
import subprocess
import sys

import numpy as np
import pytest

from experiment import lockstep
from robot_site.config import EECameraConfig, SiteConfig
from robot_site.drivers.sim import MujocoDriver
from robot_site.kinematics.loader import load_robot
from robot_site.kinematics.workspace import solve_pose, tool_down
from robot_site.safety.collision import HELD, TABLE, TOOL, CollisionModel
from robot_site.worlds.base import BLOCK_SIZE_M, flat_pose
from robot_site.worlds.mjcf import link_geom
from robot_site.worlds.mujoco_world import MujocoWorld, open_camera
from shared.geometry import rpy_matrix
from shared.messages import SlowDown
from experiment.arms import example_urdf
from tests.support.site import Rig

DT = 0.002
HALF_HEIGHT = BLOCK_SIZE_M[2] / 2


class Arm:
    """The MuJoCo world's arm moved along straight TCP lines (quintic timing, IK every cycle)."""

    def __init__(self, robot: str = "grb3016", seed: int = 0):
        self.model = load_robot(robot)
        self.world = MujocoWorld(self.model, seed=seed)
        self.q = self.model.q_home.copy()
        self.closed = False
        self.table_z = self.model.cell.table_z_m

    def hold(self, duration_s: float) -> None:
        for _ in range(round(duration_s / DT)):
            self.world.drive(self.q, np.zeros(self.model.n), self.closed)

    def move(self, T_goal: np.ndarray, duration_s: float) -> None:
        T0 = self.model.fk(self.q).copy()
        R_rel = T_goal[:3, :3] @ T0[:3, :3].T
        yaw = math.atan2(R_rel[1, 0], R_rel[0, 0])
        n = round(duration_s / DT)
        for k in range(1, n + 1):
            u = k / n
            s = 10 * u**3 - 15 * u**4 + 6 * u**5
            T = T0.copy()
            T[:3, 3] += s * (T_goal[:3, 3] - T0[:3, 3])
            T[:3, :3] = rpy_matrix(0, 0, s * yaw) @ T0[:3, :3]
            q = solve_pose(self.model, self.q, T, iterations=20)
            assert q is not None, "IK failed along the line"
            self.world.drive(q, (q - self.q) / DT, self.closed)
            self.q = q

    def grasp_and_lift(self, block_xy, yaw: float, lift_m: float = 0.1) -> np.ndarray:
        """Place the block at rest, grasp it at mid-height, lift it; the block centre before."""
        self.world.place_block(flat_pose((*block_xy, self.table_z + HALF_HEIGHT), yaw))
        self.hold(0.3)
        b = self.world.block_pose[:3, 3].copy()
        self.move(tool_down(b + [0, 0, 0.1], yaw), 1.5)
        self.move(tool_down(b, yaw), 1.0)
        assert not self.world.grasped
        self.closed = True
        self.hold(0.5)
        assert self.world.grasped, "the claws closed on the block but do not hold it"
        self.move(tool_down(b + [0, 0, lift_m], yaw), 1.0)
        return b


@pytest.fixture
def arm():
    return Arm()


def test_the_arm_is_the_site_model(arm):
    """MuJoCo's TCP is the site model's at any posture, for the DH arms and the URDF ones."""
    for robot in ("grb3016", "puma560", example_urdf("ur5_robot.urdf"), example_urdf("panda.urdf")):
        model = load_robot(robot)
        world = MujocoWorld(model, seed=1)
        rng = np.random.default_rng(0)
        for _ in range(5):
            q = rng.uniform(model.q_min, model.q_max)
            world.reset_arm(q)
            np.testing.assert_allclose(world.tcp_pose, model.fk(q), atol=1e-9)
            np.testing.assert_allclose(world.joints()[0], q, atol=1e-12)


def test_the_servo_follows_a_commanded_trajectory(arm):
    start = arm.model.fk(arm.q)[:3, 3].copy()
    arm.move(tool_down(start + [0.05, -0.1, -0.1]), 1.0)
    lag = np.abs(arm.world.joints()[0] - arm.q).max()
    arm.hold(0.2)
    assert lag < math.radians(0.5), math.degrees(lag)  # while moving
    np.testing.assert_allclose(arm.world.tcp_pose[:3, 3], start + [0.05, -0.1, -0.1], atol=1e-4)


def test_a_block_dropped_from_1_cm_rests_on_the_table_within_half_a_second(arm):
    arm.world.place_block(flat_pose((0.42, 0.15, arm.table_z + HALF_HEIGHT + 0.01), 0.3))
    arm.hold(0.5)
    assert arm.world.block_pose[2, 3] == pytest.approx(arm.table_z + HALF_HEIGHT, abs=5e-4)
    assert arm.world.block_speed_m_s() < 1e-3
    assert arm.world.block_pose[2, 2] == pytest.approx(1.0, abs=1e-4)  # flat


def test_grasp_lift_carry_and_release_leaves_the_block_where_it_was_released(arm):
    """Held by friction only: it rises with the claws, is carried 0.3 m, and opening the claws just
    above the table leaves it within 5 mm of the release point."""
    b = arm.grasp_and_lift((0.42, 0.15), yaw=0.3)
    assert arm.world.block_pose[2, 3] == pytest.approx(b[2] + 0.1, abs=0.003) and arm.world.grasped
    dest = b + [0.0, -0.3, 0.1]
    arm.move(tool_down(dest, 0.3), 2.0)
    assert arm.world.grasped
    np.testing.assert_allclose(arm.world.block_pose[:3, 3], arm.world.tcp_pose[:3, 3], atol=0.005)
    arm.move(tool_down(dest - [0, 0, 0.095], 0.3), 1.0)  # block bottom 5 mm above the table
    released = arm.world.tcp_pose[:3, 3].copy()
    arm.closed = False
    arm.hold(0.5)
    arm.move(tool_down(dest, 0.3), 1.0)
    block = arm.world.block_pose
    assert not arm.world.grasped
    assert np.linalg.norm(block[:2, 3] - released[:2]) < 0.005, (block[:2, 3], released[:2])
    assert block[2, 3] == pytest.approx(arm.table_z + HALF_HEIGHT, abs=5e-4) and block[2, 2] > 0.999


def test_opening_the_claws_while_lifted_drops_the_block(arm):
    arm.grasp_and_lift((0.42, 0.0), yaw=-0.5, lift_m=0.1)
    assert arm.world.block_pose[2, 3] > arm.table_z + HALF_HEIGHT + 0.09
    arm.closed = False
    arm.hold(1.0)
    assert not arm.world.grasped
    assert arm.world.block_pose[2, 3] < arm.table_z + HALF_HEIGHT + 0.002  # on the table again
    assert arm.world.block_speed_m_s() < 0.01


def test_the_offscreen_ee_camera_reads_the_marker_distance(arm):
    camera = open_camera(arm.world, EECameraConfig())
    assert camera is not None, "no offscreen GL here (MUJOCO_GL=egl)"
    w = arm.world
    yaw = math.atan2(w.block_pose[1, 0], w.block_pose[0, 0])
    top = w.block_pose[:3, 3] + [0, 0, HALF_HEIGHT + 0.001]  # the marker is 1 mm thick
    def put(T):
        q = solve_pose(arm.model, arm.q, T)
        assert q is not None, "pose not reachable"
        w.reset_arm(q)

    for height in (0.05, 0.15, 0.3):
        put(tool_down(top + [-0.03 * math.cos(yaw), -0.03 * math.sin(yaw), height], yaw))
        assert camera.distance(None) == pytest.approx(height + 0.15, rel=0.02), height
    put(tool_down(top + [0.0, -0.45, 0.1], yaw))
    assert camera.distance(None) is None  # out of view
    with pytest.raises(ValueError, match="finite"):
        w.reset_arm(arm.q + np.nan)
    camera.close()


def test_the_mujoco_driver_refuses_commands_beyond_the_limits(arm):
    driver = MujocoDriver(arm.model, arm.world)
    q = arm.model.q_home.copy()
    driver.command(q, np.zeros(arm.model.n), False)
    assert driver.fault() is None and driver.commands == 1
    jump = q.copy()
    jump[0] += 0.1  # 0.1 rad in 2 ms
    driver.command(jump, np.zeros(arm.model.n), False)
    assert driver.violations == 1 and "velocity" in driver.fault()
    np.testing.assert_allclose(driver.read_joints()[0], q, atol=1e-6)  # the arm stayed


@pytest.mark.slow
def test_a_lockstep_trial_completes_in_the_mujoco_world():
    """Seed 2 with AMT, within the kinematic world's tolerances (tests/process/test_experiment.py). The
    operator judges a grasp only once the claws look still (``SceneState.gripper_opening_m``):
    MuJoCo's fingers take about 0.1 s to close, and an operator who looked earlier saw "closed,
    nothing held", opened again and never completed (docs/worlds.md). One mapping: what this
    checks is the grasp and release in the physics; the mappings are compared in the kinematic
    world (tests/unit/test_site_task.py runs each)."""
    r = lockstep.run_trial("amt", seed=2, max_time_s=120.0, world="mujoco")
    assert r.completed, r.summary()
    assert r.error_x_mm < 3.0 and r.error_y_mm < 3.0 and r.error_rotation_deg < 1.5, r.summary()


@pytest.mark.parametrize("gl, says", [
    ("osmesa", "the EE camera uses the built-in renderer"),   # no OSMesa library here: no GL
    ("nonsense", "cannot load MuJoCo: invalid value for environment variable MUJOCO_GL"),
])
def test_without_gl_the_site_says_so(router_endpoint, gl, says):
    """Without offscreen GL the site logs it and renders the EE camera itself; a MUJOCO_GL that
    MuJoCo refuses is a configuration error (exit 2), not a crash."""
    argv = [sys.executable, "-c", "import sys; from robot_site.cli import main; sys.exit(main())",
            "--world", "mujoco", "--duration", "0.5", "--connect", router_endpoint]
    proc = subprocess.run(argv, env={**os.environ, "MUJOCO_GL": gl}, capture_output=True, text=True, timeout=120)
    assert says in proc.stderr, proc.stderr[-2000:]
    assert proc.returncode == (0 if gl == "osmesa" else 2), proc.stderr[-2000:]


#: MuJoCo's geoms of the collision model's objects that are not links (the tool: the gripper's)
MJ_GEOMS = {TABLE: ("table",), TOOL: ("palm", "pad_l", "pad_r")}
#: the scripted hand's speed (m/s, base frame) and how often MuJoCo's distances are measured (cycles)
HAND_SPEED_M_S = 0.25
MEASURE_EVERY = 4


class MujocoDistances:
    """MuJoCo's signed distance (``mj_geomDistance``, m) of every pair the site's collision model
    checks, with the held object's left out (nothing is held), the gripper's geoms for the tool."""

    def __init__(self, rig: Rig):
        self.world = rig.world
        mj = self.world.mj

        def geoms(name: str) -> list[int]:
            return [mj.geom(g).id for g in MJ_GEOMS.get(name, (link_geom(name),))]

        pairs = [p for p in CollisionModel(rig.model, rig.config.safety).pairs if HELD not in (p.a, p.b)]
        self.names = [p.name for p in pairs]
        self.ids = [[(a, b) for a in geoms(p.a) for b in geoms(p.b)] for p in pairs]

    def smallest(self, distmax_m: float = 0.2) -> tuple[float, str]:
        """The smallest distance now (m; ``distmax_m`` if none is nearer) and its pair."""
        world = self.world
        best = [min(world.geom_distance_m(a, b, distmax_m) for a, b in ids) for ids in self.ids]
        k = int(np.argmin(best))
        return best[k], self.names[k]


def _drive_at_the_table_and_the_base(robot: str, collision: bool, speed_m_s: float) -> dict:
    """From home, the hand (direct mapping) drives the TCP straight down to 5 cm below the table
    top, then level toward the base's axis, then back the same way, at ``speed_m_s`` (m/s). The
    workspace box is the whole reach and the floor clearance 5 cm below the table, so only the
    collision avoidance keeps the arm off. Returns MuJoCo's smallest distance (m) and its pair,
    the measurements with a contact (distance < 0), whether the damper acted and the site's
    smallest distance (m). With ``collision`` off the drive ends at its first contact."""
    config = SiteConfig()
    config.driver.world.kind = "mujoco"
    config.control.floor_clearance_m = -0.05
    config.safety.collision = collision
    config.safety.workspace_x_m = config.safety.workspace_y_m = (-2.0, 2.0)
    config.safety.workspace_z_m = (-2.0, 2.0)
    rig = Rig(robot, "direct", config=config, camera=False)
    distances = MujocoDistances(rig)
    p0 = rig.ee()[:3, 3].copy()
    legs = [np.array([0.0, 0.0, rig.model.cell.table_z_m - 0.05 - p0[2]]), np.array([-p0[0], -p0[1], 0.0])]
    legs += [-legs[1], -legs[0]]
    ends = np.cumsum([0.0, *(np.linalg.norm(leg) / speed_m_s for leg in legs)])
    start = np.cumsum([np.zeros(3), *legs], axis=0)
    hand0 = np.array([0.0, 0.0, 0.8])

    def hand(t: float) -> np.ndarray:
        k = min(int(np.searchsorted(ends, t, side="right")) - 1, len(legs) - 1)
        u = min((t - ends[k]) / (ends[k + 1] - ends[k]), 1.0)
        return hand0 + rig.R_bc.T @ (start[k] + u * legs[k])

    out = {"smallest_m": np.inf, "pair": "", "contacts": 0, "slowed": False, "site_smallest_m": np.inf}
    rig.run(0.2, lambda t: hand0)
    cycles = round((ends[-1] + 0.5) / rig.dt)
    first = rig.now + rig.dt
    for _ in range(0, cycles, MEASURE_EVERY):
        rig.run(MEASURE_EVERY * rig.dt, lambda t, t0=rig.now + rig.dt - first: hand(t0 + t))
        d, pair = distances.smallest()
        out["contacts"] += d < 0.0
        if d < out["smallest_m"]:
            out["smallest_m"], out["pair"] = d, pair
        out["slowed"] |= SlowDown.COLLISION in rig.controller.out.slowed
        if rig.controller.out.min_distance_m is not None:
            out["site_smallest_m"] = min(out["site_smallest_m"], rig.controller.out.min_distance_m)
        if not collision and out["contacts"]:
            break  # with the check off, a contact is all that is asked: the rest of the drive adds none
    assert rig.controller.mode != "ESTOP" and rig.driver.violations == 0
    return out


@pytest.mark.parametrize("robot, speed_m_s", [
    ("grb3016", HAND_SPEED_M_S), ("puma560", HAND_SPEED_M_S), (example_urdf("ur5_robot.urdf"), HAND_SPEED_M_S),
    (example_urdf("panda.urdf"), HAND_SPEED_M_S), ("grb3016", 0.15)],
    ids=["grb3016", "puma560", "ur5", "panda", "grb3016-slow"])
def test_collision_avoidance_keeps_the_arm_off_the_table_and_itself_in_mujoco(robot, speed_m_s):
    """MuJoCo finds no contact in any pair the site checks while the hand pushes the TCP into the
    table and the base, though the drive comes within 5 cm; with the check off it finds some."""
    on = _drive_at_the_table_and_the_base(robot, True, speed_m_s)
    assert on["contacts"] == 0, on
    assert on["slowed"] and on["smallest_m"] < 0.05, on  # the drive came near
    off = _drive_at_the_table_and_the_base(robot, False, speed_m_s)
    assert off["contacts"] > 0, off
