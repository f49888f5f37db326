"""Robot model: a standard-DH table (paper §5.2) or a URDF, turned into a Pinocchio model.

Standard DH (Denavit-Hartenberg, as in Corke's Robotics Toolbox ``SerialLink``): link ``i`` is

    A_i(q_i) = Rz(q_i + θ_offset_i) · Tz(d_i) · Tx(a_i) · Rx(α_i)

and the flange pose is ``T_0n(q) = base · A_1(q_1) ··· A_n(q_n)``; the tool centre point (TCP)
is ``T_0n(q) · tool``. In Pinocchio every joint is a revolute joint about its own z axis, so
joint ``i + 1`` is placed on joint ``i`` at ``Rz(θ_offset_i) Tz(d_i) Tx(a_i) Rx(α_i)`` and the
flange is an operational frame with the last link's placement.

A robot file (TOML, ``robot_site/robots/<name>.toml``) holds, per joint, the DH parameters and
the position, velocity, acceleration and jerk limits (degrees in the file, radians in the
model), then the tool offset, the home posture and the simulated cell (table height and the
region where the simulated world places block and target). A URDF arm needs no file: its
limits come from the URDF, and a robot file without the DH columns overrides any of them
(:mod:`robot_site.kinematics.loader`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import pinocchio as pin

from shared.config import require_positive
from shared.geometry import rpy_matrix


@dataclass
class JointSpec:
    """One joint: standard-DH parameters (DH files only) and limits (degrees, seconds)."""

    name: str
    q_min_deg: float
    q_max_deg: float
    dq_max_deg_s: float
    ddq_max_deg_s2: float
    dddq_max_deg_s3: float
    a_m: float | None = None
    alpha_deg: float | None = None
    d_m: float | None = None
    theta_offset_deg: float | None = None

    def validate(self) -> None:
        if not self.q_min_deg < self.q_max_deg:
            raise ValueError(f"joint '{self.name}': q_min_deg must be < q_max_deg")
        for key in ("dq_max_deg_s", "ddq_max_deg_s2", "dddq_max_deg_s3"):
            if not getattr(self, key) > 0:
                raise ValueError(f"joint '{self.name}': {key} must be > 0")

    def dh(self) -> tuple[float, float, float, float]:
        """(a_m, alpha_rad, d_m, theta_offset_rad); every DH column must be given."""
        missing = [k for k in ("a_m", "alpha_deg", "d_m", "theta_offset_deg") if getattr(self, k) is None]
        if missing:
            raise ValueError(f"joint '{self.name}': missing DH column(s) {', '.join(missing)}")
        return (self.a_m, np.radians(self.alpha_deg), self.d_m, np.radians(self.theta_offset_deg))


@dataclass
class ToolSpec:
    """Flange → TCP offset: translation (m) then fixed-axis roll-pitch-yaw (deg)."""

    xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rpy_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass
class CellSpec:
    """Simulated work cell in the robot base frame: table top height and the rectangle where the
    simulated world places block and target (reachable with the tool pointing down). The
    defaults are the GRB3016's cell."""

    table_z_m: float = 0.0
    region_x_m: tuple[float, float] = (0.34, 0.50)
    region_y_m: tuple[float, float] = (-0.22, 0.22)

    def validate(self) -> None:
        for key in ("region_x_m", "region_y_m"):
            lo, hi = getattr(self, key)
            if not lo < hi:
                raise ValueError(f"cell.{key}: expected [low, high] with low < high")


@dataclass
class VelocityBoundSpec:
    """Joint velocity limits that shrink near the position limits (rad, s; one value per joint),
    Franka's form (libfranka ``computeUpperLimitsJointVelocity`` / ``computeLowerLimitsJointVelocity``,
    "Limits for Franka Research 3")::

        q̇_upper(q) = min(q̇_max, max(0, −offset + √(2·deceleration·(q_upper − q)))) − margin
        q̇_lower(q) = max(−q̇_max, min(0, offset − √(2·deceleration·(q − q_lower)))) + margin

    so a joint may move toward a position limit only as fast as it can still stop before it."""

    offset_rad_s: list[float]
    deceleration_rad_s2: list[float]
    q_upper_rad: list[float]
    q_lower_rad: list[float]
    margin_rad_s: float = 0.0

    def check_length(self, n: int) -> None:
        for key in ("offset_rad_s", "deceleration_rad_s2", "q_upper_rad", "q_lower_rad"):
            if len(getattr(self, key)) != n:
                raise ValueError(f"joint_velocity_bound.{key}: expected {n} values, got {len(getattr(self, key))}")

    def validate(self) -> None:
        if not all(a > 0 for a in self.deceleration_rad_s2):
            raise ValueError("joint_velocity_bound.deceleration_rad_s2: every value must be > 0")
        if not all(o >= 0 for o in self.offset_rad_s) or not self.margin_rad_s >= 0:
            raise ValueError("joint_velocity_bound: offset_rad_s and margin_rad_s must be >= 0")
        if not all(lo < hi for lo, hi in zip(self.q_lower_rad, self.q_upper_rad)):
            raise ValueError("joint_velocity_bound: q_lower_rad must be < q_upper_rad")


@dataclass
class CartesianLimitSpec:
    """Limits of the TCP's motion: translation speed, acceleration, jerk (m, s) and rotation
    speed, acceleration, jerk (rad, s), each on the norm of the vector."""

    tcp_speed_m_s: float
    tcp_acceleration_m_s2: float
    tcp_jerk_m_s3: float
    rotation_speed_rad_s: float
    rotation_acceleration_rad_s2: float
    rotation_jerk_rad_s3: float

    def validate(self) -> None:
        require_positive(self, *(f.name for f in fields(self)))


@dataclass
class RobotFile:
    """The TOML robot description (see module docstring)."""

    name: str
    joint: list[JointSpec]
    home_q_deg: list[float]
    description: str = ""
    nominal_estimate: bool = False
    flange_frame: str = ""
    tool: ToolSpec = field(default_factory=ToolSpec)
    cell: CellSpec = field(default_factory=CellSpec)
    joint_velocity_bound: VelocityBoundSpec | None = None
    cartesian_limits: CartesianLimitSpec | None = None

    def validate(self) -> None:
        if not self.joint:
            raise ValueError("joint: at least one [[joint]] table is needed")
        for spec in self.joint:
            spec.validate()
        if self.joint_velocity_bound is not None:
            self.joint_velocity_bound.check_length(len(self.joint))
        if len(self.home_q_deg) != len(self.joint):
            raise ValueError(f"home_q_deg: expected {len(self.joint)} values, got {len(self.home_q_deg)}")
        for spec, q in zip(self.joint, self.home_q_deg):
            if not spec.q_min_deg <= q <= spec.q_max_deg:
                raise ValueError(f"home_q_deg: {q} outside the limits of joint '{spec.name}'")


def dh_transform(a_m: float, alpha_rad: float, d_m: float, theta_rad: float) -> pin.SE3:
    """Standard-DH link transform Rz(θ) · Tz(d) · Tx(a) · Rx(α)."""
    ct, st, ca, sa = np.cos(theta_rad), np.sin(theta_rad), np.cos(alpha_rad), np.sin(alpha_rad)
    R = np.array([[ct, -st * ca, st * sa], [st, ct * ca, -ct * sa], [0.0, sa, ca]])
    return pin.SE3(R, np.array([a_m * ct, a_m * st, d_m]))


class RobotModel:
    """Kinematics of a serial arm on Pinocchio: TCP pose, Jacobian, joint limits.

    Arrays (radians, seconds): ``q_min, q_max, dq_max, ddq_max, dddq_max, q_home``.
    ``nominal_estimate`` is True when the parameters are an estimate, not a datasheet.
    ``urdf_path`` is the URDF a model was built from (None for a DH table).
    """

    def __init__(self, spec: RobotFile, model: pin.Model, flange_frame_id: int, q_index: np.ndarray):
        self.spec = spec
        self.name = spec.name
        self.nominal_estimate = spec.nominal_estimate
        self.cell = spec.cell
        self.n = len(spec.joint)
        self.joint_names = [j.name for j in spec.joint]
        rad = np.radians
        self.q_min = rad([j.q_min_deg for j in spec.joint])
        self.q_max = rad([j.q_max_deg for j in spec.joint])
        self.dq_max = rad([j.dq_max_deg_s for j in spec.joint])
        self.ddq_max = rad([j.ddq_max_deg_s2 for j in spec.joint])
        self.dddq_max = rad([j.dddq_max_deg_s3 for j in spec.joint])
        self.q_home = rad(spec.home_q_deg)
        #: the TCP's limits (None: none given)
        self.cartesian = spec.cartesian_limits
        vb = spec.joint_velocity_bound
        # per side (toward the upper, toward the lower limit): q_edge − sign·q is the distance
        self._velocity_bound = None if vb is None else (
            np.array([vb.q_upper_rad, [-x for x in vb.q_lower_rad]]), np.array([[1.0], [-1.0]]),
            2.0 * np.asarray(vb.deceleration_rad_s2, float), np.asarray(vb.offset_rad_s, float), vb.margin_rad_s)
        #: velocity_bounds at one posture without a [joint_velocity_bound]: fixed, read-only
        self._constant_bounds = (np.broadcast_to(-self.dq_max, self.n), np.broadcast_to(self.dq_max.copy(), self.n))
        tool = pin.SE3(rpy_matrix(*rad(spec.tool.rpy_deg)), np.asarray(spec.tool.xyz_m, float))
        self.tool = tool.homogeneous
        flange = model.frames[flange_frame_id]
        self._q_index = q_index  # where each listed joint sits in Pinocchio's q (and v)
        self._reorder = not np.array_equal(q_index, np.arange(self.n))
        self.flange_frame_id = flange_frame_id
        self.tcp_frame_id = model.addFrame(
            pin.Frame("tcp", flange.parentJoint, flange_frame_id, flange.placement * tool, pin.FrameType.OP_FRAME)
        )
        model.lowerPositionLimit[q_index] = self.q_min
        model.upperPositionLimit[q_index] = self.q_max
        model.velocityLimit[q_index] = self.dq_max
        self.model = model
        self.data = model.createData()
        self._q = pin.neutral(model)
        self.urdf_path: Path | None = None

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def from_dh(cls, spec: RobotFile) -> RobotModel:
        """Pinocchio model of a standard-DH table (module docstring)."""
        model = pin.Model()
        model.name = spec.name
        parent, placement = 0, pin.SE3.Identity()
        for joint in spec.joint:
            a, alpha, d, offset = joint.dh()
            parent = model.addJoint(parent, pin.JointModelRZ(), placement, joint.name)
            model.appendBodyToJoint(parent, pin.Inertia.Zero(), pin.SE3.Identity())
            placement = dh_transform(a, alpha, d, offset)
        flange = model.addFrame(pin.Frame("flange", parent, 0, placement, pin.FrameType.OP_FRAME))
        return cls(spec, model, flange, np.arange(len(spec.joint)))

    @classmethod
    def from_urdf(cls, spec: RobotFile, model: pin.Model) -> RobotModel:
        """A Pinocchio model built from a URDF (:mod:`robot_site.kinematics.loader`): ``spec.joint`` names its
        1-DOF joints (URDF names, in chain order), ``spec.flange_frame`` the link the tool offset
        starts from. Raises ``ValueError`` naming what does not match."""
        q_index = []
        for joint in spec.joint:
            if not model.existJointName(joint.name):
                raise ValueError(f"joint '{joint.name}' is not in the URDF")
            jm = model.joints[model.getJointId(joint.name)]
            if jm.nq != 1 or jm.nv != 1:
                raise ValueError(f"joint '{joint.name}' is not a 1-DOF joint")
            q_index.append(jm.idx_q)
        if model.nq != len(q_index):
            raise ValueError(f"{len(q_index)} joints listed, the URDF's arm has {model.nq} DOF")
        if not model.existFrame(spec.flange_frame):
            raise ValueError(f"flange_frame '{spec.flange_frame}' is not in the URDF")
        return cls(spec, model, model.getFrameId(spec.flange_frame), np.asarray(q_index))

    def place(self, q_home_rad: np.ndarray, cell: CellSpec) -> None:
        """Set the home posture and the cell (of an arm placed by :mod:`robot_site.kinematics.workspace`)."""
        if not self.within_limits(q_home_rad):
            raise ValueError("home posture outside the joint limits")
        self.q_home = np.array(q_home_rad, float)
        self.cell = self.spec.cell = cell
        self.spec.home_q_deg = np.degrees(self.q_home).round(6).tolist()

    # -- kinematics ---------------------------------------------------------------------
    def _pin_q(self, q) -> np.ndarray:
        self._q[self._q_index] = q
        return self._q

    def fk(self, q) -> np.ndarray:
        """Base → TCP pose (4×4) at joint positions ``q`` (rad)."""
        pin.framesForwardKinematics(self.model, self.data, self._pin_q(q))
        return self.data.oMf[self.tcp_frame_id].homogeneous

    def flange_pose(self, q) -> np.ndarray:
        """Base → flange pose (4×4): the DH chain without the tool offset."""
        pin.framesForwardKinematics(self.model, self.data, self._pin_q(q))
        return self.data.oMf[self.flange_frame_id].homogeneous

    def jacobian(self, q) -> np.ndarray:
        """6×n TCP Jacobian in base-aligned axes, linear rows first (Pinocchio LOCAL_WORLD_ALIGNED)."""
        J = pin.computeFrameJacobian(self.model, self.data, self._pin_q(q), self.tcp_frame_id,
                                     pin.LOCAL_WORLD_ALIGNED)
        return J[:, self._q_index] if self._reorder else J

    def velocity_bounds(self, q) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) joint velocity limits (rad/s) at positions ``q`` (rad; any leading shape):
        :class:`VelocityBoundSpec`'s where the file gives them, else ``∓q̇_max``."""
        if self._velocity_bound is None:
            shape = np.shape(q)
            if shape == self._constant_bounds[0].shape:  # one posture: the same read-only pair every cycle
                return self._constant_bounds
            return np.broadcast_to(-self.dq_max, shape), np.broadcast_to(self.dq_max, shape)
        edges, sign, two_decel, offset, margin = self._velocity_bound
        q = np.asarray(q, float)[..., None, :]
        speed = np.sqrt(np.maximum(edges - sign * q, 0.0) * two_decel) - offset
        # the margin narrows the bound where it is not 0 (standing still is always allowed)
        bound = np.maximum(np.clip(speed, 0.0, self.dq_max) - margin, 0.0)
        return -bound[..., 1, :], bound[..., 0, :]

    def tcp_twist(self, q, dq) -> np.ndarray:
        """The TCP's twist (m/s, rad/s; linear first, base-aligned axes) at ``q`` moving at ``dq``."""
        return self.jacobian(q) @ np.asarray(dq, float)

    def tcp_drift(self, q, dq) -> np.ndarray:
        """The TCP's acceleration at ``q`` moving at ``dq`` with no joint acceleration, ``J̇(q, q̇) q̇``
        (m/s², rad/s²; linear first, base-aligned axes: the point's classical acceleration)."""
        v = np.zeros(self.model.nv)
        v[self._q_index] = dq
        pin.forwardKinematics(self.model, self.data, self._pin_q(q), v, np.zeros(self.model.nv))
        return pin.getFrameClassicalAcceleration(self.model, self.data, self.tcp_frame_id, pin.LOCAL_WORLD_ALIGNED).vector

    def within_limits(self, q) -> bool:
        q = np.asarray(q, float)
        return bool(np.all(q >= self.q_min) and np.all(q <= self.q_max))
