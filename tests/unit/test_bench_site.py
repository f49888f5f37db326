"""``hmi-bench site``: the arm it runs on (``--model``, the benchmark arms' short names too) and
the bare stack it divides the step by (the timing targets are the benchmark's, not a test's)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from experiment.arms import example_urdf
from experiment.bench import site
from experiment.bench.site_bare import bare_cycles
from robot_site.kinematics.loader import load_robot


def _args(model: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    site.configure(parser)
    return parser.parse_args(["--model", model])


def test_model_takes_a_benchmark_arms_short_name_or_passes_a_robot_through():
    try:
        ur5 = example_urdf("ur5_robot.urdf")
    except LookupError as exc:
        pytest.skip(str(exc))
    assert site._site(_args("ur5")).model == str(ur5)
    assert site._site(_args("puma560")).model == "puma560"
    assert site._site(_args("/some/arm.urdf")).model == "/some/arm.urdf"


def test_the_bare_stack_is_timed_cycle_by_cycle_after_its_warm_up():
    model = load_robot("grb3016")
    out = bare_cycles(model, model.q_home, 0.002, 300)
    assert out["n"] == 270  # the first tenth is warm-up
    assert 0.0 < out["median_us"] <= out["p99_us"]
    assert np.isfinite(out["p99_us"])
