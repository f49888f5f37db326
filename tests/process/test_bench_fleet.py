"""``hmi-bench fleet`` runs its fleet through a real router: a short run of three pairs, one
with a real ``hmi-site``, two lightweight. The timing figures are the benchmark's; here only what
must hold on any machine: every pair's hand samples and telemetry went through, the real site's
too, and the document has the fields the README names."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

BIN = Path(sys.executable).parent


@pytest.mark.slow
def test_fleet_benchmark_carries_every_pair_through_one_router():
    done = subprocess.run([str(BIN / "hmi-bench"), "fleet", "--robots", "3", "--real-sites", "1",
                           "--duration-s", "2"], capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-3000:]
    doc = json.loads(done.stdout)
    assert [(row["robots"], row["real_sites"]) for row in doc["per_n"]] == [(3, 1)]
    assert "real hmi-site" in doc["what"] and "lightweight" in doc["what"]
    for row in doc["per_n"]:
        assert row["hand_sent"] >= 0.8 * row["robots"] * 30 * 2
        assert row["lost_pct"] <= 1.0, row
        assert row["state_received_pct"] >= 80.0, row  # the real site's own telemetry and the light sites'
        assert 0 < row["hand_latency_p50_ms"] <= row["hand_latency_p99_ms"]
        assert row["router_cpu_pct"] > 0
    assert doc["bare_stack"]["lost_pct"] <= 1.0 and doc["bare_stack"]["hand_latency_p99_ms"] > 0
