"""The Franka Research 3 (FR3) through libfranka: :class:`FrankaDriver`, the site's driver for a
real arm (``hmi-site --driver franka:HOST``, ``driver.kind = "franka"``; its settings are
:class:`robot_site.drivers.franka_config.FrankaConfig`, ``[driver.franka]``).

libfranka needs an answer every millisecond; a Python loop sharing the GIL with Zenoh's callbacks
cannot promise that. So the 1 kHz loop is libfranka's own, in C++: ``pylibfranka``'s
``AsyncPositionControlHandler`` (libfranka's asynchronous joint position control) moves the arm
toward the newest target with libfranka's trajectory generator, limited to the model's joint
velocities, in libfranka's control thread. The site hands it its Ruckig output, one set-point per
control cycle, so what the arm is asked to do is still the site's jerk-limited trajectory (against
franky-sim libfranka's commanded position stays within 1.3 mrad of it, at 500 Hz). libfranka runs
in processes of their own (:mod:`robot_site.drivers.franka_bridge`, the reason is there); this
driver reads and writes its shared memory and never waits for the arm.

* Start-up: connect (``connect_timeout_s``, default 4 s; an unreachable arm is a clear error),
  refuse an arm in an error state (``recover = true`` or ``hmi-site --recover`` runs libfranka's
  ``automatic_error_recovery`` first: an explicit operator request, never automatic) or with its
  joints outside the model's limits. The bridge's first message carries the joints it measured
  before control started; the driver sets libfranka's target there and starts its limit guard
  there: that is the set-point it holds (``held_joints``), and the site starts from it, not
  from a later reading of the arm. The rule, and why it lets no jump through: the guard and
  the target are re-based together, only on the arm's measured joints at a start or a
  recovery, never on anything the site sends, and the site's first command continues from
  that very set-point, so it passes the same step check as every later one. A real FR3 holds
  still once its brakes open, but franky-sim's idle arm sags under gravity until control
  starts: a site starting from a second reading stepped from the guard's set-point by what it
  sagged in between (3.55 mrad at joint 6), and near joint 6's limit, where the
  position-dependent velocity bound is small, its first command was refused.
* ``command``: every set-point is checked against the model's limits by the limit guard
  (:mod:`robot_site.motion.limits`: position, velocity, and the step from the previous one)
  before it goes out; one that fails is refused, counted in
  ``violations`` and latches a fault. After a fault nothing more is sent.
* ``fault``: libfranka's reason (a control exception, a reflex, a lost connection, an aborted
  motion), or the arm's state not refreshed for ``state_timeout_s`` (default 80 ms: libfranka
  itself notices a lost connection only after its 1 s UDP timeout).
* ``recover``: on an authorised request in FAULT (``hmi-estop --recover``). A bridge that ended
  (libfranka's error, a reflex, a killed process) is replaced by a new one that runs libfranka's
  ``automatic_error_recovery`` before it starts control, after the old one had
  ``connect_timeout_s`` to end; it is carried out across cycles (``recovering``), never waiting in
  the loop. With the bridge still running, a state fresh again clears the fault and a stale one
  is refused (the cause remains; a lost arm ends the bridge within libfranka's 1 s timeout, and
  the next request restarts it). Either way the arm starts again from its measured joints. A
  Franka Hand process that ended or lost its gripper (its last answer an error) is started again
  by the same request, without waiting: until it answers ready the hand takes no command, then
  it is sent the site's gripper state (the arm's recovery does not wait for the hand).
* ``read_joints``: the measured joints (the state libfranka last read, at most ``period_s`` old);
  ``held_joints``: the last target sent to libfranka (the guard's last accepted or re-based
  set-point).
* The Franka Hand: ``gripper_closed`` becoming true grasps (``grasp_width_m``, ``grasp_force_n``,
  any width within ``grasp_epsilon_m`` of it counts), false opens to ``open_width_m``.
"""

from __future__ import annotations

import json
import logging
import os
import select
import subprocess
import sys
import tempfile
import time

import numpy as np

from robot_site.config import SiteConfig, check_host
from robot_site.drivers.base import ArmUnavailable, Backend
from robot_site.drivers.franka_config import FrankaConfig
from robot_site.drivers.franka_bridge import N_JOINTS, STATE_LEN, Kind, SharedState, Slot, machine_problem
from robot_site.kinematics.model import RobotModel
from robot_site.motion.limits import LimitGuard

log = logging.getLogger(__name__)

class _Bridge:
    """One ``franka_bridge`` process: JSON lines to its stdin, from its stdout (never blocking)."""

    def __init__(self, *args: str):
        self.process = subprocess.Popen([sys.executable, "-m", "robot_site.drivers.franka_bridge", *args],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self._buffer = b""

    def receive(self, timeout_s: float = 0.0) -> list | None:
        """The next message, waiting at most ``timeout_s``; None if none came. An ended process
        gives ``[Kind.ERROR, ...]`` at once (its stdout closed)."""
        deadline = time.monotonic() + timeout_s
        while b"\n" not in self._buffer:
            left = deadline - time.monotonic()
            if not select.select([self.process.stdout], [], [], max(0.0, left))[0]:
                return None
            chunk = os.read(self.process.stdout.fileno(), 65536)
            if not chunk:
                code = self.process.poll()  # never waits: the pipe may close just before the exit
                return [Kind.ERROR, "libfranka's process ended" + (f" (exit code {code})" if code is not None
                                                                   else " (its pipe closed)")]
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\n", 1)
        return json.loads(line)

    def send(self, *message) -> None:
        self.process.stdin.write((json.dumps(message) + "\n").encode())
        self.process.stdin.flush()

    def alive(self) -> bool:
        return self.process.poll() is None

    def close(self, grace_s: float) -> None:
        """End of input (the hand's end), ``grace_s`` to finish, then SIGKILL."""
        try:
            self.process.stdin.close()
        except OSError:
            pass
        try:
            self.process.wait(grace_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()


class FrankaDriver:
    """A real FR3 behind the :class:`robot_site.drivers.base.RobotDriver` methods (module docstring)."""

    RTOL = 1e-6

    def __init__(self, model: RobotModel, host: str, config: FrankaConfig, rate_hz: float):
        if model.n != N_JOINTS:
            raise ValueError(f"the Franka driver drives the FR3's 7 joints; model {model.name} has {model.n}: "
                             "give --model fr3 (robot.model)")
        self.model, self.host, self.config = model, check_host(host), config
        self._guard = LimitGuard(model, 1.0 / rate_hz, self.RTOL, differences=1)
        self.commands = 0
        self.violations = 0
        #: the longest the arm's state went without a refresh, seen by ``fault()`` (s)
        self.max_state_age_s = 0.0
        self._fault: str | None = None
        #: state reads that met a write under way every try (the last whole state was used)
        self.torn_reads = 0
        self._state_block = np.full(STATE_LEN, np.nan)
        self._target = np.full(N_JOINTS, np.nan)  # the last target sent: none before the bridge is ready
        if (problem := machine_problem()) is not None:
            raise ValueError(problem)
        shm_dir = "/dev/shm" if os.path.isdir("/dev/shm") else None  # memory, not disk, where there is one
        fd, self._shm_path = tempfile.mkstemp(prefix="hmi-franka-", dir=shm_dir)
        os.close(fd)
        self._shared = SharedState(self._shm_path, create=True)
        c = config
        self._arm_args = ["arm", self.host, "--shm", self._shm_path, "--realtime", c.realtime,
                          "--period", str(c.period_s), "--max-dq", *map(str, model.dq_max.tolist())]
        self._arm: _Bridge | None = _Bridge(*self._arm_args, *(["--recover"] if c.recover else []))
        #: a recovery's bridge that is ending, and when the recovery's current wait ends (monotonic s)
        self._ending: _Bridge | None = None
        self._recovery_deadline: float | None = None
        #: the bridge reported an error or ended: only a new one recovers
        self._bridge_failed = False
        self._hand = _Bridge("hand", self.host) if c.hand else None
        self.gripper_closed = False
        self.gripper_width_m: float | None = None
        self._hand_busy = False
        #: the hand's last answer was an error (its gripper lost): a recovery restarts its process
        self._hand_failed = False
        #: Franka Hand processes started again by recoveries
        self.hand_restarts = 0
        try:
            q0 = self._start_arm()
            self._guard.reset(q0)
            if self._hand is not None:
                self._start_hand()
        except BaseException:
            self.close(grace_s=0.0)  # an arm that never started has nothing to finish
            raise
        log.info("FR3 at %s: control running, joints %s deg%s", host, np.round(np.degrees(q0), 2).tolist(),
                 ", Franka Hand connected" if c.hand else "")

    # -- start-up ---------------------------------------------------------------------------
    def _start_arm(self) -> np.ndarray:
        return self._ready(self._arm.receive(self.config.connect_timeout_s))

    def _ready(self, message: list | None) -> np.ndarray:
        """The measured joints from a starting bridge's first message (None: none came within
        ``connect_timeout_s``), the target set there; ``ArmUnavailable`` saying what to do."""
        timeout = self.config.connect_timeout_s
        if message is None:
            raise ArmUnavailable(f"the FR3 at {self.host} did not answer within {timeout:g} s: check the "
                                    "network (ping it), that FCI is enabled in Desk and the brakes are open")
        kind, detail = message
        if kind == Kind.REFUSED:
            raise ArmUnavailable(f"the FR3 at {self.host} cannot start: {detail}; clear it in Desk, or request "
                                    "libfranka's automatic error recovery (hmi-site --recover, hmi-estop --recover)")
        if kind != Kind.READY:
            raise ArmUnavailable(f"the FR3 at {self.host}: {detail}")
        if self._read_state() is None:
            raise ArmUnavailable(f"the FR3 at {self.host}: its state could not be read whole")
        q = np.array(detail, float)
        if not self.model.within_limits(q):
            out = [n for n, v, lo, hi in zip(self.model.joint_names, q, self.model.q_min, self.model.q_max)
                   if not lo <= v <= hi]
            raise ArmUnavailable(f"the FR3's joints {np.round(np.degrees(q), 2).tolist()} deg are outside "
                                    f"the limits of {self.model.name} at {', '.join(out)}: move the arm inside "
                                    "them (guiding mode in Desk) and start again")
        self._send_target(q)
        return q

    def _start_hand(self) -> None:
        message = self._hand.receive(self.config.connect_timeout_s)
        if message is None:
            raise ArmUnavailable(f"the Franka Hand at {self.host} did not answer within "
                                    f"{self.config.connect_timeout_s:g} s (hand = false drives the arm alone)")
        kind, detail = message
        if kind != Kind.READY:
            raise ArmUnavailable(f"the Franka Hand at {self.host}: {detail}")
        self.gripper_width_m = float(detail)

    # -- RobotDriver --------------------------------------------------------------------------
    def read_joints(self) -> tuple[np.ndarray, np.ndarray]:
        q_dq = self._state(Slot.Q, 2 * N_JOINTS)  # one snapshot: Q then DQ
        return q_dq[:N_JOINTS], q_dq[N_JOINTS:]

    def held_joints(self) -> np.ndarray:
        """The set-point the arm is held at (rad): the last target sent (module docstring)."""
        return self._target.copy()

    def commanded_joints(self) -> np.ndarray:
        """The joint positions libfranka last commanded the arm (its ``q_d``, rad)."""
        return self._state(Slot.Q_D, N_JOINTS)

    def robot_time_s(self) -> float:
        """The arm's own clock (s): the simulator's simulated time."""
        return float(self._state(Slot.ROBOT_TIME, 1)[0])

    def command(self, q_rad: np.ndarray, dq_rad_s: np.ndarray, gripper_closed: bool) -> None:
        if self.fault() is not None:
            return
        q, dq = np.asarray(q_rad, float), np.asarray(dq_rad_s, float)
        problem = self._guard.check(q, dq)
        if problem is not None:
            self.violations += 1
            self._latch(f"command {self.commands} refused: {problem}")
            return
        self._send_target(q)
        self.commands += 1
        if bool(gripper_closed) != self.gripper_closed:
            self.gripper_closed = bool(gripper_closed)
            self._request_hand()

    def fault(self) -> str | None:
        if self._recovery_deadline is not None:
            self._continue_recovery()
        elif self._fault is None:
            self._poll()
        return self._fault

    @property
    def recovering(self) -> bool:
        return self._recovery_deadline is not None

    def recover(self) -> str | None:
        if self.recovering:
            return None
        self._restart_hand_if_lost()
        if self._fault is None:  # the site's own fault: start again where the arm is
            self._restart_at(self.read_joints()[0])
            return None
        if not self._bridge_failed and (not self._arm.alive() or self._arm.receive() is not None):
            self._bridge_failed = True  # it ended (or said why it ends) after the fault
        if not self._bridge_failed:  # a limit refusal or a stale state; the bridge still runs
            age_s = time.monotonic() - self._state(Slot.HEARTBEAT, 1)[0]
            if not age_s <= self.config.state_timeout_s:
                return f"no state from the FR3 for {age_s * 1e3:.0f} ms: the cause remains"
            self._restart_at(self.read_joints()[0])
            return None
        self._send_target(self.read_joints()[0])  # what a new bridge finds: where the arm was last seen
        self._ending, self._arm = self._arm, None
        self._recovery_deadline = time.monotonic() + self.config.connect_timeout_s
        log.warning("FR3: recovery: the arm's libfranka process is restarted with automatic error recovery")
        return None

    def _continue_recovery(self) -> None:
        """One step of a bridge's restart (``recover``), never waiting."""
        now = time.monotonic()
        if self._ending is not None:
            if self._ending.alive() and now < self._recovery_deadline:
                return
            self._ending.close(grace_s=0.0)
            self._ending = None
            self._arm = _Bridge(*self._arm_args, "--recover")
            self._recovery_deadline = now + self.config.connect_timeout_s
            return
        message = self._arm.receive()
        if message is None and now < self._recovery_deadline:
            return
        self._recovery_deadline = None
        try:
            q = self._ready(message)
        except ArmUnavailable as exc:
            self._fault = f"recovery failed: {exc}"
            log.error("FR3: %s", self._fault)
            return
        self._bridge_failed = False
        self._restart_at(q)

    def _restart_hand_if_lost(self) -> None:
        """Start the Franka Hand's process again if it ended or lost its gripper (module docstring)."""
        hand = self._hand
        if not self.config.hand or (hand is not None and hand.alive() and not self._hand_failed):
            return
        why = "lost its gripper" if hand is not None and hand.alive() else "had ended"  # before the close ends it
        if hand is not None:
            hand.close(grace_s=0.0)
        self._hand, self._hand_busy, self._hand_failed = _Bridge("hand", self.host), True, False  # busy until ready
        self.hand_restarts += 1
        log.warning("Franka Hand: its process is started again (it %s)", why)

    def _restart_at(self, q: np.ndarray) -> None:
        """Clear the fault: the arm at rest at its measured joints ``q``, the limit guard from there."""
        self._send_target(q)
        self._guard.reset(q)
        log.warning("FR3: restarted at joints %s deg%s", np.round(np.degrees(q), 2).tolist(),
                    f" (the fault was: {self._fault})" if self._fault else "")
        self._fault = None

    def close(self, grace_s: float = 1.0) -> None:
        """Stop control (libfranka's handler stops the arm) and end the bridge processes."""
        self._shared.values[Slot.STOP] = 1.0
        for bridge in (self._ending, self._arm, self._hand):
            if bridge is not None:
                bridge.close(grace_s)
        try:
            os.unlink(self._shm_path)
        except FileNotFoundError:
            pass

    # -- internals ------------------------------------------------------------------------------
    def _read_state(self) -> np.ndarray | None:
        """Read the arm's state half whole (None: a write was under way each try; the last whole
        one is kept, and its heartbeat ages: franka_bridge's docstring)."""
        block = self._shared.read(Slot.STATE_SEQ, Slot.Q, STATE_LEN)
        if block is None:
            self.torn_reads += 1
        else:
            self._state_block = block
        return block

    def _state(self, first: Slot, n: int) -> np.ndarray:
        """``n`` slots from ``first`` of the newest whole state."""
        self._read_state()
        i = int(first) - int(Slot.Q)
        return self._state_block[i:i + n].copy()

    def _send_target(self, q: np.ndarray) -> None:
        self._target = np.array(q, float)
        self._shared.write(Slot.TARGET_SEQ, {Slot.TARGET: self._target})

    def _latch(self, reason: str) -> None:
        if self._fault is None:
            self._fault = reason
            log.error("FR3: %s; nothing more is commanded", reason)

    def _poll(self) -> None:
        """Latch libfranka's reason, a stale state or an ended bridge; collect the hand's answers."""
        message = self._arm.receive()
        if message is not None:
            self._bridge_failed = True
            self._latch(str(message[-1]))
            return
        age_s = time.monotonic() - self._state(Slot.HEARTBEAT, 1)[0]
        self.max_state_age_s = max(self.max_state_age_s, age_s)
        if not age_s <= self.config.state_timeout_s:  # NaN too
            self._latch(f"no state from the FR3 for {age_s * 1e3:.0f} ms (limit {self.config.state_timeout_s * 1e3:.0f}"
                        " ms): connection lost or the arm does not answer")
        if self._hand_busy and (answer := self._hand.receive()) is not None:
            self._hand_busy = False
            kind, *detail = answer
            self._hand_failed = kind == Kind.ERROR
            if kind == Kind.ERROR:
                log.error("Franka Hand: %s", detail[0])
                return
            if kind == Kind.READY:  # started again by a recovery: now the site's gripper state
                self.gripper_width_m = float(detail[0])
                log.info("Franka Hand: ready again, width %.4f m", self.gripper_width_m)
                self._request_hand()
                return
            ok, self.gripper_width_m = detail
            log.info("Franka Hand: %s %s, width %.4f m", kind, "done" if ok else "missed (no object?)",
                     self.gripper_width_m)
            if (kind == Kind.GRASP) != self.gripper_closed:  # the glove changed its mind meanwhile
                self._request_hand()

    def _request_hand(self) -> None:
        if self._hand is None or self._hand_busy:
            return
        c = self.config
        try:
            self._hand.send(*((Kind.GRASP, c.grasp_width_m, c.gripper_speed_m_s, c.grasp_force_n, c.grasp_epsilon_m)
                              if self.gripper_closed else (Kind.MOVE, c.open_width_m, c.gripper_speed_m_s)))
            self._hand_busy = True
        except OSError as exc:  # its process ended (logged when its answer was collected)
            log.error("Franka Hand: no longer commanded until a recovery (%s)", exc)
            self._hand = None


def open_driver(franka: FrankaConfig, config: SiteConfig, model: RobotModel) -> Backend:
    """``driver.kind = "franka"``: the FR3 at ``driver.host`` set up by ``franka``
    (``[driver.franka]``), commanded at ``control.rate_hz``; no world, no simulated camera."""
    return Backend(FrankaDriver(model, config.driver.host, franka, config.control.rate_hz))
