"""The distributed runner: router, site and station as separate processes over Zenoh, real time.

Per trial: an ``hmi-router`` on a free loopback port; ``hmi-site`` (simulated arm and world,
the trial's mapping and seed); ``hmi-station --source synthetic:operator`` whose frames are
driven by the simulated operator watching ``hmi/<robot>/scene``. This process only watches: it
records the scene and the telemetry for the trace, and the station exits when the operator is
done; it also counts the station's hand samples and reads the site's overrun counter, to say how
loaded the machine was (``TrialResult.load``). The site, station and router logs are kept in the output directory; with ``mcap`` an
``hmi-record`` process records the whole trial (every message on ``hmi/<robot>/**``) into that file.
"""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path

from experiment import trial
from experiment.processes import Process, Router, free_port
from operator_station.sim.operator import OperatorLog
from robot_site.config import ControlConfig
from shared import keys, messages, session

log = logging.getLogger("hmi.distributed")


class _Watcher:
    """Keeps the newest scene and state, the trace at the scene rate, and when the station's hand
    samples (one per camera frame) came: their count, the first and the last."""

    def __init__(self, zsession, robot: str):
        self.lock = threading.Lock()
        self.scene: messages.SceneState | None = None
        self.state: messages.RobotState | None = None
        self.trace = trial.Trace()
        self.t0 = time.monotonic()
        self.hand_samples, self.first_hand_s, self.last_hand_s = 0, 0.0, 0.0
        self.subs = [
            zsession.declare_subscriber(keys.scene(robot), self._on_scene),
            zsession.declare_subscriber(keys.state(robot), self._on_state),
            zsession.declare_subscriber(keys.hand(robot), self._on_hand),
        ]

    def _on_scene(self, sample) -> None:
        scene = messages.decode(sample.payload.to_bytes(), messages.SceneState)
        with self.lock:
            self.scene = scene
            self.trace.add(time.monotonic() - self.t0, scene, self.state)

    def _on_state(self, sample) -> None:
        state = messages.decode(sample.payload.to_bytes(), messages.RobotState)
        with self.lock:
            self.state = state

    def _on_hand(self, sample) -> None:
        now = time.monotonic()
        with self.lock:
            if self.hand_samples == 0:
                self.first_hand_s = now
            self.hand_samples += 1
            self.last_hand_s = now

    def overruns(self) -> int:
        with self.lock:
            return self.state.overruns if self.state is not None else 0

    def load(self, overruns_before: int, elapsed_s: float) -> dict[str, float]:
        """``TrialResult.load``: the site's overruns since ``overruns_before`` against the cycles
        due in ``elapsed_s``, the station's frame rate between its first and last sample."""
        overruns = self.overruns() - overruns_before
        with self.lock:
            span_s = self.last_hand_s - self.first_hand_s
            fps = (self.hand_samples - 1) / span_s if span_s > 0 else 0.0
        due = elapsed_s * ControlConfig.rate_hz
        return {"site_overruns": overruns, "site_deadline_miss_pct": round(100.0 * overruns / due, 2) if due else 0.0,
                "station_fps": round(fps, 2)}

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def site_toml(mapping: str, seed: int, path: Path, world: str = "kinematic") -> Path:
    """The site configuration of a trial (``trial.site_settings``), as a file for ``hmi-site --config``."""
    sections: dict[str, list[str]] = {}
    for dotted, value in trial.site_settings(mapping, seed, world).items():
        section, key = dotted.rsplit(".", 1)
        sections.setdefault(section, []).append(f"{key} = {json.dumps(value)}")
    path.write_text("".join(f"[{name}]\n" + "\n".join(lines) + "\n\n" for name, lines in sections.items()))
    return path


def run_trial(mapping: str, seed: int, out_dir: Path, robot: str = "arm0",
              max_time_s: float = trial.MAX_TRIAL_S, world: str = "kinematic",
              mcap: Path | None = None) -> trial.TrialResult:
    out_dir.mkdir(parents=True, exist_ok=True)
    tag = f"{mapping}-{seed}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    connect = ["--connect", endpoint]
    operator_log = out_dir / f"operator-{tag}.json"
    operator_log.unlink(missing_ok=True)
    with Router(listen=[endpoint], log_file=out_dir / f"router-{tag}.log"):
        watcher_session = session.open_session(session.ZenohSettings(connect=[endpoint]))
        watcher = _Watcher(watcher_session, robot)
        site = Process("hmi-site", ["--config", str(site_toml(mapping, seed, out_dir / f"site-{tag}.toml", world)),
                                    "--robot", robot, *connect], log_file=out_dir / f"site-{tag}.log")
        station = Process("hmi-station", ["--source", "synthetic:operator", "--seed", str(seed), "--robot", robot,
                                          "--operator-log", str(operator_log), "--no-view", *connect],
                          log_file=out_dir / f"station-{tag}.log")
        recorder = None
        if mcap is not None:
            record_log = out_dir / f"record-{tag}.log"
            recorder = Process("hmi-record", ["--robot", robot, "--out", str(mcap), *connect], log_file=record_log)
        try:
            if recorder is not None:
                recorder.start()
                _wait(lambda: record_log.is_file() and "recording hmi/" in record_log.read_text(), 30.0,
                      f"recorder ready (see {record_log})")
            site.start()
            _wait(lambda: watcher.scene is not None, 30.0, "the site's first scene")
            t_start, overruns_before = time.monotonic(), watcher.overruns()
            station.start()
            while station.alive() and time.monotonic() - t_start < max_time_s:
                time.sleep(0.1)
            elapsed = time.monotonic() - t_start
            time.sleep(0.2)  # the last scenes after the operator is done
            load = watcher.load(overruns_before, elapsed)
            with watcher.lock:
                final, trace = watcher.scene, watcher.trace
        finally:
            station.stop()
            if recorder is not None and recorder.stop() != 0:
                log.error("hmi-record failed; see %s", record_log)
            site.stop()
            watcher.close()
            watcher_session.close()
    if not operator_log.is_file():
        raise RuntimeError(f"the station wrote no operator log; see {out_dir}/station-{tag}.log")
    op = json.loads(operator_log.read_text())
    olog = OperatorLog(corrections=op["corrections"], phase_start_s=op["phase_start_s"], gave_up=op["gave_up"],
                       clutches=op.get("clutches", {}))
    t0 = trace.t_s[0] if trace.t_s else 0.0
    trace.t_s = [round(t - t0, 4) for t in trace.t_s]
    return trial.result(mapping, seed, "distributed", op["done"], op.get("time_s", elapsed), final, olog, trace,
                        load)


def _wait(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError(f"no {what} after {timeout_s:.0f} s")
        time.sleep(0.05)
