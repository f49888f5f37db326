"""``hmi-bench site``'s collision section: what collision checking and avoidance cost per cycle.

Per arm (:data:`experiment.arms.ARMS`: the shipped GRB3016, PUMA 560 and FR3, example-robot-data's
UR5 and Panda), in the same run:

* the control step (:meth:`SiteController.step`, direct mapping, kinematic world, the hand on the
  5 cm circle at 30 Hz) timed cycle by cycle with ``safety.collision`` on and off, and their
  difference: the cost of the check plus the damper at that posture;
* the collision model's ``update`` alone (every active pair's distance, the rate rows of the
  pairs within the slow-down margin) at random postures within the joint limits (fixed seed), so
  postures near the table and near the arm itself are in it too.

The aim: the check fits every 500 Hz cycle, ≤ 100 µs.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from experiment.arms import arm_model
from experiment.bench.site_loop import SimulatedSite, simulated_site, timed_steps
from experiment.bench.stats import stats_us

log = logging.getLogger("hmi.bench.site")

#: the aim: the check's cost per cycle (µs)
MAX_CHECK_US = 100.0
#: random postures for the collision model alone
POSTURES = 2000


def _check_alone(controller, postures: int) -> dict:
    safety, model = controller.safety, controller.model
    rng = np.random.default_rng(0)
    qs = rng.uniform(model.q_min, model.q_max, size=(postures, model.n))
    times, near = np.empty(postures), 0
    for k, q in enumerate(qs):
        start = time.perf_counter()
        proximity = safety.collision.update(q, False, safety.config.slowdown_margin_m)
        times[k] = time.perf_counter() - start
        near += len(proximity.clearance_m)
    return {**stats_us(times, "max_us", "n"), "near_pairs_mean": round(near / postures, 2)}


def compare(arms: list[str], cycles: int) -> dict:
    """Per arm: step on/off, their ratio and difference, and the check alone (module docstring)."""
    out = {}
    for name in arms:
        log.info("collision checking on %s: %d cycles on and off", name, cycles)
        runs = {}
        for collision in (True, False):
            _, controller = simulated_site(SimulatedSite(arm_model(name), "direct", "kinematic", collision), 500.0)
            times = timed_steps(controller, cycles)[100:]
            runs[collision] = (controller, stats_us(times, "max_us", "n"))
        (on, step_on), (_, step_off) = runs[True], runs[False]
        check = _check_alone(on, POSTURES)
        out[name] = {
            "pairs": len(on.safety.collision.pairs),
            "step_collision_on": step_on,
            "step_collision_off": step_off,
            "step_on_to_off_ratio": round(step_on["median_us"] / step_off["median_us"], 3),
            "step_difference_median_us": round(step_on["median_us"] - step_off["median_us"], 1),
            "check_alone_random_postures": check,
            "check_fits_500hz": check["median_us"] <= MAX_CHECK_US and check["p99_us"] <= MAX_CHECK_US,
            "mode_at_end": on.mode,
        }
    return {"aim_check_us": MAX_CHECK_US, "arms": out}
