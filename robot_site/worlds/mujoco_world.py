"""The MuJoCo world: the paper's cell (§6.1) in a physics engine (model: :mod:`.mjcf`).

:class:`MujocoWorld` steps MuJoCo ``TIMESTEP_S`` = 1 ms at a time, two steps per 500 Hz command.
The arm's joint servos follow the commanded joint positions and velocities; the gripper's
fingers close with a bounded force; the block lies on the table under gravity and is held by
contact and friction alone (nothing is attached). Block and TCP poses, and so the scene and the
placement error, are MuJoCo's state. The block counts as *grasped* while the gripper is closed
and both finger pads touch it.

Its driver is :class:`~robot_site.drivers.sim.MujocoDriver`, the sim driver (the same limit checks)
whose arm is MuJoCo's: an accepted command goes to the servos (:meth:`MujocoWorld.drive`), and
``read_joints`` gives MuJoCo's measured joints (:meth:`MujocoWorld.joints`).

:class:`MujocoEECamera` renders the wrist camera's grey image offscreen (``MUJOCO_GL``, default
``egl``; without a GPU, Mesa's software EGL takes about 1.3–2 ms for 160 × 120 with 4×
multisampling) and runs the same :class:`~robot_site.camera.ee_camera.TargetDistanceDetector`.
Without a working GL, :func:`open_camera` returns None and the site uses the built-in renderer.
"""

from __future__ import annotations

import logging
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from robot_site.camera.ee_camera import TargetDistanceDetector  # noqa: E402
from robot_site.config import EECameraConfig, SafetyConfig  # noqa: E402
from robot_site.kinematics.model import RobotModel  # noqa: E402
from robot_site.worlds import base, mjcf  # noqa: E402
from shared.geometry import quat_from_matrix  # noqa: E402
from shared.messages import SceneState  # noqa: E402

log = logging.getLogger(__name__)


class MujocoWorld:
    """The cell in MuJoCo (module docstring). ``drive`` once per command; the links' geoms are
    the collision model of ``safety`` (:mod:`.mjcf`)."""

    def __init__(self, model: RobotModel, seed: int = 0, rate_hz: float = 500.0,
                 camera: EECameraConfig | None = None, safety: SafetyConfig | None = None):
        self.cell = model.cell
        self.camera_config = camera or EECameraConfig()
        block, self.target_pose = base.place_block_and_target(self.cell, seed)
        xml, joints = mjcf.build(model, block, self.target_pose, self.camera_config, safety or SafetyConfig())
        self.mj = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.mj)
        self.substeps = max(1, round(1.0 / rate_hz / self.mj.opt.timestep))
        # MuJoCo joint order = Pinocchio's; the site's joint order is model.joint_names
        ids = [self.mj.joint(name).id for name in model.joint_names]
        self._qadr = np.array([self.mj.jnt_qposadr[i] for i in ids])
        self._dadr = np.array([self.mj.jnt_dofadr[i] for i in ids])
        self._kp = np.array([self.mj.actuator(f"kp_{n}").id for n in model.joint_names])
        self._kv = np.array([self.mj.actuator(f"kv_{n}").id for n in model.joint_names])
        self._grip = np.array([self.mj.actuator(f"grip_{f}").id for f in "lr"])
        self._fingers = np.array([self.mj.jnt_qposadr[self.mj.joint(f"finger_{f}").id] for f in "lr"])
        self._block_body = self.mj.body("block").id
        self._block_geom = self.mj.geom("block").id
        self._block_qadr = self.mj.jnt_qposadr[self.mj.joint("block").id]
        self._pads = {self.mj.geom("pad_l").id, self.mj.geom("pad_r").id}
        self._tcp_site = self.mj.site("tcp").id
        self.gripper_closed = False
        self.grasped = False
        self.block_pose = block
        self.tcp_pose = np.eye(4)
        self.reset_arm(model.q_home)

    # -- state --------------------------------------------------------------------------------
    def reset_arm(self, q: np.ndarray) -> None:
        """Arm at rest at ``q``, gripper open, servos holding there."""
        q = np.asarray(q, float)
        if q.shape != self._qadr.shape or not np.isfinite(q).all():
            raise ValueError(f"MuJoCo world: arm posture {q} is not {len(self._qadr)} finite angles")
        d = self.data
        d.qpos[self._qadr] = q
        d.qvel[self._dadr] = 0.0
        d.qpos[self._fingers] = mjcf.FINGER_OPEN_M
        d.ctrl[self._kp], d.ctrl[self._kv] = q, 0.0
        d.ctrl[self._grip] = mjcf.FINGER_OPEN_M
        self.gripper_closed = False
        mujoco.mj_forward(self.mj, d)
        self._observe()

    def place_block(self, pose: np.ndarray) -> None:
        """Put the block at ``pose`` (4×4), at rest (tests: a drop)."""
        a = self._block_qadr
        self.data.qpos[a:a + 3] = pose[:3, 3]
        self.data.qpos[a + 3:a + 7] = quat_from_matrix(pose[:3, :3])
        dof = self.mj.jnt_dofadr[self.mj.joint("block").id]
        self.data.qvel[dof:dof + 6] = 0.0
        mujoco.mj_forward(self.mj, self.data)
        self._observe()

    def drive(self, q: np.ndarray, dq: np.ndarray, gripper_closed: bool, steps: int | None = None) -> None:
        """Servo targets ``q``, ``dq``, the gripper closed or open; then ``steps`` physics steps
        (default: one command period)."""
        d = self.data
        d.ctrl[self._kp], d.ctrl[self._kv] = q, dq
        d.ctrl[self._grip] = 0.0 if gripper_closed else mjcf.FINGER_OPEN_M
        self.gripper_closed = bool(gripper_closed)
        for _ in range(self.substeps if steps is None else steps):
            mujoco.mj_step(self.mj, d)
        self._observe()

    def joints(self) -> tuple[np.ndarray, np.ndarray]:
        """Measured arm joint positions (rad) and velocities (rad/s), the site's order."""
        return self.data.qpos[self._qadr].copy(), self.data.qvel[self._dadr].copy()

    @property
    def gripper_opening_m(self) -> float:
        """How far apart the finger pads' inner faces are (m): each slides ``FINGER_OPEN_M`` out."""
        return float(self.data.qpos[self._fingers].sum())

    def geom_distance_m(self, geom_a: int, geom_b: int, distmax_m: float) -> float:
        """MuJoCo's signed distance (m, negative: penetration) between two geoms now
        (``mj_geomDistance``: convex shapes, a mesh as its hull); ``distmax_m`` if farther."""
        return mujoco.mj_geomDistance(self.mj, self.data, geom_a, geom_b, distmax_m, None)

    def block_speed_m_s(self) -> float:
        dof = self.mj.jnt_dofadr[self.mj.joint("block").id]
        return float(np.linalg.norm(self.data.qvel[dof:dof + 3]))

    def _observe(self) -> None:
        d = self.data
        self.block_pose = np.eye(4)
        self.block_pose[:3, :3] = d.xmat[self._block_body].reshape(3, 3)
        self.block_pose[:3, 3] = d.xpos[self._block_body]
        self.tcp_pose = np.eye(4)
        self.tcp_pose[:3, :3] = d.site_xmat[self._tcp_site].reshape(3, 3)
        self.tcp_pose[:3, 3] = d.site_xpos[self._tcp_site]
        pairs = d.contact.geom[:d.ncon]
        with_block = pairs[(pairs == self._block_geom).any(axis=1)]
        self.grasped = self.gripper_closed and all((with_block == pad).any() for pad in self._pads)

    def goal_marker(self) -> tuple[np.ndarray, np.ndarray]:
        return base.goal_marker(self)

    def scene(self, seq: int, t: float) -> SceneState:
        return base.scene(self, seq, t)


class MujocoEECamera:
    """The wrist camera rendered by MuJoCo, through the distance detector (module docstring).
    It shows the world's current goal marker (:func:`robot_site.worlds.base.goal_marker`), and
    not the held block (:mod:`.mjcf`)."""

    def __init__(self, world: MujocoWorld, renderer: mujoco.Renderer, config: EECameraConfig):
        self.world, self.renderer, self.config = world, renderer, config
        self.detector = TargetDistanceDetector.from_config(config)
        self._option = mujoco.MjvOption()
        self._option.sitegroup[:] = 0
        self._camera = world.mj.camera("ee").id

    def render(self) -> np.ndarray:
        """The grey image (height × width, uint8) of the wrist camera now."""
        groups = self._option.geomgroup
        groups[:] = 0
        groups[mjcf.GROUP_WORLD] = 1
        if self.world.grasped:
            groups[mjcf.GROUP_TARGET_MARKER] = 1
        else:
            groups[mjcf.GROUP_BLOCK] = groups[mjcf.GROUP_BLOCK_MARKER] = 1
        self.renderer.update_scene(self.world.data, self._camera, self._option)
        return cv2.cvtColor(self.renderer.render(), cv2.COLOR_RGB2GRAY)

    def distance(self, tcp_pose: np.ndarray) -> float | None:
        """Distance (m) of the goal marker seen from the arm's (MuJoCo's) pose, or None."""
        return self.detector.detect(self.render())

    def close(self) -> None:
        self.renderer.close()


def open_camera(world: MujocoWorld, config: EECameraConfig) -> MujocoEECamera | None:
    """The MuJoCo EE camera, or None (logged) when offscreen GL does not work here."""
    try:
        renderer = mujoco.Renderer(world.mj, config.height_px, config.width_px)
    except Exception as exc:  # no GL context: mujoco.FatalError, RuntimeError, ImportError of a backend
        log.warning("MuJoCo cannot render offscreen (MUJOCO_GL=%s: %s); the EE camera uses the built-in "
                    "renderer", os.environ.get("MUJOCO_GL"), exc)
        return None
    log.info("EE camera rendered by MuJoCo (MUJOCO_GL=%s)", os.environ.get("MUJOCO_GL"))
    return MujocoEECamera(world, renderer, config)
