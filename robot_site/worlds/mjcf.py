"""The MuJoCo model (MJCF) of the cell, built from the site's own robot model.

The arm comes from the same Pinocchio model the site controls (a DH table or a URDF, locked
joints removed): one body per joint at Pinocchio's joint placement, a hinge about the joint's
axis within its position limits, the link's inertia (a DH table has none: ``NOMINAL_LINK_MASS_KG``
and a small inertia). The links' geoms are the site's collision model's own
(:func:`robot_site.safety.collision.arm_geometry`), so that MuJoCo's distance query checks the bodies
the site keeps apart: a DH arm's capsules of ``safety.link_radius_m`` and its pedestal, a URDF
arm's convex hull of each link as a mesh (MuJoCo collides a mesh as its convex hull), each named
:func:`link_geom` of its name in the collision pairs. Arm and gripper are gravity-compensated
(``gravcomp``, as an arm controller does) and do not collide with anything but the block and
the table: the gripper does, the links do not (contype and conaffinity 0: their contacts with
the table are not part of the task; :func:`mujoco.mj_geomDistance` measures them all the same).

Joint servo, per joint: ``τ = k_p (q_c − q) + k_v (q̇_c − q̇)`` (a position and a velocity
actuator) on a reflected rotor inertia ``ARMATURE_KG_M2`` = 1 kg·m² (a 10⁻⁴ kg·m² rotor through a
100:1 gear), ``k_p = 16000 N·m/rad`` and ``k_v = 250 N·m·s/rad``: 20 Hz, critically damped on the
armature alone.

Gripper, on the TCP frame: a palm 55–75 mm behind the TCP and two finger pads (40 × 10 × 60 mm)
sliding along tool y, open 130 mm apart (the kinematic world's opening), tips 5 mm past the TCP.
Each finger is a position servo of force limited to ``GRIP_FORCE_N`` = 40 N (the lower end of a
Robotiq 2F-85's 20–235 N) that closes at about 0.15 m/s (the 2F-85's top speed is 0.15 m/s).

The block: 180 × 90 × 50 mm of pine, ``BLOCK_DENSITY_KG_M3`` = 500 kg/m³ (0.405 kg; softwoods
350–600 kg/m³), a free body. Friction: block and table μ = 0.4 (wood on wood, clean and dry:
0.25–0.5, Engineering ToolBox "Friction and Friction Coefficients"), finger pads μ = 1.0
(MuJoCo's default; rubber pads); MuJoCo takes the larger of a pair. Elliptic friction cones with
``impratio`` 10 (MuJoCo's advice for grasping: less creep).

What the EE camera sees: the table and the target outline (geom group 0), and either the block
(group 2) with the 50 mm dark square on its top (group 3) or, while the block is grasped, the
square at the target's centre (group 4); robot geoms (group 1) and sites are hidden from it. The
held block is hidden too: with the default mount (3 cm beside the tool axis, 0.15 m behind the
TCP) the 180 mm block below the claws hides the target, the camera sees no marker for much of
the carry and AMT falls back to its neutral scale (a first 5-trial lock-step run with the block
visible: AMT's operator diverged in seed 4, 109 mm off) -- a camera mount problem the kinematic
world's camera does not have, kept out of the comparison. 4× multisampling: edge pixels are partly
dark, as the detector's sub-pixel area expects. Mostly ambient light and no shadows, so that
every face is lighter than halfway between marker and table and the block's sides never read
as dark (grey levels: table 220, block top 218, sides 145–180, target outline about 145,
markers 27).
"""

from __future__ import annotations

import math

import coal
import numpy as np
import pinocchio as pin

from robot_site.camera.ee_camera import mount_transform
from robot_site.config import EECameraConfig, SafetyConfig
from robot_site.kinematics.model import RobotModel
from robot_site.safety.collision import arm_geometry
from robot_site.worlds import base
from shared.geometry import quat_from_matrix, rpy_matrix

TIMESTEP_S = 0.001
NOMINAL_LINK_MASS_KG = 1.0
ARMATURE_KG_M2 = 1.0
SERVO_KP = 16000.0
SERVO_KV = 250.0
GRIP_FORCE_N = 40.0
GRIP_KP_N_M = 2000.0
GRIP_DAMPING_N_S_M = 260.0
FINGER_OPEN_M = base.GRIPPER_OPEN_M / 2
BLOCK_DENSITY_KG_M3 = 500.0
FRICTION_BLOCK = 0.4
FRICTION_TABLE = 0.4
FRICTION_PAD = 1.0
MARKER_SIZE_M = 0.05
#: geom groups: the EE camera shows WORLD, and BLOCK with its marker or the target's marker
GROUP_WORLD, GROUP_ROBOT, GROUP_BLOCK, GROUP_BLOCK_MARKER, GROUP_TARGET_MARKER = 0, 1, 2, 3, 4
#: OpenCV camera axes (z forward, y down) → MuJoCo's (looks along −z, y up)
_CV_TO_MJ = rpy_matrix(math.pi, 0.0, 0.0)


def _v(x) -> str:
    return " ".join(f"{float(c):.9g}" for c in np.ravel(x))


def _pose_attrs(R: np.ndarray, p) -> str:
    return f'pos="{_v(p)}" quat="{_v(quat_from_matrix(R))}"'


def _axis(joint) -> np.ndarray:
    kind = joint.shortname()
    if kind in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return np.eye(3)["XYZ".index(kind[-1])]
    if kind == "JointModelRevoluteUnaligned":
        return np.asarray(joint.extract().axis, float)
    raise ValueError(f"MuJoCo world: joint type {kind} is not supported (revolute joints only)")


def _inertial(inertia) -> str:
    if inertia.mass <= 1e-6:
        return f'<inertial pos="0 0 0" mass="{NOMINAL_LINK_MASS_KG}" diaginertia="0.01 0.01 0.01"/>'
    I = inertia.inertia
    full = [I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]]
    if min(I[0, 0], I[1, 1], I[2, 2]) <= 1e-9:
        full = [1e-4, 1e-4, 1e-4, 0, 0, 0]
    return f'<inertial pos="{_v(inertia.lever)}" mass="{inertia.mass:.9g}" fullinertia="{_v(full)}"/>'


def link_geom(name: str) -> str:
    """The MuJoCo geom of the collision model's link object ``name``."""
    return f"link:{name}"


def _link_geoms(model: RobotModel, safety: SafetyConfig) -> tuple[dict[int, str], str]:
    """The collision model's link geometry as MuJoCo geoms, per Pinocchio joint (0: the world),
    and the mesh assets of the hulls."""
    geometry, names = arm_geometry(model, safety.link_radius_m)
    geoms: dict[int, str] = {}
    assets = ""
    for obj, name in zip(geometry.geometryObjects, names):
        shape, M = obj.geometry, obj.placement
        if isinstance(shape, coal.ConvexBase):
            assets += f'<mesh name="{link_geom(name)}" vertex="{_v(np.asarray(shape.points()))}"/>'
            kind = f'type="mesh" mesh="{link_geom(name)}"'
        elif isinstance(shape, coal.Capsule):
            kind = f'type="capsule" size="{shape.radius:.9g} {shape.halfLength:.9g}"'
        elif isinstance(shape, coal.Cylinder):
            kind = f'type="cylinder" size="{shape.radius:.9g} {shape.halfLength:.9g}"'
        elif isinstance(shape, coal.Box):
            kind = f'type="box" size="{_v(shape.halfSide)}"'
        elif isinstance(shape, coal.Sphere):
            kind = f'type="sphere" size="{shape.radius:.9g}"'
        else:
            raise ValueError(f"MuJoCo world: collision shape {type(shape).__name__} of {name} is not supported")
        geoms[obj.parentJoint] = geoms.get(obj.parentJoint, "") + (
            f'<geom name="{link_geom(name)}" {kind} {_pose_attrs(M.rotation, M.translation)} contype="0" '
            f'conaffinity="0" group="{GROUP_ROBOT}" rgba="0.9 0.5 0.1 1" mass="0"/>')
    return geoms, assets


def _gripper(T_tcp: pin.SE3, camera: EECameraConfig) -> str:
    """The gripper body on the TCP frame (module docstring), with the TCP site and the EE camera."""
    T_cam = mount_transform(camera)
    fovy = math.degrees(2 * math.atan(0.5 * camera.height_px / camera.fy_px))
    robot = f'group="{GROUP_ROBOT}" rgba="0.85 0.85 0.9 1" friction="{FRICTION_PAD} 0.005 0.0001"'
    pad = 'type="box" size="0.02 0.005 0.03" mass="0.05"'
    return f"""
<body name="gripper" {_pose_attrs(T_tcp.rotation, T_tcp.translation)} gravcomp="1">
  <site name="tcp" size="0.004"/>
  <camera name="ee" {_pose_attrs(T_cam[:3, :3] @ _CV_TO_MJ, T_cam[:3, 3])} fovy="{fovy:.9g}"/>
  <geom name="palm" type="box" pos="0 0 -0.065" size="0.02 0.08 0.01" mass="0.3" {robot}/>
  <body name="finger_l" gravcomp="1">
    <joint name="finger_l" type="slide" axis="0 1 0" range="0 {FINGER_OPEN_M}" damping="{GRIP_DAMPING_N_S_M}"/>
    <geom name="pad_l" pos="0 0.005 -0.025" {pad} {robot}/>
  </body>
  <body name="finger_r" gravcomp="1">
    <joint name="finger_r" type="slide" axis="0 -1 0" range="0 {FINGER_OPEN_M}" damping="{GRIP_DAMPING_N_S_M}"/>
    <geom name="pad_r" pos="0 -0.005 -0.025" {pad} {robot}/>
  </body>
</body>"""


def _arm(model: RobotModel, camera: EECameraConfig, links: dict[int, str]) -> tuple[str, list[str]]:
    """Nested bodies of the arm (module docstring), ``links`` the link geoms of each joint, and
    the actuated joints' names in order."""
    pm = model.model
    tcp = pm.frames[model.tcp_frame_id]
    children = {i: [j for j in range(1, pm.njoints) if pm.parents[j] == i] for i in range(pm.njoints)}

    def body(i: int) -> str:
        M = pm.jointPlacements[i]
        k = model.joint_names.index(pm.names[i])
        lo, hi = model.q_min[k], model.q_max[k]
        inner = "".join(body(c) for c in children[i])
        if i == tcp.parentJoint:
            inner += _gripper(tcp.placement, camera)
        return (f'<body name="link_{pm.names[i]}" {_pose_attrs(M.rotation, M.translation)} gravcomp="1">'
                f'{_inertial(pm.inertias[i])}<joint name="{pm.names[i]}" axis="{_v(_axis(pm.joints[i]))}" '
                f'range="{lo:.9g} {hi:.9g}" armature="{ARMATURE_KG_M2}"/>{links.get(i, "")}{inner}</body>')

    return links.get(0, "") + "".join(body(c) for c in children[0]), [pm.names[i] for i in range(1, pm.njoints)]


def _target(target_pose: np.ndarray) -> str:
    """Outline (5 mm mid-grey strips, not dark enough for the detector) and the target's marker."""
    lx, ly = base.BLOCK_SIZE_M[0] / 2, base.BLOCK_SIZE_M[1] / 2
    strip = 'type="box" contype="0" conaffinity="0" rgba="0.55 0.55 0.55 1"'
    lines = [((0, ly), (lx + 0.0025, 0.0025)), ((0, -ly), (lx + 0.0025, 0.0025)),
             ((lx, 0), (0.0025, ly + 0.0025)), ((-lx, 0), (0.0025, ly + 0.0025))]
    geoms = "".join(f'<geom pos="{x} {y} 0.0005" size="{sx} {sy} 0.0005" {strip}/>' for (x, y), (sx, sy) in lines)
    half = MARKER_SIZE_M / 2
    geoms += (f'<geom name="target_marker" type="box" pos="0 0 0.0007" size="{half} {half} 0.0005" contype="0" '
              f'conaffinity="0" group="{GROUP_TARGET_MARKER}" rgba="0.1 0.1 0.1 1"/>')
    return f'<body name="target" {_pose_attrs(target_pose[:3, :3], target_pose[:3, 3])}>{geoms}</body>'


def build(model: RobotModel, block_pose: np.ndarray, target_pose: np.ndarray, camera: EECameraConfig,
          safety: SafetyConfig) -> tuple[str, list[str]]:
    """The MJCF text of the cell, its links the collision model of ``safety``, and the names of
    the arm's MuJoCo joints (Pinocchio order)."""
    links, meshes = _link_geoms(model, safety)
    arm, joints = _arm(model, camera, links)
    sx, sy, sz = (s / 2 for s in base.BLOCK_SIZE_M)
    block_mass = BLOCK_DENSITY_KG_M3 * np.prod(base.BLOCK_SIZE_M)
    half = MARKER_SIZE_M / 2
    servos = "".join(f'<position name="kp_{j}" joint="{j}" kp="{SERVO_KP}"/>'
                     f'<velocity name="kv_{j}" joint="{j}" kv="{SERVO_KV}"/>' for j in joints)
    grip = "".join(f'<position name="grip_{f}" joint="finger_{f}" kp="{GRIP_KP_N_M}" forcelimited="true" '
                   f'forcerange="-{GRIP_FORCE_N} {GRIP_FORCE_N}"/>' for f in "lr")
    w, h = max(camera.width_px, 640), max(camera.height_px, 480)
    return f"""<mujoco model="hmi-cell">
<compiler angle="radian"/>
<option timestep="{TIMESTEP_S}" integrator="implicitfast" cone="elliptic" impratio="10"/>
<asset>{meshes}</asset>
<visual><quality shadowsize="0" offsamples="4"/><global offwidth="{w}" offheight="{h}"/>
  <headlight ambient="0.7 0.7 0.7" diffuse="0.2 0.2 0.2" specular="0 0 0"/></visual>
<worldbody>
  <light directional="true" pos="0 0 3" dir="0 0 -1" diffuse="0.15 0.15 0.15" specular="0 0 0" castshadow="false"/>
  <geom name="table" type="plane" pos="0 0 {model.cell.table_z_m}" size="2 2 0.05" rgba="0.82 0.82 0.82 1"
        friction="{FRICTION_TABLE} 0.005 0.0001"/>
  {_target(target_pose)}
  <body name="block" {_pose_attrs(block_pose[:3, :3], block_pose[:3, 3])}>
    <freejoint name="block"/>
    <geom name="block" type="box" size="{sx} {sy} {sz}" mass="{block_mass:.9g}" rgba="0.9 0.8 0.65 1" group="{GROUP_BLOCK}"
          friction="{FRICTION_BLOCK} 0.005 0.0001"/>
    <geom name="block_marker" type="box" pos="0 0 {sz + 0.0005}" size="{half} {half} 0.0005" contype="0"
          conaffinity="0" mass="0" group="{GROUP_BLOCK_MARKER}" rgba="0.1 0.1 0.1 1"/>
  </body>
  {arm}
</worldbody>
<contact><exclude body1="finger_l" body2="finger_r"/></contact>
<actuator>{servos}{grip}</actuator>
</mujoco>""", joints
