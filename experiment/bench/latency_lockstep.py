"""``hmi-bench latency --lockstep``: the site's share of the latency on a simulated clock, which
the host's load does not move.

The same hand as the processes' run (:mod:`experiment.bench.latency_hand`: at rest, then a step in
velocity image-up at ``--speed`` for ``STEP_S``, and a reach at ``--reach-speed`` for ``REACH_S``)
is handed, one sample per 30 Hz frame, straight to :class:`~robot_site.control.controller.SiteController`
stepped at 500 Hz of simulated time on the kinematic driver (no router, no link: its stages are the
processes' run's). Each move starts from rest at a posture of the ``fr3`` model (its home, and
franky-sim's start, where the processes' run puts the FR3), ``PHASES`` onsets spread evenly over a
camera frame. The stages are :mod:`experiment.bench.latency_budget`'s from ``capture`` on, in ms
after the onset of simulated time; the latency is the command ``d`` along (the kinematic driver's
arm), the limit as in the processes' run.
"""

from __future__ import annotations

import numpy as np

from experiment.bench import latency_budget
from experiment.bench.latency_hand import REST_M, UP_IN_IMAGE, hand_sample

#: onsets per move kind and posture, evenly over a camera frame
PHASES = 8
#: simulated rest before the onset (s): the site's TRACK and a velocity window of rest
REST_S = 2.0


def one_move(model, config, q0, speed_m_s: float, duration_s: float, phase: float, distance_m: float,
          rate_hz: float, camera_hz: float) -> dict:
    """One move from rest at ``q0``: ``{"stamps": {stage: s}, "limit_s": s}``."""
    from robot_site.control.controller import SiteController
    from robot_site.drivers.sim import SimDriver

    controller = SiteController(config, model, SimDriver(model, None, rate_hz, q0=q0))
    R_bc = np.asarray(config.amt.console_to_base, float)
    direction = R_bc @ UP_IN_IMAGE / np.linalg.norm(UP_IN_IMAGE)
    onset = REST_S + phase / camera_hz
    stamps: dict[str, float] = {}
    frame, rest, q_rest = 0, None, None
    for k in range(int((REST_S + 1.0) * rate_hz)):
        t = k / rate_hz
        sample = None
        if t >= frame / camera_hz - 1e-9:
            t_capture = frame / camera_hz
            along = min(max(t_capture - onset, 0.0), duration_s) * speed_m_s
            sample = hand_sample(frame, t_capture, REST_M + along * UP_IN_IMAGE / np.linalg.norm(UP_IN_IMAGE))
            if t_capture >= onset:
                stamps.setdefault("capture", t_capture - onset)
            frame += 1
        controller.step(t, sample)
        mapping, command = controller.virtual_pose[:3, 3], model.fk(controller.out.q)[:3, 3]
        if t < onset:
            rest, q_rest = (mapping.copy(), command.copy()), controller.out.q.copy()
            continue
        moved = (float(np.dot(mapping - rest[0], direction)), float(np.dot(command - rest[1], direction)))
        for stage, ahead, along, bar in (("mapping", "capture", moved[0], latency_budget.MOVED_M),
                                         ("ruckig_start", "mapping", moved[1], latency_budget.MOVED_M),
                                         ("command_at_d", "ruckig_start", moved[1], distance_m)):
            if stage not in stamps and ahead in stamps and along >= bar:
                stamps[stage] = t - onset
        if "command_at_d" in stamps:
            stamps["arm_at_d"] = stamps["command_at_d"]
            break
    return {"stamps": stamps, "limit_s": latency_budget.limit_s(model, q_rest, direction, distance_m, camera_hz)}


def run(model, config, postures: dict[str, np.ndarray], kinds, distance_m: float, rate_hz: float,
        camera_hz: float) -> dict:
    """Per posture, per kind (``(name, speed_m_s, duration_s)``), :func:`latency_budget.summary`."""
    return {name: {kind: latency_budget.summary([one_move(model, config, q0, speed, duration, (k + 0.5) / PHASES,
                                                       distance_m, rate_hz, camera_hz) for k in range(PHASES)])
                   for kind, speed, duration in kinds}
            for name, q0 in postures.items()}
