"""``hmi-bench site``: the control cycle's compute time and the real-time loop's deadline misses.

1. Compute time: :meth:`SiteController.step` (modes, AMT, virtual pose, DLS IK on Pinocchio,
   Ruckig, position-limit braking, limit check, sim driver and its world (``--world``: kinematic
   or MuJoCo, whose camera cycles render offscreen); the EE camera on every
   ``rate/50``-th cycle) in simulated time, with a hand moving on a 5 cm circle at 30 Hz, timed
   cycle by cycle on ``perf_counter``. Quoted: median and p99 over all cycles, over the cycles
   without the camera, and over the camera cycles; plus the two big stages alone (``ik.solve``,
   ``VelocityTrajectory.update``), and the bare stack under them in the same run
   (:mod:`experiment.bench.site_bare`: Pinocchio's pose and Jacobian, a DLS solve, a Ruckig
   update) with the step's median over it (``step_over_bare``).
2. Deadline misses: the CLI's :class:`~robot_site.control.runtime.FixedRateLoop` at 500 Hz and at 1 kHz for
   ``--seconds`` each, running the same step plus the CLI's 50 Hz telemetry (RobotState and
   SceneState built and encoded), with samples arriving at 30 Hz
   (:func:`experiment.bench.site_loop.deadline_misses`). A miss is a cycle that ends after the
   next cycle's release.

3. Collision checking (:mod:`experiment.bench.site_collision`): per arm of ``--arms``, the step
   with ``safety.collision`` on and off in the same run, and the collision model alone.

Targets (:data:`TARGETS`), with the safety stage on: median ≤ 300 µs; misses ≤ 0.5 % at 500 Hz
and ≤ 1 % at 1 kHz; the collision check ≤ 100 µs per cycle, median and p99.

``--driver franka`` runs the site on the Franka driver against franky-sim instead, beside the
kinematic sim driver on the same FR3 model (:mod:`experiment.bench.site_franka`).
"""

from __future__ import annotations

import argparse
import logging
import time

import numpy as np

from experiment.arms import ARMS, arm_model
from experiment.bench import site_bare, site_collision
from experiment.bench.site_loop import SimulatedSite, deadline_misses, simulated_site, timed_steps
from experiment.bench.stats import stats_us
from robot_site.drivers.sim_config import WORLD_KINDS
from shared.geometry import matrix_from_rotation_vector

log = logging.getLogger("hmi.bench.site")

#: the step with the safety stage on, per 500 Hz cycle (docs/benchmarks.md); 1 kHz is a stretch
TARGETS = {"median_us": 300.0, "miss_pct_500hz": 0.5, "miss_pct_1khz": 1.0}


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--seconds", type=float, default=30.0,
                        help="real-time run per rate for the deadline-miss rate (default 30)")
    parser.add_argument("--cycles", type=int, default=20000, help="cycles timed for the compute time (default 20000)")
    parser.add_argument("--model", default="grb3016",
                        help=f"robot model: a shipped robot, a URDF's path, or one of {', '.join(ARMS)} "
                        "(ur5 and panda: example-robot-data's URDFs; default grb3016)")
    parser.add_argument("--mapping", default="amt", choices=["amt", "direct"], help="hand mapping (default amt)")
    parser.add_argument("--world", default="kinematic", choices=WORLD_KINDS,
                        help="simulated world the driver moves (default kinematic)")
    parser.add_argument("--arms", default=",".join(ARMS), metavar="A,B,...",
                        help=f"arms of the collision on/off comparison (default {','.join(ARMS)}; '' skips it)")
    parser.add_argument("--driver", default="sim", choices=["sim", "franka"],
                        help="sim (default) or franka: the FR3 driver on franky-sim (model fr3, --seconds, "
                        "--mapping) against the kinematic sim driver in the same run")


def _site(args: argparse.Namespace) -> SimulatedSite:
    return SimulatedSite(arm_model(args.model) if args.model in ARMS else args.model, args.mapping, args.world)


def _compute_time(args) -> dict:
    site, controller = simulated_site(_site(args), 500.0)
    every = max(1, round(500.0 / controller.config.camera.rate_hz))
    times = timed_steps(controller, args.cycles)
    camera = np.arange(args.cycles) % every == 0
    warm = np.arange(args.cycles) >= 100
    ik, traj, model = controller.ik, controller.trajectory, site.model
    q = controller.out.q.copy()
    pose = model.fk(q).copy()
    goal = pose.copy()  # 1 mm and 1 mrad off, about each axis
    goal[:3, 3] += [1e-3, -1e-3, 5e-4]
    goal[:3, :3] = matrix_from_rotation_vector([1e-3, 0.0, -1e-3]) @ pose[:3, :3]
    target = 0.1 * model.dq_max
    stage = {}
    for name, call in (("ik_solve", lambda: ik.solve(q, pose, goal)), ("ruckig_update", lambda: traj.update(target))):
        samples = []
        for _ in range(5000):
            start = time.perf_counter()
            call()
            samples.append(time.perf_counter() - start)
        stage[name] = stats_us(samples, "max_us", "n")
    step = stats_us(times[warm], "max_us", "n")
    bare = site_bare.bare_cycles(model, q, controller.dt_s, 5000)
    return {
        "step": step,
        "bare_stack": bare,
        "step_over_bare": round(step["median_us"] / bare["median_us"], 2),
        "step_without_camera": stats_us(times[warm & ~camera], "max_us", "n"),
        "step_with_camera": stats_us(times[warm & camera], "max_us", "n"),
        "stages": stage,
        "mode_at_end": controller.mode,
        "driver_violations": site.driver.violations,
    }


def run(args: argparse.Namespace) -> dict:
    if args.seconds <= 0 or args.cycles < 1000:
        raise SystemExit("hmi-bench site: --seconds must be > 0 and --cycles >= 1000")
    arms = [a for a in args.arms.split(",") if a]
    unknown = sorted(set(arms) - set(ARMS))
    if unknown:
        raise SystemExit(f"hmi-bench site: --arms: unknown {', '.join(unknown)} (known: {', '.join(ARMS)})")
    if args.driver == "franka":
        from experiment.bench import site_franka  # starts franky-sim: only when asked for

        return site_franka.run(args)
    log.info("timing %d control cycles", args.cycles)
    compute = _compute_time(args)
    misses = []
    for rate in (500.0, 1000.0):
        log.info("real-time loop at %.0f Hz for %.0f s", rate, args.seconds)
        misses.append(deadline_misses(_site(args), rate, args.seconds))
    collision = site_collision.compare(arms, args.cycles) if arms else None
    return {
        "benchmark": "site",
        "model": args.model,
        "world": args.world,
        "mapping": args.mapping,
        "compute": compute,
        "deadline": misses,
        "collision": collision,
        "targets": TARGETS,
        "met": {
            "median": compute["step"]["median_us"] <= TARGETS["median_us"],
            "misses_500hz": misses[0]["miss_pct"] <= TARGETS["miss_pct_500hz"],
            "misses_1khz": misses[1]["miss_pct"] <= TARGETS["miss_pct_1khz"],
            "collision_check_fits_500hz": None if collision is None else
            all(a["check_fits_500hz"] for a in collision["arms"].values()),
        },
    }
