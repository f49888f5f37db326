"""``hmi-bench site``'s bare stack: what the libraries under the site's step cost alone, per cycle,
so that the step's time can be quoted as a ratio measured in the same run (the machine is shared,
absolute µs move with its load).

One bare cycle at the arm's posture: Pinocchio's TCP pose (``framesForwardKinematics``) and TCP
Jacobian (``computeFrameJacobian``, LOCAL_WORLD_ALIGNED), one damped least-squares solve on numpy
(``Jᵀ (J Jᵀ + λ² I)⁻¹ e``), one Ruckig update (velocity interface, the arm's limits). No modes,
mapping, safety, limit checks, driver or Python book-keeping of the site's own.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
from ruckig import ControlInterface, InputParameter, OutputParameter, Ruckig, Synchronization

from experiment.bench.stats import stats_us

#: the damping of the bare solve (λ², m²): small, as the IK's away from singularities
DAMPING_SQUARED = 1e-6


def bare_cycles(model, q: np.ndarray, dt_s: float, cycles: int) -> dict:
    """Median and p99 (µs) of ``cycles`` bare cycles (module docstring) of the
    :class:`~robot_site.kinematics.model.RobotModel` ``model`` at ``q`` (rad), Ruckig at ``dt_s`` (s)."""
    pin_model, data, frame = model.model, model.model.createData(), model.tcp_frame_id
    q_pin = pin.neutral(pin_model)
    q_pin[:model.n] = q  # the bare stack's cost, not the site's joint order
    otg, out = Ruckig(model.n, dt_s), OutputParameter(model.n)
    inp = InputParameter(model.n)
    inp.control_interface, inp.synchronization = ControlInterface.Velocity, Synchronization.No
    inp.current_position, inp.current_velocity = q.tolist(), [0.0] * model.n
    inp.current_acceleration, inp.target_acceleration = [0.0] * model.n, [0.0] * model.n
    inp.max_velocity, inp.max_acceleration = model.dq_max.tolist(), model.ddq_max.tolist()
    inp.max_jerk = model.dddq_max.tolist()
    pin.framesForwardKinematics(pin_model, data, q_pin)
    goal, error = data.oMf[frame].translation + 1e-3, np.zeros(6)  # 1 mm off along each axis
    eye = DAMPING_SQUARED * np.eye(6)
    times = np.empty(cycles)
    for k in range(cycles):
        start = time.perf_counter()
        pin.framesForwardKinematics(pin_model, data, q_pin)
        error[:3] = goal - data.oMf[frame].homogeneous[:3, 3]
        J = pin.computeFrameJacobian(pin_model, data, q_pin, frame, pin.LOCAL_WORLD_ALIGNED)
        dq = J.T @ np.linalg.solve(J @ J.T + eye, error)
        inp.target_velocity = dq.tolist()
        otg.update(inp, out)
        out.pass_to_input(inp)
        times[k] = time.perf_counter() - start
    return stats_us(times[min(100, cycles // 10):], "n")
