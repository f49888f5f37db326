"""``[driver.world]``: the sim driver's settings (:mod:`robot_site.drivers.sim`), the simulated
world it moves. Registered for ``driver.kind = "sim"`` in :data:`robot_site.config.DRIVERS`."""

from __future__ import annotations

from dataclasses import dataclass

from shared.config import require_choice

#: ``driver.world.kind``: the simulated world of the sim driver, kinematic (default, faster) or MuJoCo physics
WORLD_KINDS = ("kinematic", "mujoco")


@dataclass
class WorldConfig:
    """The sim driver's settings, ``[driver.world]``: the simulated world it moves. ``kind`` is
    ``kinematic`` (the default, faster) or ``mujoco`` (physics, :mod:`robot_site.worlds`);
    ``seed`` places the block and the target in the cell's region. ``drive_fault_after_s`` > 0:
    a drill, the simulated drive reports a fault after that many seconds of commands (0: never)."""

    kind: str = "kinematic"
    seed: int = 0
    drive_fault_after_s: float = 0.0

    def validate(self) -> None:
        require_choice("kind", self.kind, WORLD_KINDS)
        if not self.drive_fault_after_s >= 0:
            raise ValueError(f"drive_fault_after_s: {self.drive_fault_after_s} must be >= 0 (0: no drill)")
