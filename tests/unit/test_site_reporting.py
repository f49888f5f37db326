"""The site never dies of its own reporting (:class:`robot_site.control.cycle.SiteCycle`): a telemetry
publisher that raises, a ``--jsonl`` file that fails, are logged and counted, and the loop goes on
controlling and reporting to the other sinks."""

from __future__ import annotations

import io
import json
import threading

from robot_site.control.cycle import SiteCycle
from robot_site.intake.link import HandLink
from robot_site.control.runtime import FixedRateLoop
from tests.support.site import Rig


class Sink:
    """A publisher's ``put``: keeps the payloads, or raises for the first ``fail`` of them."""

    def __init__(self, fail: int = 0):
        self.fail, self.payloads = fail, []

    def put(self, payload: bytes) -> None:
        if self.fail:
            self.fail -= 1
            raise RuntimeError("zenoh: session closed")
        self.payloads.append(payload)


class FullDisk(io.StringIO):
    name = "site.jsonl"

    def write(self, text: str) -> int:
        raise OSError(28, "No space left on device")


def _cycle(state_out, scene_out, jsonl):
    rig = Rig()
    loop = FixedRateLoop(500.0)
    clock = iter(rig.now + k / 500.0 for k in range(10**6))
    cycle = SiteCycle(rig.controller, rig.site, HandLink(None), loop, lambda: next(clock), state_out, scene_out,
                      telemetry_every=10, jsonl=jsonl)
    return cycle, loop


def test_a_failing_publisher_and_a_failing_jsonl_file_are_counted_and_the_loop_goes_on(caplog):
    state, scene = Sink(fail=5), Sink()
    cycle, loop = _cycle(state, scene, FullDisk())
    stop = threading.Event()
    loop.run(cycle.step, stop, duration_s=0.4)
    reports = cycle.seq
    assert loop.cycles >= 100 and reports > 5
    assert cycle.report_errors == 5 + 1  # every failed put, and the file once (then given up)
    assert len(state.payloads) == reports - 5 and len(scene.payloads) == reports  # the other sinks got each
    assert cycle.counters()["report_errors"] == cycle.report_errors
    assert "telemetry report #1 failed: RuntimeError: zenoh: session closed; the loop goes on" in caplog.text
    assert "telemetry log site.jsonl: no longer written" in caplog.text
    assert cycle.controller.mode != "FAULT"


def test_a_jsonl_line_carries_the_report_error_count():
    out = io.StringIO()
    cycle, loop = _cycle(Sink(fail=2), Sink(), out)
    loop.run(cycle.step, threading.Event(), duration_s=0.2)
    last = json.loads(out.getvalue().splitlines()[-1])
    assert last["counters"]["report_errors"] == 2
