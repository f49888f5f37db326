"""URDF arms as they come (the UR5 and the Panda of ``example-robot-data``): limits from the URDF
(read here independently, with ElementTree), default acceleration and jerk, TCP frame, locked
fingers, placed home and cell, robot-file overrides and errors."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from experiment.live import Telemetry
from experiment.processes import Process
from robot_site.config import IKConfig
from robot_site.kinematics.ik import DampedLeastSquaresIK, pose_error
from robot_site.kinematics.loader import DEFAULT_ACCEL_TIME_S, DEFAULT_JERK_TIME_S, load_robot
from robot_site.kinematics.workspace import HOME_HEIGHT_M
from shared import session
from shared.config import ConfigError
from shared.geometry import rpy_matrix
from experiment.arms import EXAMPLE_URDFS, example_urdf

ARMS = {"ur5_robot.urdf": ("tool0", 6), "panda.urdf": ("panda_hand_tcp", 7)}


def urdf_limits(path) -> dict[str, tuple[float, float, float]]:
    """(lower, upper, velocity) of every limited joint, straight from the XML."""
    out = {}
    for joint in ET.parse(path).getroot().iter("joint"):
        limit = joint.find("limit")
        if limit is not None:
            out[joint.get("name")] = tuple(float(limit.get(k)) for k in ("lower", "upper", "velocity"))
    return out


@pytest.fixture(scope="module", params=list(EXAMPLE_URDFS))
def arm(request):
    path = example_urdf(request.param)
    return request.param, path, load_robot(path)


def test_limits_tcp_and_joints_come_from_the_urdf(arm):
    name, path, model = arm
    tcp_frame, n = ARMS[name]
    assert model.n == n and model.spec.flange_frame == tcp_frame
    limits = urdf_limits(path)
    lo, hi, vel = np.array([limits[j] for j in model.joint_names]).T
    np.testing.assert_allclose(model.q_min, lo, rtol=1e-12)
    np.testing.assert_allclose(model.q_max, hi, rtol=1e-12)
    np.testing.assert_allclose(model.dq_max, vel, rtol=1e-12)
    np.testing.assert_allclose(model.ddq_max, vel / DEFAULT_ACCEL_TIME_S, rtol=1e-12)
    np.testing.assert_allclose(model.dddq_max, vel / DEFAULT_ACCEL_TIME_S / DEFAULT_JERK_TIME_S, rtol=1e-12)
    assert not any("finger" in j for j in model.joint_names)  # the Panda's fingers are not arm joints
    # the TCP is the frame itself (no offset): Pinocchio's own frame placement
    import pinocchio as pin

    full = pin.buildModelFromUrdf(str(path))
    q_full = np.clip(pin.neutral(full), full.lowerPositionLimit, full.upperPositionLimit)
    for jname, q in zip(model.joint_names, model.q_home):
        q_full[full.joints[full.getJointId(jname)].idx_q] = q
    data = full.createData()
    pin.framesForwardKinematics(full, data, q_full)
    np.testing.assert_allclose(model.fk(model.q_home), data.oMf[full.getFrameId(tcp_frame)].homogeneous, atol=1e-9)


def test_home_is_tool_down_above_the_middle_of_a_reachable_cell(arm):
    _, _, model = arm
    cell = model.cell
    home = model.fk(model.q_home)
    middle = (np.mean(cell.region_x_m), np.mean(cell.region_y_m), cell.table_z_m + HOME_HEIGHT_M)
    np.testing.assert_allclose(home[:3, 3], middle, atol=1e-6)
    assert home[2, 2] == pytest.approx(-1.0, abs=1e-6)  # tool z straight down
    assert model.within_limits(model.q_home)
    # the site's own damped IK reaches every corner of the cell from home, tool down, turned ±90°
    ik = DampedLeastSquaresIK(model, IKConfig())
    for x in cell.region_x_m:
        for y in cell.region_y_m:
            for yaw in (-np.pi / 2, np.pi / 2):
                T = home.copy()
                T[:3, :3] = rpy_matrix(0, 0, yaw) @ home[:3, :3]
                T[:3, 3] = (x, y, cell.table_z_m + 0.025)
                q = model.q_home.copy()
                for _ in range(600):
                    q = q + ik.solve(q, model.fk(q), T).dq_rad_s * 0.02
                assert np.linalg.norm(pose_error(model.fk(q), T)) < 1e-5, (x, y, yaw)
                assert model.within_limits(q)


def test_tcp_frame_offset_and_a_limits_file_override(tmp_path):
    path = example_urdf("ur5_robot.urdf")
    plain = load_robot(path)
    moved = load_robot(path, tcp_frame="wrist_3_link", tcp_offset_m=(0.0, 0.0, 0.1))
    assert moved.spec.flange_frame == "wrist_3_link"
    q = plain.q_home
    np.testing.assert_allclose(moved.flange_pose(q) @ [0, 0, 0.1, 1], moved.fk(q)[:, 3], atol=1e-12)
    limits = tmp_path / "ur5.toml"
    limits.write_text('home_q_deg = [0, -90, 90, -90, -90, 0]\n'
                      '[[joint]]\nname = "elbow_joint"\nq_min_deg = -150.0\ndq_max_deg_s = 90.0\n'
                      '[cell]\ntable_z_m = -0.05\nregion_x_m = [0.3, 0.5]\nregion_y_m = [-0.2, 0.2]\n')
    over = load_robot(path, limits)
    k = over.joint_names.index("elbow_joint")
    assert over.q_min[k] == pytest.approx(math.radians(-150)) and over.dq_max[k] == pytest.approx(math.radians(90))
    assert over.q_max[k] == plain.q_max[k] and over.ddq_max[k] == plain.ddq_max[k]  # the rest from the URDF
    np.testing.assert_array_equal(np.delete(over.dq_max, k), np.delete(plain.dq_max, k))
    np.testing.assert_allclose(over.q_home, np.radians([0, -90, 90, -90, -90, 0]))
    assert over.cell.table_z_m == -0.05 and over.cell.region_x_m == (0.3, 0.5)
    # a [cell] without home_q_deg: home is solved above that cell's middle
    limits.write_text('[cell]\ntable_z_m = -0.05\nregion_x_m = [0.3, 0.5]\nregion_y_m = [-0.2, 0.2]\n')
    solved = load_robot(path, limits)
    np.testing.assert_allclose(solved.fk(solved.q_home)[:3, 3], (0.4, 0.0, 0.2), atol=1e-6)


@pytest.mark.parametrize("toml, kwargs, message", [
    ('[[joint]]\nname = "finger"\n', {}, "not an arm joint of the URDF"),
    ('[[joint]]\nname = "elbow_joint"\ndq_max_deg_s = -1.0\n', {}, "dq_max_deg_s must be > 0"),
    ('home_q_deg = [0, 0]\n', {}, "home_q_deg: expected 6 values"),
    ("", {"tcp_frame": "nosuch"}, "no link 'nosuch'"),
    ("", {"tcp_frame": "base"}, "no revolute joint between the root and 'base'"),
])
def test_bad_urdf_settings_are_refused_with_a_clear_error(tmp_path, toml, kwargs, message):
    limits = tmp_path / "limits.toml"
    limits.write_text(toml)
    with pytest.raises(ConfigError, match=message):
        load_robot(example_urdf("ur5_robot.urdf"), limits if toml else None, **kwargs)


def test_bad_urdf_files_are_refused(tmp_path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='a'/><link")
    with pytest.raises(ConfigError, match="not a usable URDF"):
        load_robot(bad)
    bad.write_text("<robot name='r'><link name='a'/><link name='b'/><joint name='j' type='continuous'>"
                   "<parent link='a'/><child link='b'/><axis xyz='0 0 1'/></joint></robot>")
    with pytest.raises(ConfigError, match="joint 'j' is continuous"):
        load_robot(bad, tcp_frame="b")
    with pytest.raises(ConfigError, match="apply to a .urdf model only"):
        load_robot("grb3016", tcp_frame="tool0")


# -- hmi-site on a URDF through a real router ---------------------------------------------------
PUBLISHER = Path(__file__).resolve().parents[1] / "tools" / "hand_path_publisher.py"
RADIUS_M, PERIOD_S = 0.05, 4.0


@pytest.mark.slow
@pytest.mark.parametrize("urdf, world", [("ur5_robot.urdf", "kinematic"), ("panda.urdf", "kinematic"),
                                         ("ur5_robot.urdf", "mujoco")])
def test_site_on_a_urdf_tracks_a_streamed_hand_within_the_urdf_limits(urdf, world, router_endpoint, tmp_path):
    """``hmi-site --model FILE.urdf`` (no limits file) follows a circular hand path streamed over
    a real router (direct mapping: the TCP draws the hand's 0.1 m circle), and every joint
    position and velocity in its telemetry is within the URDF's limits; also with the arm in
    MuJoCo (``--world mujoco``: telemetry of the servoed, measured joints)."""
    path = example_urdf(urdf)
    robot = EXAMPLE_URDFS[urdf]
    jsonl = tmp_path / "site.jsonl"
    site = Process("hmi-site", ["--connect", router_endpoint, "--robot", robot, "--model", str(path),
                                "--mapping", "direct", "--world", world, "--jsonl", str(jsonl),
                                "--duration", "60"],
                   log_file=tmp_path / "site.log")
    zs = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    telemetry = Telemetry(zs, robot)
    publisher = None
    try:
        site.start()
        assert telemetry.wait_for(lambda s: True, 60.0, start=0) is not None, (tmp_path / "site.log").read_text()
        publisher = subprocess.Popen([sys.executable, str(PUBLISHER), "--connect", router_endpoint, "--robot", robot,
                                      "--radius-m", str(RADIUS_M), "--period-s", str(PERIOD_S)],
                                     stdout=subprocess.PIPE, text=True, start_new_session=True)
        assert json.loads(publisher.stdout.readline()) == {"ready": True}
        tracking = telemetry.wait_for(lambda s: s.mode == "TRACK", 10.0)
        assert tracking is not None, (tmp_path / "site.log").read_text()[-2000:]
        # one whole turn, after half a turn to get going
        t0 = tracking.t + PERIOD_S / 2
        assert telemetry.wait_for(lambda s: s.t > t0 + PERIOD_S, 3 * PERIOD_S) is not None
        turn = telemetry.between(t0, t0 + PERIOD_S)
    finally:
        if publisher is not None:
            publisher.terminate()
            publisher.wait(10)
        rc = site.stop()
        telemetry.close()
        zs.close()
    assert rc == 0, (tmp_path / "site.log").read_text()[-2000:]
    # enough of the turn to measure it (a loaded machine skips cycles, and telemetry with them)
    assert len(turn) > 10 * PERIOD_S and all(s.mode == "TRACK" for s in turn)
    ee = np.array([s.ee_position_m for s in turn])
    extent = ee.max(axis=0) - ee.min(axis=0)
    # console x-y circle -> base x-y circle of the same size (direct mapping, scale 1)
    assert extent[:2] == pytest.approx([2 * RADIUS_M] * 2, abs=0.01), extent
    assert extent[2] < 0.005, extent
    records = [json.loads(line) for line in jsonl.read_text().splitlines()]
    limits = urdf_limits(path)
    names = load_robot(path).joint_names
    lo, hi, vel = np.array([limits[j] for j in names]).T
    q = np.array([r["state"]["q_rad"] for r in records])
    dq = np.array([r["state"]["dq_rad_s"] for r in records])
    assert np.all(q >= lo) and np.all(q <= hi) and np.all(np.abs(dq) <= vel * (1 + 1e-9))
    counters = records[-1]["counters"]
    assert counters["commands"] > 1000 and counters["violations"] == 0, counters
    print(f"{robot} ({world}): circle extent {np.round(extent * 1e3, 1).tolist()} mm over one turn; "
          f"{counters['commands']} commands, 0 violations, {counters['overruns']} overruns")
