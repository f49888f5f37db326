"""The closed-loop experiment (docs/experiment.md): the whole pipeline, lock-step and distributed."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap.reader import make_reader

from experiment import demo, distributed, lockstep, report

ROOT = Path(__file__).resolve().parents[2]


def test_lockstep_trial_completes_and_is_deterministic():
    a = lockstep.run_trial("amt", seed=1, max_time_s=90.0)
    # the same seed again, stopped after 8 s: the same run so far
    b = lockstep.run_trial("amt", seed=1, max_time_s=8.0)
    assert a.completed, a.summary()
    n = len(b.trace.t_s)
    assert n >= 8 * lockstep.SCENE_RATE_HZ and not b.completed
    assert a.trace.t_s[:n] == b.trace.t_s and a.trace.ee_m[:n] == b.trace.ee_m
    assert a.trace.block_m[:n] == b.trace.block_m and a.trace.mode[:n] == b.trace.mode
    # the block ends on its outline (the paper's Fig. 5 errors)
    assert a.error_x_mm < 3.0 and a.error_y_mm < 3.0 and a.error_rotation_deg < 1.5
    assert a.corrections > 0 and a.path_length_m > 0.1


@pytest.mark.slow
def test_distributed_trial_through_router_site_and_station_processes(tmp_path):
    """Router, site and station as separate processes on loopback: one trial runs to completion
    and the block ends on the target, at least 220 mm from where it started.

    How precisely it ends there is not asserted here: the simulated operator works on the wall
    clock, watching scenes and moving the glove in real time, so on a machine that is short of CPU
    it sees late scenes and its corrections go astray (suite runs with one core hogged ended 3.5,
    5.5 and 13.6 mm off; this trial alone, with one or two cores hogged: 0.1-1.3 mm). Precision
    is asserted where the same station, site and world code runs on the simulated clock (the
    lock-step tests here and in test_site_mujoco.py, < 3 mm and < 1.5 deg), and measured in real
    time by ``hmi-demo``."""
    r = distributed.run_trial("direct", seed=2, out_dir=tmp_path, max_time_s=120.0, mcap=tmp_path / "trial.mcap")
    assert r.completed, (tmp_path / "station-direct-2.log").read_text()[-2000:]
    on_target = r.error_x_mm < 20.0 and r.error_y_mm < 20.0 and r.error_rotation_deg < 5.0
    assert on_target, r.summary()
    # the block travelled: where it ends (on the target) is at least 220 mm from where it started
    start_m, end_m = r.trace.block_m[0], r.trace.block_m[-1]
    moved_mm = 1e3 * sum((a - b) ** 2 for a, b in zip(start_m[:2], end_m[:2])) ** 0.5
    assert moved_mm >= 220.0, (start_m, end_m)
    assert "joined" in (tmp_path / "router-direct-2.log").read_text()
    # the trial's MCAP recording (hmi-record): the whole run, readable with the mcap library
    with open(tmp_path / "trial.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    counts = summary.statistics.channel_message_counts
    channels = {c.topic: counts.get(i, 0) for i, c in summary.channels.items()}
    assert channels["hmi/arm0/hand"] >= 30 * r.time_s * 0.5 and channels["hmi/arm0/scene"] >= 50 * r.time_s * 0.5
    assert channels["hmi/arm0/alive/station"] == 2 and channels["hmi/arm0/state"] > 0
    # the load it ran under: the station's frame rate (of 30) and the site's missed deadlines
    assert 0 < r.load["station_fps"] <= 31 and 0 <= r.load["site_deadline_miss_pct"] <= 100, r.load


def test_demo_writes_report_and_figures(tmp_path, capsys):
    # a trial cut short at 6 s (the report and figures do not need a whole one)
    assert demo.main(["--lockstep", "--trials", "1", "--mapping", "direct", "--seed", "4", "--max-trial-s", "6",
                      "--out", str(tmp_path), "--log-level", "warning"]) == 0
    doc = json.loads((tmp_path / "results.json").read_text())
    assert doc["summary"]["methods"]["direct"]["trials"] == 1
    assert doc["trials"][0]["trace"]["t_s"]
    for name in ("fig7_path.png", "fig7_series.png", "fig8_errors.png", "table2_times.png"):
        assert (tmp_path / name).stat().st_size > 5_000
    out = capsys.readouterr().out
    assert "paper" in out and "ONE trial per method" in out and "bootstrap interval" not in out
    assert doc["summary"]["methods"]["direct"]["time_s_ci95"] is None


def test_a_comparison_is_decided_only_by_an_interval_on_one_side_of_the_target():
    assert report.verdict(None, 0.8) is report.Verdict.ONE_TRIAL
    assert report.verdict([0.69, 0.80], 0.8) is report.Verdict.MET
    assert report.verdict([0.69, 0.90], 0.8) is report.Verdict.UNDECIDED
    assert report.verdict([0.81, 0.90], 0.8) is report.Verdict.NOT_MET


def test_the_readme_table_is_the_test_seed_file():
    """The README's test-seed table is what ``hmi-test-seeds`` makes of docs/test-seeds/results.json,
    whose summary is what its trials give; docs/experiment.md quotes the same ratios."""
    doc = json.loads((ROOT / "docs/test-seeds/results.json").read_text())
    assert doc["command"] == "hmi-test-seeds" and len(doc["trials"]) == 60
    summary = report.summarise([report.trial_from_dict(t) for t in doc["trials"]])
    assert summary == doc["summary"]
    readme = (ROOT / "README.md").read_text()
    table = readme.split(report.TABLE_BEGIN + "\n")[1].split(report.TABLE_END)[0]
    assert table == report.markdown_table(summary) == (ROOT / "docs/test-seeds/table.md").read_text()
    experiment_doc = (ROOT / "docs/experiment.md").read_text()
    for baseline in report.BASELINES:
        ratio, (lo, hi) = summary[f"time_ratio_amt_to_{baseline}"], summary[f"time_ratio_amt_to_{baseline}_ci95"]
        assert f"{ratio:.3f}, paired interval {lo:.2f}–{hi:.2f}" in experiment_doc, baseline


def test_demo_refuses_bad_arguments(capsys):
    with pytest.raises(SystemExit) as exit_:
        demo.main(["--trials", "0"])
    assert exit_.value.code == 2 and "--trials" in capsys.readouterr().err
