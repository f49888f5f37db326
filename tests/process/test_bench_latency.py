"""``hmi-bench latency``: the stage stamps of every move are in the path's order, and the physical
limit is Ruckig's earliest start at the arm's limits plus half a frame (the timing targets are the
benchmark's, not a test's)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from experiment.bench import latency_budget
from experiment.bench.latency_budget import STAGES, earliest_time_s, limit_s, ordered, path_limits, summary
from robot_site.mapping.lead import cartesian_limits
from robot_site.kinematics.loader import load_robot


def _bench(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "experiment.bench.registry", "latency", *args],
                          capture_output=True, text=True, timeout=timeout)


def test_every_move_on_the_kinematic_driver_is_stamped_stage_by_stage_in_order(tmp_path):
    picture = tmp_path / "waterfall.png"
    result = _bench("--drivers", "kinematic", "--pairs", "1", "--picture", str(picture))
    assert result.returncode == 0, result.stderr[-3000:]
    doc = json.loads(result.stdout)
    for motion in (doc["kinematic"], doc["kinematic"]["reach"]):
        assert motion["moves"] == 2 and motion["missed"] == 0 and motion["out_of_order"] == 0
        stages = motion["stages"]
        assert list(stages) == [s for s in STAGES if s != "libfranka_at_d"]  # the kinematic driver has no libfranka
        medians = [stages[s]["median_ms"] for s in stages]
        assert medians[0] >= 0.0 and medians == sorted(medians)
        assert all(s["p95_ms"] >= s["median_ms"] for s in stages.values())
        assert motion["median_ms"] == stages["arm_at_d"]["median_ms"]
        # the limit: Ruckig's start at the FR3's limits (>= the bound of its slowest direction) + half a frame
        assert motion["limit_ms"] > 1e3 * 0.5 / doc["camera_hz"]
        assert motion["latency_over_limit"] == pytest.approx(motion["median_ms"] / motion["limit_ms"], abs=0.01)
    assert doc["kinematic"]["violations"] == 0 and doc["kinematic"]["fault"] is None
    assert doc["franka_over_kinematic"] is None and "franka" not in doc
    assert picture.stat().st_size > 10_000 and doc["picture"] == str(picture)


def test_bad_arguments_are_refused_before_anything_runs():
    for args in (["--drivers", "kinematic,ur5"], ["--pairs", "0"], ["--speed", "-1"], ["--distance-mm", "50"]):
        result = _bench(*args, timeout=30.0)
        assert result.returncode == 2 and "hmi-bench latency:" in result.stderr, (args, result.stderr[-500:])
        assert result.stdout == ""


def _closed_form_start_s(v: float, a: float, j: float, d: float) -> float:
    """The time a jerk-limited start from rest reaches ``d`` while still accelerating (below
    ``v``): jerk ``j`` up to ``a`` over ``a/j``, then ``a``."""
    t1 = a / j
    if j * t1**3 / 6.0 >= d:
        return (6.0 * d / j) ** (1.0 / 3.0)
    x1, v1 = j * t1**3 / 6.0, a * t1 / 2.0
    tau = (-v1 + np.sqrt(v1 * v1 + 2.0 * a * (d - x1))) / a
    assert v1 + a * tau < v - a * a / (2.0 * j)  # the profile has not begun to level off yet
    return t1 + tau


@pytest.mark.parametrize("name", ["fr3", "grb3016"])
def test_the_limit_is_ruckigs_earliest_start_at_the_arms_limits_plus_half_a_frame(name):
    model = load_robot(name)
    forward = np.array([1.0, 0.0, 0.0])
    v, a, j = path_limits(model, model.q_home, forward)
    slowest = cartesian_limits(model, model.q_home, angular=False)
    assert v >= slowest[0] * 0.999 and a >= slowest[1] * 0.999 and j >= slowest[2] * 0.999
    d = 0.5e-3
    t = earliest_time_s(model, model.q_home, forward, d)
    assert t == pytest.approx(_closed_form_start_s(v, a, j, d), rel=1e-6)
    assert limit_s(model, model.q_home, forward, d, 30.0) == pytest.approx(t + 0.5 / 30.0)
    # at full speed far away: the start's extra time over cruising is bounded by the profile
    far = earliest_time_s(model, model.q_home, forward, 2.0)
    assert 2.0 / v < far < 2.0 / v + a / j + v / a


def test_stamps_are_ordered_only_along_the_path_and_the_summary_counts_what_was_missed():
    good = {"capture": 0.01, "published": 0.011, "intake": 0.013, "mapping": 0.015, "ruckig_start": 0.015,
            "command_at_d": 0.04, "arm_at_d": 0.04}
    assert ordered(good)
    assert not ordered({**good, "intake": 0.0105})  # taken before it was published
    assert not ordered({**good, "capture": -0.001})  # captured before the hand moved
    missed = {k: v for k, v in good.items() if k != "arm_at_d"}
    figures = summary([{"stamps": good, "limit_s": 0.02}, {"stamps": missed, "limit_s": 0.02}])
    assert figures["moves"] == 1 and figures["missed"] == 1 and figures["out_of_order"] == 0
    assert figures["median_ms"] == 40.0 and figures["limit_ms"] == 20.0 and figures["latency_over_limit"] == 2.0
    assert set(figures["stages"]) == set(good) and latency_budget.MOVED_M > 0


def test_a_lockstep_move_is_stamped_in_order_from_franky_sims_start_posture():
    """``--lockstep``'s one move (simulated clock): every stage from the capture on, in order, the
    capture within a frame of the onset, and the limit computed at the posture it starts from;
    that posture is franky-sim's own start."""
    from experiment.bench import latency_lockstep
    from experiment.franka_sim import START_Q_RAD
    from robot_site.config import SiteConfig

    franky_sim = pytest.importorskip("franky_sim")
    assert START_Q_RAD == tuple(franky_sim.DEFAULT_INITIAL_JOINT_POS)
    model = load_robot("fr3")
    config = SiteConfig()
    config.robot.model = "fr3"
    move = latency_lockstep.one_move(model, config, np.asarray(START_Q_RAD), 0.1, 0.4, 0.5, 0.5e-3, 500.0, 30.0)
    stamps = move["stamps"]
    assert list(stamps) == ["capture", "mapping", "ruckig_start", "command_at_d", "arm_at_d"]
    assert ordered(stamps) and 0.0 <= stamps["capture"] < 1.0 / 30.0
    assert move["limit_s"] == pytest.approx(limit_s(model, np.asarray(START_Q_RAD), np.array([1.0, 0.0, 0.0]), 0.5e-3, 30.0), rel=0.05)
