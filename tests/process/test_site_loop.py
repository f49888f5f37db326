"""The site's fixed-rate loop under real-time scheduling (``--rt-priority``): granted,
its thread runs under SCHED_FIFO; refused (no privilege), it says so and runs as before."""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import threading

import pytest

from robot_site.control.runtime import FixedRateLoop, SlewedClock


@pytest.mark.skipif(os.geteuid() != 0, reason="SCHED_FIFO needs root here")
def test_the_loop_thread_runs_under_sched_fifo_when_permitted():
    seen: list[int] = []
    loop = FixedRateLoop(500.0, rt_priority=10)

    def body():
        seen.append(os.sched_getscheduler(0))

    worker = threading.Thread(target=loop.run, args=(body, threading.Event(), 0.05))
    worker.start()
    worker.join(10.0)
    assert seen and set(seen) == {os.SCHED_FIFO} and loop.rt_priority == 10
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # only the loop's own thread


def _no_real_time_limit() -> None:  # runs in the child before exec
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))


def test_a_refused_real_time_priority_is_reported_and_the_loop_runs_normally():
    # RLIMIT_RTPRIO 0, and for root no CAP_SYS_NICE (util-linux's setpriv): SCHED_FIFO is refused
    unprivileged = ["setpriv", "--bounding-set", "-sys_nice", "--inh-caps", "-sys_nice"] if os.geteuid() == 0 else []
    command = [*unprivileged, sys.executable, "-m", "experiment.bench.idle_loop", "--rt-priority", "50", "--seconds", "0.2"]
    result = subprocess.run(command, capture_output=True, text=True, timeout=60, preexec_fn=_no_real_time_limit,
                            cwd=os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__)))))
    assert result.returncode == 0, result.stderr[-2000:]
    doc = json.loads(result.stdout)
    assert doc["rt_priority"] == 0 and doc["cycles"] >= 50
    assert "SCHED_FIFO priority 50 refused" in result.stderr and "normal scheduler" in result.stderr


class _Clocks:
    """A monotonic clock and a wall clock that gains ``gain`` s per s on it, stepped at will."""

    def __init__(self, gain: float = 0.0):
        self.mono, self.gain, self.step_s = 100.0, gain, 0.0

    def monotonic(self) -> float:
        return self.mono

    def wall(self) -> float:
        return 1.7e9 + self.mono * (1.0 + self.gain) + self.step_s


def _run(clock, clocks, seconds: float, dt: float = 0.002) -> list[float]:
    out = []
    for _ in range(round(seconds / dt)):
        clocks.mono += dt
        out.append(clock())
    return out


def test_the_site_clock_follows_a_wall_clock_that_gains_on_the_monotonic_one():
    clocks = _Clocks(gain=0.005)  # as measured on this machine: time.time() gains 5 ms/s
    clock = SlewedClock(clocks.wall, clocks.monotonic)
    _run(clock, clocks, 60.0)
    assert abs(clock() - clocks.wall()) < 1e-3  # a plain monotonic offset would be 0.3 s behind


def test_a_step_of_the_wall_clock_is_slewed_never_jumped():
    clocks = _Clocks()
    clock = SlewedClock(clocks.wall, clocks.monotonic)
    _run(clock, clocks, 1.0)
    for step_s, behind_after_s in ((-1.0, -0.95), (2.0, 1.0)):  # wall − clock after 5 s at 1 %
        clocks.step_s += step_s
        ticks = _run(clock, clocks, 5.0)
        intervals = [b - a for a, b in zip(ticks, ticks[1:])]
        assert min(intervals) >= 0.002 * (1 - SlewedClock.MAX_SLEW) - 1e-9
        assert max(intervals) <= 0.002 * (1 + SlewedClock.MAX_SLEW) + 1e-9
        assert clocks.wall() - clock() == pytest.approx(behind_after_s, abs=1e-3)  # float64 at 1.7e9 s
