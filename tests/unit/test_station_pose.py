"""Hand pose (continuity through a pinch), the occlusion hand model, and gripper hysteresis."""

from __future__ import annotations

import numpy as np
import pytest

from operator_station.config import GripperConfig
from operator_station.pose import INDEX, PALM, THUMB, GripperHysteresis, HandModel, aperture, hand_pose
from operator_station.cameras.truth import GloveState
from operator_station.sim.glove import NEUTRAL_ORIENTATION, glove_markers
from shared.geometry import matrix_from_rotation_vector, rotation_angle_rad

R0 = NEUTRAL_ORIENTATION @ matrix_from_rotation_vector([0.3, -0.2, 0.4])
P0 = np.array([0.02, -0.03, 1.1])


def _markers(aperture_m: float, R=R0, p=P0) -> np.ndarray:
    return glove_markers(GloveState(p, R, aperture_m))


def test_pose_is_continuous_through_a_pinch_and_defined_when_tips_touch():
    apertures = np.concatenate([np.linspace(0.085, 0.0, 86), np.linspace(0.0, 0.085, 86)])
    R_prev, rotations = None, []
    for a in apertures:
        _, R_prev = hand_pose(_markers(a), previous_R=R_prev)
        rotations.append(R_prev)
    steps = [np.degrees(rotation_angle_rad(a, b)) for a, b in zip(rotations, rotations[1:])]
    assert max(steps) < 0.5
    assert all(np.degrees(rotation_angle_rad(R, R0)) < 0.5 for R in rotations)
    # tips exactly together and nothing else to go by: still a rotation, fingers along x
    _, R = hand_pose(_markers(0.0))
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R[:, 0], R0[:, 0], atol=1e-12)


def test_palm_normal_gives_the_roll_while_pinched():
    """Rolling the pinched hand about its finger axis: the markers cannot tell, the palm normal can."""
    R_prev = R0
    for roll in np.linspace(0.0, 0.6, 20):
        R = R0 @ matrix_from_rotation_vector([roll, 0.0, 0.0])
        _, R_est = hand_pose(_markers(0.002, R), palm_normal=R[:, 2], previous_R=R_prev)
        assert rotation_angle_rad(R_est, R) < np.radians(2.0)
        R_prev = R_est
    # the ideal normal agrees with the open hand's triangle: still exact
    _, R_est = hand_pose(_markers(0.08), palm_normal=R0[:, 2], previous_R=R0)
    np.testing.assert_allclose(R_est, R0, atol=1e-9)


def test_degenerate_markers_are_refused():
    with pytest.raises(ValueError, match="no hand axis"):
        hand_pose(np.array([[0, 0, 1.0], [0.01, 0, 1.0], [-0.01, 0, 1.0]]))


def test_gripper_hysteresis():
    g = GripperHysteresis(GripperConfig(close_below_m=0.04, open_above_m=0.055))
    sequence = [0.08, 0.05, 0.041, 0.039, 0.05, 0.054, float("nan"), 0.056, 0.045, 0.03]
    assert [g.update(a) for a in sequence] == [False, False, False, True, True, True, True, False, False, True]
    assert aperture(_markers(0.07)) == pytest.approx(0.07)


def _observed(model: HandModel, t: float, a: float, R=R0, p=P0) -> np.ndarray:
    markers = _markers(a, R, p)
    _, R_est = hand_pose(markers)
    model.observe(t, markers, R_est, np.ones(3, bool))
    return markers


def test_hand_model_follows_a_pinch_behind_an_occlusion():
    """The index tip is hidden while the hand pinches: it is predicted from palm and thumb."""
    model = HandModel()
    _observed(model, 0.0, 0.085)
    for i, a in enumerate(np.linspace(0.085, 0.02, 10), start=1):
        z = _markers(a)
        truth = z[INDEX].copy()
        z[INDEX] = np.nan
        detected = np.array([True, True, False])
        bridged = model.complete(i / 30, z, detected, palm_normal=R0[:, 2])
        assert bridged.tolist() == [False, False, True]
        assert np.linalg.norm(z[INDEX] - truth) < 0.003
        _, R = hand_pose(z, R0[:, 2], R0)
        model.observe(i / 30, z, R, detected)


def test_hand_model_turns_with_the_seen_markers_and_moves_with_one():
    model = HandModel()
    _observed(model, 0.0, 0.07)
    R1 = R0 @ matrix_from_rotation_vector([0.0, 0.0, 0.15])  # turned in the palm plane
    z = _markers(0.07, R1, P0 + [0.01, 0, 0])
    truth = z[PALM].copy()
    z[PALM] = np.nan
    model.complete(0.1, z, np.array([False, True, True]))
    assert np.linalg.norm(z[PALM] - truth) < 0.003
    z = _markers(0.07, R0, P0 + [0.02, 0.01, 0])
    truth = z.copy()
    z[[PALM, THUMB]] = np.nan
    model.complete(0.2, z, np.array([False, False, True]))
    np.testing.assert_allclose(z, truth, atol=0.003)
    assert not model.complete(0.3, z, np.zeros(3, bool)).any()
