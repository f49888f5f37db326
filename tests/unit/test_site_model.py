"""Robot models: FK against an independent DH implementation and published PUMA 560 poses,
URDF loading, robot-file errors; differential IK: convergence, singularities, joint limits."""

from __future__ import annotations

import numpy as np
import pytest

from robot_site.config import IKConfig
from robot_site.kinematics.ik import DampedLeastSquaresIK, pose_error
from robot_site.kinematics.loader import ROBOTS_DIR, load_robot
from shared.config import ConfigError
from shared.geometry import rpy_matrix

# Corke's standard-DH PUMA 560 (a, alpha, d), written out independently of the TOML file.
PUMA_DH = [(0.0, np.pi / 2, 0.0), (0.4318, 0.0, 0.0), (0.0203, -np.pi / 2, 0.15005),
           (0.0, np.pi / 2, 0.4318), (0.0, -np.pi / 2, 0.0), (0.0, 0.0, 0.0)]


def numpy_dh_fk(dh, q):
    """Independent standard-DH chain: Π Rz(q) Tz(d) Tx(a) Rx(α), numpy only."""
    T = np.eye(4)
    for (a, alpha, d), qi in zip(dh, q):
        ct, st, ca, sa = np.cos(qi), np.sin(qi), np.cos(alpha), np.sin(alpha)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                          [0, sa, ca, d], [0, 0, 0, 1]])
    return T


@pytest.fixture(scope="module")
def puma():
    return load_robot("puma560")


@pytest.fixture(scope="module")
def grb():
    return load_robot("grb3016")


def test_puma_fk_matches_independent_dh(puma):
    rng = np.random.default_rng(0)
    for _ in range(50):
        q = rng.uniform(puma.q_min, puma.q_max)
        np.testing.assert_allclose(puma.flange_pose(q), numpy_dh_fk(PUMA_DH, q), atol=1e-12)
        tool = np.eye(4)
        tool[2, 3] = 0.12
        np.testing.assert_allclose(puma.fk(q), numpy_dh_fk(PUMA_DH, q) @ tool, atol=1e-12)


@pytest.mark.parametrize("q_deg, position, rotation", [
    ((0, 0, 0, 0, 0, 0), (0.4521, -0.1500, 0.4318), np.eye(3)),
    ((0, 90, -90, 0, 0, 0), (0.0203, -0.1500, 0.8636), np.eye(3)),
    ((0, 45, -180, 0, 45, 0), (0.5963, -0.1501, -0.0144), [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]),
])
def test_puma_published_poses(puma, q_deg, position, rotation):
    """Corke, Robotics Vision and Control: fkine(qz), fkine(qr), fkine(qn) (4 decimals)."""
    T = puma.flange_pose(np.radians(q_deg))
    np.testing.assert_allclose(T[:3, 3], position, atol=6e-5)
    np.testing.assert_allclose(T[:3, :3], rotation, atol=1e-4)


def test_grb3016_is_marked_nominal_and_its_file_says_so(grb):
    assert grb.nominal_estimate
    assert "NOMINAL ESTIMATE" in (ROBOTS_DIR / "grb3016.toml").read_text()
    assert not load_robot("puma560").nominal_estimate


def test_grb_fk_matches_independent_dh(grb):
    spec = grb.spec.joint
    dh = [(j.a_m, np.radians(j.alpha_deg), j.d_m) for j in spec]
    offsets = np.radians([j.theta_offset_deg for j in spec])
    q = np.radians([10, -20, 30, 40, -50, 60])
    np.testing.assert_allclose(grb.flange_pose(q), numpy_dh_fk(dh, q + offsets), atol=1e-12)


def test_jacobian_matches_finite_differences(grb):
    q = grb.q_home + 0.1
    J = grb.jacobian(q)
    T0, h = grb.fk(q).copy(), 1e-7
    for i in range(grb.n):
        dq = np.zeros(grb.n)
        dq[i] = h
        np.testing.assert_allclose(J[:, i], pose_error(T0, grb.fk(q + dq)) / h, atol=1e-5)


def _urdf_from_dh(dh) -> str:
    """A URDF of the PUMA written from its DH table: joint i+1 sits on link i at the DH transform."""
    links = "".join(f'<link name="l{i}"/>' for i in range(7))
    joints, origin = [], ("0 0 0", "0 0 0")
    for i, (a, alpha, d) in enumerate(dh):
        joints.append(f'<joint name="j{i + 1}" type="revolute"><parent link="l{i}"/><child link="l{i + 1}"/>'
                      f'<origin xyz="{origin[0]}" rpy="{origin[1]}"/><axis xyz="0 0 1"/>'
                      f'<limit lower="-3" upper="3" effort="1" velocity="1"/></joint>')
        # Tz(d) Tx(a) Rx(α) as a URDF origin (xyz then fixed-axis rpy)
        origin = (f"{a} 0 {d}", f"{alpha} 0 0")
    flange = (f'<link name="flange"/><joint name="flange_fixed" type="fixed"><parent link="l6"/>'
              f'<child link="flange"/><origin xyz="{origin[0]}" rpy="{origin[1]}"/></joint>')
    return f'<robot name="puma_urdf">{links}{"".join(joints)}{flange}</robot>'


def test_urdf_model_matches_dh_model(tmp_path, puma):
    urdf = tmp_path / "puma.urdf"
    urdf.write_text(_urdf_from_dh(PUMA_DH))
    limits = (ROBOTS_DIR / "puma560.toml").read_text()
    for j, name in enumerate(["waist", "shoulder", "elbow", "wrist_roll", "wrist_bend", "wrist_swivel"]):
        limits = limits.replace(f'name = "{name}"', f'name = "j{j + 1}"', 1)
    limits = limits.replace('nominal_estimate = false', 'nominal_estimate = false\nflange_frame = "flange"')
    (tmp_path / "limits.toml").write_text(limits)
    model = load_robot(urdf, tmp_path / "limits.toml")
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.uniform(puma.q_min, puma.q_max)
        np.testing.assert_allclose(model.fk(q), puma.fk(q), atol=1e-9)
        np.testing.assert_allclose(model.jacobian(q), puma.jacobian(q), atol=1e-9)


def test_bad_robot_files_are_refused_with_a_clear_error(tmp_path):
    with pytest.raises(ConfigError, match="unknown robot 'kuka'.*grb3016"):
        load_robot("kuka")
    text = (ROBOTS_DIR / "puma560.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("a_m = 0.4318\n", "", 1))
    with pytest.raises(ConfigError, match="joint 'shoulder': missing DH column.*a_m"):
        load_robot(bad)
    bad.write_text(text.replace("dq_max_deg_s = 120.0", "dq_max_deg_s = -1.0", 1))
    with pytest.raises(ConfigError, match="dq_max_deg_s must be > 0"):
        load_robot(bad)
    bad.write_text(text.replace("q_max_deg = 160.0", 'q_max_deg = "wide"', 1))
    with pytest.raises(ConfigError, match="q_max_deg"):
        load_robot(bad)
    with pytest.raises(ConfigError, match="no such URDF file"):
        load_robot(tmp_path / "arm.urdf")


# -- IK -------------------------------------------------------------------------------------
def _converge(model, ik, q, T_goal, steps=400, dt=0.02):
    for _ in range(steps):
        q = q + ik.solve(q, model.fk(q), T_goal).dq_rad_s * dt
    return q


@pytest.mark.parametrize("robot", ["puma560", "grb3016"])
def test_ik_converges_to_reachable_poses(robot):
    model = load_robot(robot)
    ik = DampedLeastSquaresIK(model, IKConfig())
    rng = np.random.default_rng(2)
    for _ in range(10):
        q_goal = model.q_home + rng.uniform(-0.4, 0.4, model.n)
        T_goal = model.fk(q_goal).copy()
        q = _converge(model, ik, q_goal + rng.uniform(-0.15, 0.15, model.n), T_goal)
        e = pose_error(model.fk(q), T_goal)
        assert np.linalg.norm(e[:3]) < 1e-6 and np.linalg.norm(e[3:]) < 1e-6


@pytest.mark.parametrize("robot", ["puma560", "grb3016"])
def test_cell_region_is_reachable_with_the_tool_down(robot):
    """Block and target are placed in the cell region: grasp poses at its corners are reachable."""
    model = load_robot(robot)
    ik = DampedLeastSquaresIK(model, IKConfig())
    home = model.fk(model.q_home)
    for x in model.cell.region_x_m:
        for y in model.cell.region_y_m:
            for yaw in (-np.pi / 2, np.pi / 2):
                T = home.copy()
                T[:3, :3] = rpy_matrix(0, 0, yaw) @ home[:3, :3]
                T[:3, 3] = (x, y, model.cell.table_z_m + 0.025)
                q = _converge(model, ik, model.q_home, T, steps=600)
                assert np.linalg.norm(pose_error(model.fk(q), T)) < 1e-5
                assert model.within_limits(q)


def _wrist_singular_path(model, ik, steps=500, dt=0.004):
    """A straight 14 cm TCP line at fixed orientation that takes the PUMA's wrist through q5 = 0
    with a small wrist roll (q4 = 5°), where an exact solution flips q4 and q6 by about 180°."""
    q = np.radians([0, 20, -170, 5, 10, -5])
    T_a = model.fk(q).copy()
    dp = np.array([0.1, 0.0, 0.1])
    v_ff = np.concatenate([dp / (steps * dt), np.zeros(3)])
    peak, q5_min = np.zeros(model.n), np.inf
    for k in range(1, steps + 1):
        T = T_a.copy()
        T[:3, 3] += dp * k / steps
        dq = ik.solve(q, model.fk(q), T, v_ff).dq_rad_s
        peak = np.maximum(peak, np.abs(dq))
        q = q + dq * dt
        q5_min = min(q5_min, abs(q[4]))
    return peak, q5_min


def test_wrist_singularity_gives_no_joint_velocity_spike(puma):
    damped = DampedLeastSquaresIK(puma, IKConfig())
    peak, q5_min = _wrist_singular_path(puma, damped)
    assert q5_min < np.radians(0.5), "the path must pass (almost) through the singularity"
    assert np.all(peak <= puma.dq_max), np.degrees(peak)
    # The same path without damping spikes beyond the limits: the test can fail.
    undamped = DampedLeastSquaresIK(puma, IKConfig(damping_max=1e-4))
    peak_undamped, _ = _wrist_singular_path(puma, undamped)
    assert np.any(peak_undamped > puma.dq_max), np.degrees(peak_undamped)


def test_joint_limit_weighting_stops_a_joint_at_its_limit(grb):
    """A TCP goal that would need q1 beyond its limit: q1 approaches its limit, never past it."""
    ik = DampedLeastSquaresIK(grb, IKConfig())
    q = grb.q_home.copy()
    q[0] = grb.q_max[0] - np.radians(8)
    T_goal = grb.fk(np.array([grb.q_max[0] + 0.3, *q[1:]])).copy()
    for _ in range(300):
        q = q + ik.solve(q, grb.fk(q), T_goal).dq_rad_s * 0.01
        assert q[0] <= grb.q_max[0] + 1e-9
    assert q[0] > grb.q_max[0] - np.radians(1.0)
