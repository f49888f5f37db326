"""Flood: 5,000 hand samples per second at a running ``hmi-site`` through a real router, and
e-stops sent into it (``experiment.hardening.flood``; the 10 s run with its timing targets is
``hmi-bench flood``). Through the shipped router, which caps the hand stream, the flood reaches
the site at the cap; through a router without the cap, the site's own intake takes the whole flood."""

from __future__ import annotations

import pytest

from experiment.hardening import flood
from experiment.live import LiveSite
from robot_site.config import LinkConfig
from shared.messages import Mode


def _summary(result: dict) -> str:
    return (f"{result['samples_sent']} samples at {result['rate_achieved_hz']} Hz, {result['site_received_hz']}/s reached "
            f"the site (cap {result['cap_hz']}): {result['site_accepted']} stepped in {result['site_cycles']} cycles, "
            f"misses {result['deadline_miss_pct']} % (idle loop {result['idle_loop_miss_pct']} %), lag p99 "
            f"{result['used_sample_lag_p99_ms']} ms, e-stop {result['estop_latency_ms']} ms, modes {result['modes']}, "
            f"CPU site {result['site_cpu_pct']} % router {result['router_cpu_pct']} % flooder {result['flooder_cpu_pct']} %, "
            f"site RSS growth {result['rss_growth_pct']['site']} %, flooder's longest pause {result['flooder_max_gap_ms']} ms")


@pytest.mark.slow
def test_a_flood_through_the_shipped_router_reaches_the_site_at_the_cap_and_an_estop_gets_through(tmp_path):
    with LiveSite(tmp_path, "floodc") as live:
        assert live.cap_hz == 50.0
        result = flood.run_flood(live, flood.FloodConfig(rate_hz=5_000.0, seconds=3.0, baseline_s=1.5))
    print(_summary(result))
    # at most the cap reached the site, by its own counters (failures checks that, and at least half the cap)
    problems = flood.failures(result, targets=False)
    assert problems == [], f"{problems}\n{result}"
    assert result["site_received"] < 0.05 * result["samples_sent"]
    assert set(result["modes"]) == {Mode.TRACK}, result["modes"]
    # the 20 ms target is the benchmark's (hmi-bench flood); here: an e-stop in the capped flood is
    # never slower than the site's answer to a dead link (without the cap they took up to 0.48 s)
    assert result["estop_latency_max_ms"] <= 1e3 * LinkConfig().timeout_s, result["estop_latency_ms"]


@pytest.mark.slow
def test_a_flooded_site_steps_only_with_the_newest_sample_and_keeps_its_memory(tmp_path):
    with LiveSite(tmp_path, "floodt", capped=False) as live:
        # 5,000 samples/s (≈ 10 per control cycle, 170 × the camera rate): a flood for the site's intake
        # that leaves the 2-core machine's CPU to the site; 20,000/s is the benchmark's (hmi-bench flood),
        # where this test's own Python flooder takes a whole core and the check becomes the machine's
        result = flood.run_flood(live, flood.FloodConfig(rate_hz=5_000.0, seconds=3.0, baseline_s=1.5))
    # timing is judged by the benchmark, not here; so is a HOLD in which nothing reached the site
    # for 150 ms (the loopback, the router or this process held up on a loaded machine)
    problems = flood.failures(result, targets=False)
    assert problems == [], f"{problems}\n{result}"
    # the flood really was one: most samples were superseded without being stepped with
    assert result["site_superseded"] >= 0.9 * result["site_accepted"] > 0
    print(_summary(result) + f", holds with nothing arriving {result['holds_with_nothing_arriving']}")
