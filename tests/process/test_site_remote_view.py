"""What the site sends for the operator to see: the robot description on the queryable
``hmi/<robot>/model`` and the EE camera's JPEG stream on ``hmi/<robot>/camera/ee``, through a
real router (and a real ``hmi-site`` process)."""

from __future__ import annotations

import threading
import time

import cv2
import msgpack
import numpy as np
import pytest

from experiment.processes import Process
from robot_site.camera.ee_camera import SimulatedEECamera
from robot_site.camera.stream import CameraStreamer, SimulatedFrames
from robot_site.config import EECameraConfig, StreamConfig
from robot_site.kinematics.loader import load_robot
from robot_site.model_server import describe
from robot_site.worlds.kinematic import KinematicWorld
from shared import keys, messages, session
from shared import robot_description as rd
from shared.geometry import matrix_from_quat
from tests.support.site import write_urdf_arm


def _placement(p: rd.Placement) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = matrix_from_quat(p.wxyz), p.xyz_m
    return T


def _axis_angle(axis, angle: float) -> np.ndarray:
    """Rodrigues' formula, independent of Pinocchio."""
    k = np.asarray(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    return T


def tcp_from_description(d: rd.RobotDescription, q) -> np.ndarray:
    """The page's forward kinematics (view3d.js), in numpy: T_i = T_parent · placement · motion."""
    frames = []
    for j in d.joints:
        parent = np.eye(4) if j.parent < 0 else frames[j.parent]
        frames.append(parent @ _placement(j.placement) @ _axis_angle(j.axis, q[j.state_index]))
    return frames[d.tcp.parent] @ _placement(d.tcp.placement)


@pytest.fixture(scope="module")
def urdf_arm(tmp_path_factory):
    return write_urdf_arm(tmp_path_factory.mktemp("urdf"))


@pytest.mark.parametrize("robot", ["puma560", "grb3016", "urdf"])
def test_description_draws_the_arm_where_the_model_puts_it(robot, urdf_arm):
    urdf = urdf_arm[0] if robot == "urdf" else None
    model = load_robot(*urdf_arm) if robot == "urdf" else load_robot(robot)
    d = rd.decode(describe(model, "arm7", EECameraConfig(), urdf).encode())
    assert d.robot == "arm7" and d.name == model.name and len(d.joints) == model.n
    assert d.kinematics == ("urdf" if urdf else "dh") and (d.urdf == urdf_arm[0].read_text() if urdf else d.dh)
    np.testing.assert_allclose([j.q_max for j in sorted(d.joints, key=lambda j: j.state_index)], model.q_max)
    assert d.cell.block_size_m == (0.18, 0.09, 0.05) and d.cell.table_z_m == model.cell.table_z_m
    assert d.ee_camera.width_px == 160 and d.ee_camera.mount.xyz_m == (0.03, 0.0, -0.15)
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.uniform(model.q_min, model.q_max)
        np.testing.assert_allclose(tcp_from_description(d, q), model.fk(q), atol=1e-9)
    if urdf:
        assert (0.0, 0.6, 0.8) in [j.axis for j in d.joints]  # an unaligned joint axis kept as it is
        assert [link.name for link in d.links] == ["base", "l1", "l2", "l3", "l4", "l5", "flange"]
        assert [link.parent for link in d.links] == [-1, 0, 1, 2, 3, 4, 4]
    else:
        assert d.links == ()


def test_bad_descriptions_are_refused_with_a_reason():
    d = describe(load_robot("puma560"), "arm0", EECameraConfig())
    good = msgpack.unpackb(d.encode())
    cases = {
        "not a msgpack map": b"\xc1",
        "schema major": {**good, "v": [2, 0]},
        "expected a 'model' reply": {**good, "type": "state"},
        "must name an earlier joint": {**good, "joints": [{**good["joints"][0], "parent": 3}, *good["joints"][1:]]},
        "not a unit vector": {**good, "joints": [{**good["joints"][0], "axis": [0, 0.5, 0.5]}, *good["joints"][1:]]},
        "not finite": {**good, "cell": {**good["cell"], "table_z_m": float("nan")}},
        "home_q_rad: expected 6": {**good, "home_q_rad": [0.0]},
        "missing required field `tcp`": {k: v for k, v in good.items() if k != "tcp"},
    }
    for reason, body in cases.items():
        payload = body if isinstance(body, bytes) else msgpack.packb(body)
        with pytest.raises(messages.ProtocolError, match=reason):
            rd.decode(payload)


def _attachment(sample) -> messages.CameraFrame:
    return messages.decode(sample.attachment.to_bytes(), messages.CameraFrame)


@pytest.mark.slow
def test_site_answers_its_model_and_streams_the_ee_camera(router_endpoint, tmp_path, urdf_arm):
    """A real hmi-site (the URDF arm): the description on the queryable, JPEG frames ≤ 15 fps
    with their metadata in the attachment, 320 × 240, in order."""
    zs = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    frames, lock = [], threading.Lock()

    def on_frame(sample):
        with lock:
            frames.append((time.monotonic(), sample.payload.to_bytes(), _attachment(sample)))

    sub = zs.declare_subscriber(keys.camera("arm5", "ee"), on_frame)
    site = Process("hmi-site", ["--connect", router_endpoint, "--robot", "arm5", "--model", str(urdf_arm[0]),
                                "--limits", str(urdf_arm[1])], log_file=tmp_path / "site.log")
    try:
        site.start()
        replies = []
        deadline = time.monotonic() + 30
        while not replies and time.monotonic() < deadline:
            replies = [r.ok for r in zs.get(keys.model("arm5"), timeout=2.0) if r.ok is not None]
            time.sleep(0.2)
        assert replies, "no reply on hmi/arm5/model"
        d = rd.decode(replies[0].payload.to_bytes())
        assert d.robot == "arm5" and d.name == "urdf_arm" and d.kinematics == "urdf" and len(d.joints) == 5
        time.sleep(3.0)
        with lock:
            got = list(frames)
        assert len(got) >= 10, f"only {len(got)} camera frames in 3 s"
        span_s = got[-1][0] - got[0][0]
        assert (len(got) - 1) / span_s <= 15 * 1.2
        seqs = [meta.seq for _, _, meta in got]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        image = cv2.imdecode(np.frombuffer(got[-1][1], np.uint8), cv2.IMREAD_UNCHANGED)
        meta = got[-1][2]
        assert image.shape[:2] == (240, 320) == (meta.height_px, meta.width_px)
        assert 0 <= time.time() - meta.t_capture < 2.0 and meta.t >= meta.t_capture
        assert site.alive()
    finally:
        site.stop()
        sub.undeclare()
        zs.close()
    assert "robot description of urdf_arm (urdf, 5 joints" in (tmp_path / "site.log").read_text()


class _NoiseFrames:
    """Frames that JPEG cannot compress much: the stream's worst case."""

    def __init__(self):
        self.rng = np.random.default_rng(0)
        self.threads = set()

    def frame(self):
        self.threads.add(threading.current_thread().name)
        return self.rng.integers(0, 256, (240, 320, 3), dtype=np.uint8), time.time()


def test_stream_stays_under_its_bandwidth_cap_by_lowering_quality(router_endpoint):
    cap_mbit_s = 0.8
    zs = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    received, lock = [], threading.Lock()

    def on_frame(sample):
        with lock:
            received.append((time.monotonic(), len(sample.payload.to_bytes()), _attachment(sample).quality))

    sub = zs.declare_subscriber(keys.camera("capped", "ee"), on_frame)
    noise = _NoiseFrames()
    streamer = CameraStreamer(zs, "capped", "ee", noise, StreamConfig(max_bitrate_mbit_s=cap_mbit_s))
    try:
        time.sleep(4.0)
    finally:
        streamer.close()
        sub.undeclare()
        zs.close()
    with lock:
        got = list(received)
    assert len(got) >= 4
    times, sizes = np.array([t for t, _, _ in got]), np.array([n for _, n, _ in got])
    for t in times:  # every 1 s window of received frames within the cap (+ one frame of jitter)
        in_window = sizes[(times >= t) & (times < t + 1.0)].sum()
        assert 8 * in_window <= cap_mbit_s * 1e6 + 8 * sizes.max()
    assert got[-1][2] < StreamConfig().quality_max, "the quality did not adapt"
    assert noise.threads == {"camera-stream-ee"}, "frames made off the stream's own thread"
    assert 8 * sizes[len(sizes) // 2:].sum() / (times[-1] - times[len(times) // 2] + 1e-9) <= 1.05 * cap_mbit_s * 1e6


def test_frames_are_made_only_while_someone_subscribes(router_endpoint):
    zs = session.open_session(session.ZenohSettings(connect=[router_endpoint]))
    noise = _NoiseFrames()
    streamer = CameraStreamer(zs, "unwatched", "ee", noise)
    received = []
    try:
        time.sleep(1.0)  # 15 frames' worth with nobody watching
        unwatched = streamer.frames_sent
        assert not noise.threads, "frames rendered with nobody subscribed"
        sub = zs.declare_subscriber(keys.camera("unwatched", "ee"), lambda sample: received.append(sample))
        deadline = time.monotonic() + 10.0
        while len(received) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        sub.undeclare()
    finally:
        streamer.close()
        zs.close()
    assert unwatched == 0 and len(received) >= 3


def test_simulated_frames_render_the_ee_camera_at_display_size():
    """The same view as the camera that measures d (same field of view), at 320 × 240."""
    model = load_robot("grb3016")
    world = KinematicWorld(model.cell, seed=0)
    centre, _ = world.goal_marker()
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])  # tool pointing down, camera looking at the marker
    pose[:3, 3] = centre + (-0.03, 0.0, 0.2)
    world.tcp_pose = pose
    frames = SimulatedFrames(EECameraConfig(), StreamConfig())
    assert frames.frame() is None
    frames.offer(123.0, world)
    image, t = frames.frame()
    assert t == 123.0 and image.shape == (240, 320)
    small = SimulatedEECamera(world, EECameraConfig()).render(pose)
    dark = lambda img: (img < 100).mean()  # noqa: E731 - the marker's share of the image
    assert dark(small) > 0.005 and dark(image) == pytest.approx(dark(small), rel=0.15)


def test_bad_stream_settings_exit_2_before_zenoh(tmp_path, caplog):
    from robot_site.cli import main

    for line, reason in (("max_fps = 30.0", "max_fps: 30.0 outside"), ("quality_min = 90", "quality_min"),
                         ("max_bitrate_mbit_s = 0.0", "max_bitrate_mbit_s")):
        toml = tmp_path / "site.toml"
        toml.write_text(f"[stream]\n{line}\n")
        # no router on this port: a CLI that got as far as Zenoh would wait for ever
        assert main(["--config", str(toml), "--connect", "tcp/127.0.0.1:9"]) == 2
        assert reason in caplog.text
        caplog.clear()
