"""The site's description of its robot, answered on the Zenoh queryable ``hmi/<robot>/model``.

:func:`describe` turns the site's :class:`~robot_site.kinematics.model.RobotModel` (a DH table, paper
§5.2, or a URDF, both through Pinocchio), its EE camera settings and its cell into a
:class:`shared.robot_description.RobotDescription`: the kinematic tree as Pinocchio holds it
(joint placements and axes, the flange and TCP frames), the joint limits, the source table (DH
rows or the URDF text), the EE camera's mount and field of view, table and block size. A viewer
(the operator page) draws the arm from it at each ``RobotState``'s joint positions.

:class:`ModelServer` declares the queryable and replies with the encoded description, which
is built and validated once, when the site starts.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pinocchio as pin

from robot_site.camera.ee_camera import mount_transform
from robot_site.config import EECameraConfig
from robot_site.kinematics.model import RobotModel
from robot_site.worlds.base import BLOCK_SIZE_M
from shared import keys
from shared import robot_description as rd
from shared.geometry import quat_from_matrix

log = logging.getLogger(__name__)

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


def _placement(T: np.ndarray) -> rd.Placement:
    return rd.Placement(xyz_m=tuple(float(x) for x in T[:3, 3]),
                        wxyz=tuple(float(x) for x in quat_from_matrix(T[:3, :3])))


def _joint_motion(jm) -> tuple[str, tuple[float, float, float]]:
    """(type, unit axis) of a 1-DOF Pinocchio joint; ValueError for another kind."""
    short = jm.shortname().removeprefix("JointModel")
    if short in ("RX", "RY", "RZ", "PX", "PY", "PZ"):
        return ("revolute" if short[0] == "R" else "prismatic"), _AXES[short[1]]
    if short in ("RevoluteUnaligned", "PrismaticUnaligned"):
        axis = np.asarray(jm.extract().axis, float)
        return ("revolute" if short.startswith("R") else "prismatic"), tuple(float(x) for x in axis / np.linalg.norm(axis))
    raise ValueError(f"joint kind {short} cannot be described (revolute or prismatic joints only)")


def describe(model: RobotModel, robot: str, camera: EECameraConfig | None = None,
             urdf_path: str | Path | None = None) -> rd.RobotDescription:
    """The description of ``model`` as robot ``robot`` (module docstring)."""
    pm = model.model
    state_index = {int(q): i for i, q in enumerate(model._q_index)}
    joints, limits = [], list(zip(model.q_min, model.q_max, model.dq_max, model.ddq_max, model.dddq_max))
    for j in range(1, pm.njoints):
        jm = pm.joints[j]
        kind, axis = _joint_motion(jm)
        k = state_index[jm.idx_q]
        q_min, q_max, dq, ddq, dddq = (float(x) for x in limits[k])
        joints.append(rd.Joint(name=pm.names[j], type=kind, parent=int(pm.parents[j]) - 1,
                               placement=_placement(pm.jointPlacements[j].homogeneous), axis=axis,
                               state_index=k, q_min=q_min, q_max=q_max, dq_max=dq, ddq_max=ddq, dddq_max=dddq))

    def fixed(frame_id: int) -> rd.FixedFrame:
        frame = pm.frames[frame_id]
        return rd.FixedFrame(parent=int(frame.parentJoint) - 1, placement=_placement(frame.placement.homogeneous))

    links = ()
    if urdf_path is not None:  # URDF links: Pinocchio's body frames
        links = tuple(rd.LinkFrame(name=f.name, parent=int(f.parentJoint) - 1,
                                   placement=_placement(f.placement.homogeneous))
                      for f in pm.frames if f.type == pin.FrameType.BODY)[:4 * rd.MAX_JOINTS]
    spec, cell = model.spec, model.cell
    dh = None
    if urdf_path is None:
        dh = tuple(rd.DHRow(*(float(x) for x in joint.dh())) for joint in spec.joint)
    ee_camera = None
    if camera is not None:
        ee_camera = rd.CameraView(mount=_placement(mount_transform(camera)), width_px=camera.width_px,
                                  height_px=camera.height_px, fx_px=camera.fx_px, fy_px=camera.fy_px)
    return rd.validate(rd.RobotDescription(
        robot=keys.check_robot_id(robot), name=model.name, description=spec.description[:256],
        nominal_estimate=model.nominal_estimate, kinematics="dh" if dh is not None else "urdf",
        joints=tuple(joints), flange=fixed(model.flange_frame_id), tcp=fixed(model.tcp_frame_id),
        home_q_rad=tuple(float(x) for x in model.q_home),
        cell=rd.Cell(table_z_m=float(cell.table_z_m), region_x_m=tuple(cell.region_x_m),
                     region_y_m=tuple(cell.region_y_m), block_size_m=BLOCK_SIZE_M),
        ee_camera=ee_camera, dh=dh, urdf=None if urdf_path is None else Path(urdf_path).read_text(), links=links,
    ))


class ModelServer:
    """Answers ``get`` on ``hmi/<robot>/model`` with ``description`` (encoded once)."""

    def __init__(self, session, description: rd.RobotDescription):
        self.key = keys.model(description.robot)
        self.payload = rd.encode(description)
        self.queries = 0
        self._queryable = session.declare_queryable(self.key, self._on_query)
        log.info("robot description of %s (%s, %d joints, %d B) on queryable %s", description.name,
                 description.kinematics, len(description.joints), len(self.payload), self.key)

    def _on_query(self, query) -> None:
        self.queries += 1
        try:
            query.reply(self.key, self.payload)
        except Exception:  # a querier that went away must not take the queryable down
            log.exception("could not answer a query on %s", self.key)

    def close(self) -> None:
        self._queryable.undeclare()
