"""Simulated world (grasp, release, placement error, scene), EE camera distance, trajectory limits."""

from __future__ import annotations

import math

import numpy as np
import pytest

from robot_site.camera.ee_camera import SimulatedEECamera, TargetDistanceDetector
from robot_site.config import EECameraConfig
from robot_site.kinematics.loader import load_robot
from robot_site.motion.limits import LimitGuard
from robot_site.motion.trajectory import GUARD_RTOL, VelocityTrajectory
from robot_site.worlds.base import BLOCK_SIZE_M, placement_error
from robot_site.worlds.kinematic import KinematicWorld
from shared.geometry import rpy_matrix
from shared.messages import SceneState, decode
from experiment.arms import example_urdf


@pytest.fixture(scope="module")
def grb():
    return load_robot("grb3016")


def _tcp(position, yaw=0.0):
    """TCP pose with the tool pointing down, claws closing along Rz(yaw)·(0, -1, 0)."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(0, 0, yaw) @ rpy_matrix(math.pi, 0, 0)
    T[:3, 3] = position
    return T


def _block_yaw(world):
    return math.atan2(world.block_pose[1, 0], world.block_pose[0, 0])


def test_world_is_seeded_inside_the_cell(grb):
    worlds = [KinematicWorld(grb.cell, seed=s) for s in range(20)]
    for w in worlds:
        for p in (w.block_pose[:3, 3], w.target_pose[:3, 3]):
            assert grb.cell.region_x_m[0] <= p[0] <= grb.cell.region_x_m[1]
            assert grb.cell.region_y_m[0] <= p[1] <= grb.cell.region_y_m[1]
        assert np.hypot(*(w.block_pose[:2, 3] - w.target_pose[:2, 3])) >= 0.22
        assert w.block_pose[2, 3] == pytest.approx(grb.cell.table_z_m + BLOCK_SIZE_M[2] / 2)
    np.testing.assert_array_equal(KinematicWorld(grb.cell, seed=3).block_pose, worlds[3].block_pose)
    assert len({round(w.block_pose[0, 3], 6) for w in worlds}) == 20


def test_grasp_carry_and_release(grb):
    w = KinematicWorld(grb.cell, seed=4)
    block = w.block_pose[:3, 3].copy()
    yaw = _block_yaw(w)
    w.update(_tcp(block + [0, 0, 0.2], yaw), False)
    w.update(_tcp(block + [0, 0, 0.2], yaw), True)  # closed in the air: nothing
    assert not w.grasped
    w.update(_tcp(block, yaw), False)
    w.update(_tcp(block, yaw), True)
    assert w.grasped
    # carry: the block moves rigidly with the TCP, then drops keeping x, y and yaw
    dest = w.target_pose[:3, 3] + [0.003, -0.002, 0.04]
    w.update(_tcp(dest, yaw + 0.3), True)
    np.testing.assert_allclose(w.block_pose[:3, 3], dest, atol=1e-12)
    w.update(_tcp(dest, yaw + 0.3), False)
    assert not w.grasped
    np.testing.assert_allclose(w.block_pose[:3, 3], [dest[0], dest[1], grb.cell.table_z_m + 0.025], atol=1e-12)
    assert _block_yaw(w) == pytest.approx(math.remainder(yaw + 0.3, 2 * math.pi))
    w.update(_tcp(dest + [0, 0, 0.1], yaw), False)  # the released block stays
    np.testing.assert_allclose(w.block_pose[:2, 3], dest[:2])


@pytest.mark.parametrize("offset, yaw_error_deg, tilt_deg, grasps", [
    ((0.0, 0.0, 0.0), 0.0, 0.0, True),
    ((0.025, 0.015, -0.015), 12.0, 15.0, True),   # inside every tolerance
    ((0.0, 0.0, 0.0), 180.0, 0.0, True),          # claws either way round
    ((0.04, 0.0, 0.0), 0.0, 0.0, False),          # too far along the block
    ((0.0, 0.03, 0.0), 0.0, 0.0, False),          # a claw would land on the block
    ((0.0, 0.0, 0.03), 0.0, 0.0, False),          # claws not down the sides
    ((0.0, 0.0, 0.0), 30.0, 0.0, False),          # claws across the long side
    ((0.0, 0.0, 0.0), 0.0, 30.0, False),          # tool tilted
])
def test_grasp_tolerances(grb, offset, yaw_error_deg, tilt_deg, grasps):
    w = KinematicWorld(grb.cell, seed=1)
    yaw = _block_yaw(w)
    T = _tcp(w.block_pose[:3, 3] + w.block_pose[:3, :3] @ offset, yaw + math.radians(yaw_error_deg))
    T[:3, :3] = T[:3, :3] @ rpy_matrix(math.radians(tilt_deg), 0, 0)
    w.update(T, False)
    w.update(T, True)
    assert w.grasped == grasps


def test_placement_error_per_target_axis_and_edge_angle():
    def scene(block_xy, block_yaw, target_yaw):
        return SceneState(seq=0, t=1.0, ee_position_m=(0, 0, 0.3), ee_orientation_wxyz=(1, 0, 0, 0),
                          gripper_closed=False, grasped=False, block_position_m=(*block_xy, 0.025),
                          block_yaw_rad=block_yaw, block_size_m=BLOCK_SIZE_M, target_position_m=(0.4, 0.1, 0.0),
                          target_yaw_rad=target_yaw)

    e = placement_error(scene((0.403, 0.096), 0.02, 0.0))
    assert (e.x_mm, e.y_mm) == pytest.approx((3.0, 4.0)) and e.rotation_deg == pytest.approx(math.degrees(0.02))
    # target rotated 90°: its long edge is along base y
    e = placement_error(scene((0.403, 0.096), math.pi / 2, math.pi / 2))
    assert (e.x_mm, e.y_mm) == pytest.approx((4.0, 3.0)) and e.rotation_deg == pytest.approx(0.0, abs=1e-9)
    # a rectangle turned by 180° is aligned
    assert placement_error(scene((0.4, 0.1), math.pi + 0.01, 0.0)).rotation_deg == pytest.approx(math.degrees(0.01))


def test_scene_message_is_valid(grb):
    w = KinematicWorld(grb.cell, seed=0)
    w.update(grb.fk(grb.q_home), False)
    scene = decode(w.scene(3, 100.0).encode(), SceneState)
    assert scene.block_size_m == BLOCK_SIZE_M and not scene.grasped
    np.testing.assert_allclose(scene.ee_position_m, grb.fk(grb.q_home)[:3, 3])


# -- EE camera ------------------------------------------------------------------------------------
def test_detector_reads_distance_by_the_pinhole_model(grb):
    w = KinematicWorld(grb.cell, seed=2)
    cam = SimulatedEECamera(w, EECameraConfig())
    top = w.block_pose[:3, 3] + [0, 0, BLOCK_SIZE_M[2] / 2]
    for height in (0.0, 0.05, 0.15, 0.3, 0.6):
        for yaw in (0.0, 0.7):
            d_true = height + 0.15  # camera 0.15 m behind the TCP, looking down at the marker
            d = cam.distance(_tcp(top + [-0.03 * math.cos(yaw), -0.03 * math.sin(yaw), height], yaw))
            assert d == pytest.approx(d_true, rel=0.02), (height, yaw)


def test_marker_not_seen_gives_none(grb):
    w = KinematicWorld(grb.cell, seed=2)
    cam = SimulatedEECamera(w, EECameraConfig())
    top = w.block_pose[:3, 3] + [0, 0, 0.025]
    assert cam.distance(_tcp(top + [0.5, 0, 0.2])) is None            # out of view
    assert cam.distance(_tcp(top + [0, 0.11, 0.05])) is None          # cut by the image border
    assert cam.distance(_tcp(top + [0, 0.08, 0.05])) is not None      # (fully in view a bit closer)
    up = _tcp(top + [0, 0, 0.2])
    up[:3, :3] = np.eye(3)                                            # looking at the ceiling
    assert cam.distance(up) is None
    det = TargetDistanceDetector(0.05, 100.0, 100.0)
    assert det.detect(np.full((120, 160), 200, np.uint8)) is None      # blank
    noise = np.random.default_rng(0).integers(0, 255, (120, 160), dtype=np.uint8)
    assert det.detect(noise) is None                                   # no square in noise
    bar = np.full((120, 160), 200, np.uint8)
    bar[50:60, 20:140] = 20
    assert det.detect(bar) is None                                     # not a square
    # the goal marker switches to the target while the block is grasped
    yaw = math.atan2(w.block_pose[1, 0], w.block_pose[0, 0])
    w.update(_tcp(w.block_pose[:3, 3], yaw), True)
    assert w.grasped
    np.testing.assert_allclose(w.goal_marker()[0], w.target_pose[:3, 3])


# -- trajectory -----------------------------------------------------------------------------------
@pytest.mark.parametrize("arm", ["grb3016", "panda.urdf"])
def test_trajectory_brakes_before_position_limits_for_any_velocity_target(arm):
    """Also for an arm with joints whose range excludes 0 (the Panda's 4th and 6th)."""
    model = load_robot(example_urdf(arm) if arm.endswith(".urdf") else arm)
    dt = 0.002
    traj, guard = VelocityTrajectory(model, dt), LimitGuard(model, dt, GUARD_RTOL)
    traj.reset(model.q_home)
    rng = np.random.default_rng(3)
    closest, fastest = np.inf, 0.0
    for k in range(10000):
        if k % 100 == 0:
            target = rng.uniform(-3, 3, model.n) * model.dq_max  # far beyond the limits, any direction
        out = traj.update(target)
        assert out.error is None
        assert guard.check(out.position, out.velocity, out.acceleration) is None
        closest = min(closest, np.min(np.minimum(out.position - model.q_min, model.q_max - out.position)))
        fastest = max(fastest, np.max(np.abs(out.velocity) / model.dq_max))
    assert 0.0 <= closest < 1e-4  # it did reach the limits...
    assert fastest > 0.99         # ...and full speed, and never went beyond


def test_guard_refuses_nan_and_jumps(grb):
    guard = LimitGuard(grb, 0.002, GUARD_RTOL)
    q, z = grb.q_home, np.zeros(grb.n)
    assert guard.check(q, z, z) is None
    assert "not finite" in guard.check(q + np.nan, z, z)
    assert "position" in guard.check(grb.q_max + 0.01, z, z)
    assert "velocity" in guard.check(q, 1.01 * grb.dq_max, z)
    assert "acceleration" in guard.check(q, z, 1.01 * grb.ddq_max)
    assert "jerk" in guard.check(q, z, 0.5 * grb.ddq_max)  # from 0 to half the limit in one cycle


def test_video_capture_camera_uses_the_same_detector(grb, tmp_path):
    """A real cv2.VideoCapture source (a video file of rendered frames) gives the same distance."""
    import time

    import cv2

    from robot_site.camera.ee_camera import VideoCaptureCamera

    w = KinematicWorld(grb.cell, seed=2)
    config = EECameraConfig()
    sim = SimulatedEECamera(w, config)
    top = w.block_pose[:3, 3] + [0, 0, BLOCK_SIZE_M[2] / 2]
    pose = _tcp(top + [-0.03, 0.0, 0.1])
    frame = cv2.cvtColor(sim.render(pose), cv2.COLOR_GRAY2BGR)
    path = tmp_path / "ee.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (config.width_px, config.height_px))
    for _ in range(30):
        writer.write(frame)
    writer.release()
    camera = VideoCaptureCamera(EECameraConfig(source="video", device=str(path)))
    try:
        deadline = time.monotonic() + 5.0
        while camera.distance(pose) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert camera.distance(pose) == pytest.approx(0.25, rel=0.03)
    finally:
        camera.close()
    with pytest.raises(ValueError, match="cannot open video source"):
        VideoCaptureCamera(EECameraConfig(source="video", device=str(tmp_path / "none.avi")))
