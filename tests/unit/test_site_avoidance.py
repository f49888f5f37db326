"""Collision avoidance in the motion (robot_site/safety/motion_safety.py): the operator drives the arm at the
table, a link toward the table and the tool at the arm's own base; the arm stops at least each
pair's stop margin short of contact and moves away freely afterwards. A random hand stream
(hypothesis) never brings it into contact.

Every check is independent of the site's collision code: plain ``coal.distance`` on geometry
rebuilt from the driver's joint positions (tests/support/collision.py: each of the URDF's meshes
replaced by its own convex hull, computed there, not the site's one hull per link; the DH capsules
from forward kinematics). A hull contains its mesh, so a margin held on the hulls holds on the
meshes.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from experiment.arms import arm_model
from robot_site.config import SiteConfig
from robot_site.safety.collision import PairKind
from shared.geometry import quat_from_matrix
from shared.messages import Mode, SlowDown
from tests.support.collision import smallest_per_kind
from tests.support.site import Rig

P0 = np.array([0.0, 0.0, 0.8])  # hand at rest, console frame
ARMS = ("grb3016", "puma560", "ur5", "panda")
SPEED_M_S = 0.25  # the hand's speed along a drive
CHECK_EVERY = 8  # cycles between two independent checks (16 ms: the TCP moves < 8 mm)
#: drives: TCP direction (base frame), how far the hand asks (m), tool rotation (base-frame axis·angle, rad)
DRIVES = {
    "tcp_down_at_the_table": ((0.0, 0.0, -1.0), 0.6, (0.0, 0.0, 0.0)),
    "a_link_down_at_the_table": ((1.0, 0.0, -1.0), 0.8, (0.0, -1.2, 0.0)),  # tool tilted out, wrist low
    "tool_at_the_base": ((-1.0, 0.0, 0.0), 0.8, (0.0, 0.0, 0.0)),
}
#: which kind of pair each drive must bring within its slow-down margin
ENGAGES = {"tcp_down_at_the_table": PairKind.TOOL_TABLE, "a_link_down_at_the_table": PairKind.SCENE,
           "tool_at_the_base": PairKind.SELF}


def _config() -> SiteConfig:
    """Defaults, with the workspace box and the floor clearance out of the way: only the
    collision model stands between the hand and contact."""
    config = SiteConfig()
    config.safety.workspace_x_m = config.safety.workspace_y_m = (-3.0, 3.0)
    config.safety.workspace_z_m = (-3.0, 3.0)
    config.control.floor_clearance_m = 0.0
    return config


def _margins(config: SiteConfig) -> dict[PairKind, float]:
    s = config.safety
    return {PairKind.SELF: s.self_stop_margin_m, PairKind.SCENE: s.scene_stop_margin_m,
            PairKind.TOOL_TABLE: s.tool_table_stop_margin_m}


class Drive:
    """Steps a rig along a hand path, checking the driver's joints independently every few cycles."""

    def __init__(self, rig: Rig):
        self.rig = rig
        self.smallest = {kind: np.inf for kind in PairKind}
        self.engaged: set[PairKind] = set()
        self.slowed: set[SlowDown] = set()
        self.steps = 0

    def run(self, duration_s: float, path) -> None:
        rig, collision = self.rig, self.rig.controller.safety.collision
        margin = rig.config.safety.slowdown_margin_m
        for k in range(int(round(duration_s * rig.config.control.rate_hz))):
            position, orientation = path(k * rig.dt)
            sample = rig.sample(position, orientation=orientation) if k % 17 == 0 else None
            rig.step(sample)
            self.slowed.update(rig.controller.out.slowed)
            self.steps += 1
            if self.steps % CHECK_EVERY:
                continue
            q = rig.driver.q.copy()
            holding = rig.controller.gripper_closed
            for kind, d in smallest_per_kind(rig.model, rig.config.safety, collision.pairs, q, holding).items():
                self.smallest[kind] = min(self.smallest[kind], d)
            near = collision.update(q, holding, margin)
            self.engaged.update(p.kind for p in collision.pairs if p.name in near.names)


def _hand(direction_base, distance_m: float, rotation_base, R_bc: np.ndarray, turn_s: float = 1.5):
    """The hand path: turn the tool by ``rotation_base`` over ``turn_s``, then move along
    ``direction_base`` (normalised) by ``distance_m`` at :data:`SPEED_M_S`, then stay."""
    u = np.asarray(direction_base, float)
    u = R_bc.T @ (u / np.linalg.norm(u))
    w = R_bc.T @ np.asarray(rotation_base, float)

    def path(t: float):
        turn = pin.exp3(w * min(t / turn_s, 1.0))
        along = float(np.clip((t - turn_s) * SPEED_M_S, 0.0, distance_m))
        return P0 + u * along, tuple(quat_from_matrix(turn).tolist())

    return path, u


#: a link down at the table, per arm: reaching out and down with the tool tilted out (the UR5's
#: wrist comes down), or in toward the base and down with the tool tilted in (the forearm comes
#: down): tilted out, the GRB3016's, the PUMA 560's and the Panda's wrists line up and the
#: singularity slow-down stops them first
LINK_DOWN = {"grb3016": ((-1.0, 0.0, -1.0), 0.8, (0.0, 0.8, 0.0)), "puma560": ((-1.0, 0.0, -1.0), 0.8, (0.0, 0.8, 0.0)),
             "panda": ((-1.0, 0.0, -1.0), 0.8, (0.0, 0.8, 0.0))}
#: (arm, drive) pairs: every drive on every arm but the PUMA 560's tool at its base, which its
#: joint limits stop with 50 mm to spare before any pair comes within its slow-down margin
CASES = [(arm, drive) for arm in ARMS for drive in DRIVES if (arm, drive) != ("puma560", "tool_at_the_base")]


@pytest.mark.slow
@pytest.mark.parametrize("arm, drive", CASES)
def test_a_drive_at_the_cell_or_the_arm_stops_short_and_backs_off_freely(arm, drive):
    direction, distance_m, rotation = LINK_DOWN.get(arm, DRIVES[drive]) if drive == "a_link_down_at_the_table" \
        else DRIVES[drive]
    config = _config()
    rig = Rig(robot=arm_model(arm), mapping="direct", camera=False, config=config)
    path, u = _hand(direction, distance_m, rotation, rig.R_bc)
    check = Drive(rig)
    check.run(0.3, lambda t: (P0, (1.0, 0.0, 0.0, 0.0)))
    drive_s = 1.5 + distance_m / SPEED_M_S + 1.0
    check.run(drive_s, path)
    stopped = rig.ee()[:3, 3].copy()
    report = (f"{arm} {drive}: smallest distances {({k.value: round(v * 1e3, 2) for k, v in check.smallest.items()})} mm,"
              f" engaged {sorted(k.value for k in check.engaged)}, slowed {sorted(check.slowed)}")
    print(report)
    assert rig.controller.mode == Mode.TRACK and rig.driver.violations == 0, report
    assert ENGAGES[drive] in check.engaged, f"the drive never came within the slow-down margin: {report}"
    assert SlowDown.COLLISION in check.slowed, report
    for kind, margin in _margins(config).items():
        assert check.smallest[kind] >= margin, f"{kind.value} pair inside its {margin * 1e3:g} mm stop margin: {report}"
    # backing off along the way it came: free, at once
    end_position, end_orientation = path(drive_s)
    check.run(1.5, lambda t: (end_position - u * min(t * SPEED_M_S, 0.1), end_orientation))
    back = float((stopped - rig.ee()[:3, 3]) @ (rig.R_bc @ u))
    assert back >= 0.09, f"backed off only {back * 1e3:.1f} mm of the hand's 100 mm: {report}"


waypoint = st.tuples(*(st.floats(-0.45, 0.45) for _ in range(3)))


@pytest.mark.slow
@pytest.mark.parametrize("arm", ARMS)
@settings(max_examples=4, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(waypoints=st.lists(waypoint, min_size=3, max_size=3), grips=st.lists(st.booleans(), min_size=3, max_size=3))
def test_a_random_hand_stream_never_brings_the_arm_into_contact(arm, waypoints, grips):
    """Random hand positions up to 0.45 m from the start (beyond the table, into the arm), moved
    to at 0.5 m/s, the gripper closing and opening at random: no pair ever in contact. Four
    streams an arm: the drives above bring each kind of pair within its margin on purpose, and
    test_site_mujoco.py drives four arms at the table and the base under MuJoCo's own distances."""
    _stream_never_in_contact(arm, waypoints, grips)


@pytest.mark.parametrize("waypoint", [(0.0, 0.327, -0.089), (0.0, 0.375, -0.125)])
def test_a_gripper_closed_with_the_tcp_folded_at_the_base_holds_nothing_inside_the_arm(waypoint):
    """The streams hypothesis found on the GRB3016: the open gripper driven down at the base,
    stopped by the tool's margin, then closed. The held object's box must not start inside the
    base or the shoulder (its pairs with the arm itself count with the gripper open too)."""
    _stream_never_in_contact("grb3016", [waypoint, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)], [False, True, False])


def _stream_never_in_contact(arm: str, waypoints, grips) -> None:
    config = _config()
    rig = Rig(robot=arm_model(arm), mapping="direct", camera=False, config=config)
    check = Drive(rig)
    start = P0
    for target, grip in zip(waypoints, grips):
        target = P0 + np.asarray(target)
        duration = max(float(np.linalg.norm(target - start)) / 0.5, 0.1)
        segment_start = start

        def path(t, a=segment_start, b=target, d=duration):
            return a + (b - a) * min(t / d, 1.0), (1.0, 0.0, 0.0, 0.0)

        rig_sample = rig.sample
        rig.sample = lambda p, _grip=grip, **kw: rig_sample(p, grip_closed=_grip, **kw)
        check.run(duration + 0.5, path)
        rig.sample = rig_sample
        start = target
    report = f"{arm}: smallest distances {({k.value: round(v * 1e3, 2) for k, v in check.smallest.items()})} mm"
    assert rig.driver.violations == 0 and rig.controller.mode == Mode.TRACK, report
    assert min(check.smallest.values()) > 0.0, f"contact: {report}"
