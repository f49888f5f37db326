"""``[driver.franka]``: the Franka Research 3 driver's settings (:mod:`robot_site.drivers.franka`; its
processes, :mod:`robot_site.drivers.franka_bridge`, take their defaults from here). Registered for
``driver.kind = "franka"`` in :data:`robot_site.config.DRIVERS`."""

from __future__ import annotations

from dataclasses import dataclass

from shared.config import require_choice, require_positive

#: ``driver.franka.realtime``: libfranka's realtime check (enforce needs a PREEMPT_RT kernel)
FRANKA_REALTIME = ("enforce", "ignore")


@dataclass
class FrankaConfig:
    """``[driver.franka]``: how the site drives a Franka Research 3
    (:mod:`robot_site.drivers.franka`). ``realtime``: libfranka's realtime check (one of
    :data:`FRANKA_REALTIME`); ``recover``: run libfranka's automatic error recovery before
    starting (the operator's explicit request, ``hmi-site --recover``); an arm that has not
    answered within ``connect_timeout_s`` is an error; its state not refreshed for
    ``state_timeout_s`` is a FAULT; ``period_s``: how often the newest set-point goes to libfranka.
    The Franka Hand (``hand``): a grasp closes toward ``grasp_width_m`` with ``grasp_force_n``
    (any width within ``grasp_epsilon_m`` of it counts), a release opens to ``open_width_m``, both
    at ``gripper_speed_m_s``."""

    realtime: str = "enforce"
    recover: bool = False
    connect_timeout_s: float = 4.0
    state_timeout_s: float = 0.08
    period_s: float = 0.002
    hand: bool = True
    grasp_width_m: float = 0.0
    grasp_epsilon_m: float = 0.08
    grasp_force_n: float = 20.0
    open_width_m: float = 0.08
    gripper_speed_m_s: float = 0.1

    def validate(self) -> None:
        require_choice("realtime", self.realtime, FRANKA_REALTIME)
        require_positive(self, "connect_timeout_s", "state_timeout_s", "period_s", "grasp_force_n",
                         "open_width_m", "gripper_speed_m_s")
        if not 0.0 <= self.grasp_width_m <= self.open_width_m:
            raise ValueError("grasp_width_m: must be within [0, open_width_m]")
