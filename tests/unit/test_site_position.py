"""The position mapping (the paper's baseline, §6): the TCP target is the reference pose plus the
hand's displacement, 1:1, re-referenced when tracking restarts; same IK, Ruckig and limits."""

from __future__ import annotations

import numpy as np

from shared.geometry import matrix_from_rotation_vector, quat_from_matrix
from shared.messages import Mode
from tests.support.site import Rig

P0 = np.array([0.0, 0.0, 0.8])  # hand at rest, console frame


def _ramp(delta, t_move):
    delta = np.asarray(delta, float)
    return lambda t: P0 + delta * min(t / t_move, 1.0)


def test_position_mapping_moves_the_tcp_1_to_1_with_no_dead_band():
    rig = Rig(mapping="position", camera=False)
    rig.run(0.3, lambda t: P0)
    start = rig.ee()
    # 0.3 mm in 1 s: a velocity mapping's dead band (10 mm/s) would drop all of it
    rig.run(2.0, _ramp([0.0003, 0.0, 0.0], 1.0))
    np.testing.assert_allclose(rig.ee()[:3, 3] - start[:3, 3], rig.R_bc @ [0.0003, 0, 0], atol=2e-5)
    # 0.25 m in 0.3 s: the arm trails the virtual pose, yet the whole
    # displacement arrives (the target is absolute, not integrated)
    delta = np.array([0.15, -0.1, -0.15])
    rig.run(3.0, lambda t: P0 + [0.0003, 0, 0] + delta * min(t / 0.3, 1.0))
    np.testing.assert_allclose(rig.ee()[:3, 3] - start[:3, 3], rig.R_bc @ (delta + [0.0003, 0, 0]), atol=1e-4)
    np.testing.assert_allclose(rig.ee()[:3, :3], start[:3, :3], atol=1e-5)
    assert rig.driver.violations == 0


def test_position_mapping_turns_the_tool_by_the_hand_rotation_in_the_base_frame():
    rig = Rig(mapping="position", camera=False)
    rig.run(0.3, lambda t: P0)
    start = rig.ee()
    turn_c = np.array([0.0, 0.0, 0.3])  # console z, the optical axis: base −z
    q = lambda t: tuple(quat_from_matrix(matrix_from_rotation_vector(turn_c * min(t, 1.0))))  # noqa: E731
    for k in range(60):
        t = k / 30
        rig.step(rig.sample(P0, orientation=q(t)))
        for _ in range(round(500 / 30) - 1):
            rig.step()
    rig.run(1.0)  # a dropout: HOLD, the pose stays
    expected = matrix_from_rotation_vector(rig.R_bc @ turn_c) @ start[:3, :3]
    np.testing.assert_allclose(rig.ee()[:3, :3], expected, atol=1e-4)
    np.testing.assert_allclose(rig.ee()[:3, 3], start[:3, 3], atol=1e-4)


def test_position_mapping_re_references_when_tracking_restarts():
    rig = Rig(mapping="position", camera=False)
    rig.run(0.3, lambda t: P0)
    rig.run(1.0, _ramp([0.05, 0.0, 0.0], 0.5))
    held = rig.ee()[:3, 3].copy()
    # the hand leaves the view, moves 0.2 m and comes back: no jump towards it
    away = P0 + [0.25, 0.1, -0.1]
    for _ in range(15):  # 0.5 s of samples from a station that has lost the glove
        rig.step(rig.sample(away, tracking=False))
        for _ in range(round(500 / 30) - 1):
            rig.step()
    assert rig.controller.mode == Mode.HOLD
    trace = rig.run(1.0, lambda t: away, record=True)
    assert rig.controller.mode == Mode.TRACK
    assert np.max(np.linalg.norm(trace - held, axis=1)) < 1e-4
    # and from there the hand's displacement again, 1:1
    rig.run(2.0, lambda t: away + np.array([0.0, 0.04, 0.0]) * min(t / 0.5, 1.0))
    np.testing.assert_allclose(rig.ee()[:3, 3] - held, rig.R_bc @ [0, 0.04, 0], atol=1e-4)
    assert rig.driver.violations == 0
