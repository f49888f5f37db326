"""The simulated operator's workspace, peak speed and clutching (frozen before the AMT study)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from experiment.trial import Trace, phase_times
from operator_station.sim.human import GLOVE_HALF_SIZE_M, HOME, OperatorParameters, fitts_duration_s, workspace
from operator_station.sim.operator import SimulatedOperator
from shared.messages import SceneState

PARAMS = OperatorParameters()


def _scene(seq: int, ee, block, **claws) -> SceneState:
    """A scene at 50 Hz; ``claws``: ``gripper_closed``, ``grasped``, ``gripper_opening_m``."""
    return SceneState(seq=seq, t=seq * 0.02, ee_position_m=tuple(ee), ee_orientation_wxyz=(0.0, 1.0, 0.0, 0.0),
                      block_position_m=tuple(block), block_yaw_rad=0.0, block_size_m=(0.18, 0.09, 0.05),
                      target_position_m=(0.5, 0.0, 0.0), target_yaw_rad=0.0,
                      **{"gripper_closed": False, "grasped": False, **claws})


def _hands(ee, block, seconds: float, seed: int = 7):
    """The operator's palm positions at 30 Hz in front of a still robot (the scene never changes)."""
    op = SimulatedOperator(seed=seed)
    palms, scene_seq = [], 0
    for k in range(int(seconds * 30)):
        t = k / 30
        while scene_seq * 0.02 <= t:
            op.observe(scene_seq * 0.02, _scene(scene_seq, ee, block))
            scene_seq += 1
        palms.append(np.asarray(op.step(t).palm_position_m))
    return op, np.array(palms)


def _in_view(p: np.ndarray) -> bool:
    tan_h, tan_v = np.tan(np.radians(PARAMS.camera_fov_deg) / 2)
    return abs(p[0]) - GLOVE_HALF_SIZE_M < p[2] * tan_h and abs(p[1]) - GLOVE_HALF_SIZE_M < p[2] * tan_v


def test_workspace_lies_inside_the_kinect_field_of_view():
    lo, hi = workspace(HOME, PARAMS)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    assert all(_in_view(c) for c in corners)
    np.testing.assert_allclose(hi[:3] - lo[:3], 2 * np.array(PARAMS.workspace_half_m))
    with pytest.raises(ValueError, match="field of view"):
        workspace(HOME, OperatorParameters(workspace_half_m=(0.5, 0.2, 0.15)))


def test_a_long_movement_is_made_at_no_more_than_the_peak_hand_speed():
    # 0.4 m to within 0.1 m: Fitts' law alone would give 0.1 + 0.15·log2(5) = 0.45 s
    assert fitts_duration_s(0.4, 0.1, PARAMS) == pytest.approx(1.875 * 0.4 / PARAMS.peak_hand_speed_m_s)
    assert fitts_duration_s(0.01, 0.001, PARAMS) == pytest.approx(0.1 + 0.15 * math.log2(11))


def test_a_movement_beyond_the_workspace_makes_the_operator_clutch_out_of_view():
    # the block 0.5 m to the robot's right: more than the workspace's 0.4 m across
    op, palms = _hands(ee=(0.4, 0.25, 0.3), block=(0.4, -0.25, 0.025), seconds=6.0)
    assert op.log.clutches.get("approach", 0) >= 1
    out = np.array([not _in_view(p) for p in palms])
    assert out.any(), "the hand must leave the camera's view"
    assert not out[-1] or not out[0], "and come back"
    lo, hi = workspace(HOME, PARAMS)
    seen = palms[~out]
    margin = 0.03  # motor noise (5 % of a movement) and tremor
    assert np.all(seen >= lo[:3] - margin) and np.all(seen <= hi[:3] + margin)
    # after the clutch it comes back in view and moves the way the robot must go (+x console is −y base)
    back = np.flatnonzero(out[:-1] & ~out[1:])
    assert len(back) >= 1 and palms[-1][0] > palms[back[0] + 1][0] + 0.05


def test_a_movement_inside_the_workspace_needs_no_clutch():
    # (only the first movement: in front of a robot that never moves, the operator's gain
    # estimate falls and its next movements grow)
    op, palms = _hands(ee=(0.4, 0.05, 0.2), block=(0.4, -0.05, 0.025), seconds=1.1)
    assert op.log.clutches == {} and all(_in_view(p) for p in palms)
    assert op.log.corrections.get("approach", 0) >= 1


def test_scale_fractions_and_phase_times_of_a_trial():
    trace = Trace(amt_scale=[0.5, 1.0, 2.0, None, 1.6, 0.79])
    assert trace.scale_fraction() == {"below_0.8": 0.4, "0.8_to_1.5": 0.2, "above_1.5": 0.4}
    assert Trace().scale_fraction() == {"below_0.8": 0.0, "0.8_to_1.5": 0.0, "above_1.5": 0.0}
    times = phase_times({"approach": 0.0, "descend": 2.5, "grasp": 4.0, "done": 9.0}, 9.0)
    assert times == {"approach": 2.5, "descend": 1.5, "grasp": 5.0}
    assert phase_times({"approach": 0.0, "descend": 2.5}, 7.0) == {"approach": 2.5, "descend": 4.5}


def test_a_closed_glove_leaving_the_view_keeps_the_gripper_closed():
    """A clutch while holding the block: the glove, pinched and turned, is lowered out of view and
    comes back; the station never reports the claws open (before the fix, this glove's bridged
    markers, extrapolated after it vanished, gave a 56 mm aperture and opened them)."""
    from operator_station.config import StationConfig
    from operator_station.pipeline import StationPipeline
    from operator_station.cameras.truth import GloveState
    from operator_station.sim.renderer import GloveRenderer
    from shared.geometry import matrix_from_rotation_vector

    config = StationConfig()
    renderer, station = GloveRenderer(config.camera.color, seed=2), StationPipeline(config)
    R = matrix_from_rotation_vector([0.0, 0.0, 0.6]) @ HOME.orientation
    pinched = lambda p: GloveState(palm_position_m=np.array(p), orientation=R,  # noqa: E731
                                   aperture_m=PARAMS.aperture_closed_m)
    # still, then lowered at 0.3 m/s (down is console +y), then out of view, then back
    path = ([pinched([-0.04, 0.0, 1.17])] * 10 + [pinched([-0.04, 0.01 * k, 1.17]) for k in range(10)]
            + [pinched([-0.04, 0.9, 1.17])] * 20 + [pinched([0.05, 0.05, 1.1])] * 20)
    estimates = [station.process(renderer.render(s, 1.0 + k / 30, k)) for k, s in enumerate(path)]
    assert estimates[19].tracking and estimates[19].grip_closed
    assert not any(e.tracking for e in estimates[36:40]), "out of view: not tracked (after lost_after_s)"
    assert estimates[-1].tracking
    assert all(e.grip_closed for e in estimates[10:])


def test_the_operator_judges_a_grasp_only_once_the_claws_look_still():
    """The claws are commanded closed at once but take 0.3 s to close on the block (MuJoCo's take
    about 0.1 s): an operator who judged them while they moved saw "closed, nothing held", opened
    the glove again and started over; one who waits until they look still sees the grasp."""
    op = SimulatedOperator(seed=3)
    op.phase, op._aperture_m = "grasp", PARAMS.aperture_closed_m  # the glove has just closed
    block = (0.4, 0.0, 0.025)
    for seq in range(100):  # 2 s of scenes at 50 Hz
        t = seq * 0.02
        closing = min(t / 0.3, 1.0)
        op.observe(t, _scene(seq, (0.4, 0.0, 0.025), block, gripper_closed=True, grasped=closing >= 1.0,
                             gripper_opening_m=0.13 - 0.04 * closing))
        op.step(t)
    assert op.phase == "lift" and not op.log.corrections.get("grasp"), (op.phase, op.log.corrections)
