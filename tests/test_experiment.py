"""The closed-loop experiment (issue 5): the whole pipeline, lock-step and distributed."""

from __future__ import annotations

import json

import pytest
from mcap.reader import make_reader

from experiment import demo, distributed, lockstep


def test_lockstep_trial_completes_and_is_deterministic():
    a = lockstep.run_trial("amt", seed=3, max_time_s=90.0)
    b = lockstep.run_trial("amt", seed=3, max_time_s=90.0)
    assert a.completed, a.summary()
    assert a.summary() == b.summary()
    assert a.trace.ee_m == b.trace.ee_m
    # the block ends on its outline (the paper's Fig. 5 errors)
    assert a.error_x_mm < 3.0 and a.error_y_mm < 3.0 and a.error_rotation_deg < 1.5
    assert a.corrections > 0 and a.path_length_m > 0.1


@pytest.mark.slow
def test_distributed_trial_through_router_site_and_station_processes(tmp_path):
    """Router, site and station as separate processes on loopback: one trial runs to completion."""
    r = distributed.run_trial("direct", seed=2, out_dir=tmp_path, max_time_s=120.0, mcap=tmp_path / "trial.mcap")
    assert r.completed, (tmp_path / "station-direct-2.log").read_text()[-2000:]
    assert r.error_x_mm < 3.0 and r.error_y_mm < 3.0 and r.error_rotation_deg < 1.5
    assert "joined" in (tmp_path / "router-direct-2.log").read_text()
    # the trial's MCAP recording (hmi-record): the whole run, readable with the mcap library
    with open(tmp_path / "trial.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    counts = summary.statistics.channel_message_counts
    channels = {c.topic: counts.get(i, 0) for i, c in summary.channels.items()}
    assert channels["hmi/arm0/hand"] >= 30 * r.time_s * 0.5 and channels["hmi/arm0/scene"] >= 50 * r.time_s * 0.5
    assert channels["hmi/arm0/alive/station"] == 2 and channels["hmi/arm0/state"] > 0


def test_demo_writes_report_and_figures(tmp_path, capsys):
    assert demo.main(["--lockstep", "--trials", "1", "--mapping", "direct", "--seed", "4",
                      "--out", str(tmp_path), "--log-level", "warning"]) == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["summary"]["methods"]["direct"]["trials"] == 1
    assert doc["trials"][0]["trace"]["t_s"]
    for name in ("fig7_path.png", "fig7_series.png", "fig8_errors.png", "table2_times.png"):
        assert (tmp_path / name).stat().st_size > 5_000
    assert "paper" in capsys.readouterr().out


def test_demo_refuses_bad_arguments(capsys):
    with pytest.raises(SystemExit) as exit_:
        demo.main(["--trials", "0"])
    assert exit_.value.code == 2 and "--trials" in capsys.readouterr().err
