"""The CLIs start without their heaviest imports (the suite starts them as processes many times:
tests/process/test_cli_arguments.py alone 33), and ``hmi-bench``'s static table is the benchmark modules."""

from __future__ import annotations

import importlib
import json
import pkgutil
import re
import subprocess
import sys

import pytest

import experiment.bench
from experiment.bench.registry import BENCHMARKS

#: what each start must not import: (code run, modules that must stay out of sys.modules)
LEAN_STARTS = [
    ("from experiment.bench.registry import main; main(['--help'])", ["experiment.bench.", "filterpy"]),
    ("from operator_station.cli import main; main(['--help'])", ["filterpy", "scipy.stats", "aiohttp"]),
    ("from experiment.demo import main; main(['--help'])", ["scipy.stats"]),
]


@pytest.mark.parametrize("code, absent", LEAN_STARTS, ids=["hmi-bench", "hmi-station", "hmi-demo"])
def test_help_does_not_import_the_heavy_modules(code, absent):
    probe = f"import json, sys\ntry:\n    {code}\nexcept SystemExit:\n    pass\n" \
            "print(json.dumps(sorted(sys.modules)), file=sys.stderr)"
    result = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    loaded = json.loads(result.stderr.splitlines()[-1])
    assert [m for m in loaded if any(m.startswith(a) for a in absent) and m != "experiment.bench.registry"] == []


def test_the_benchmark_table_is_the_benchmark_modules():
    """Each command's module says it is that command (its docstring opens with ``hmi-bench NAME``)
    and every module of experiment.bench with ``configure`` and ``run`` has a command."""
    for name, (module_name, summary) in BENCHMARKS.items():
        module = importlib.import_module(module_name)
        assert callable(module.configure) and callable(module.run), name
        assert re.match(rf"``hmi-bench {re.escape(name)}[ `]", module.__doc__), (name, module.__doc__[:80])
        assert summary and "\n" not in summary
    benchmarks = set()
    for info in pkgutil.iter_modules(experiment.bench.__path__, "experiment.bench."):
        module = importlib.import_module(info.name)
        if callable(getattr(module, "configure", None)) and callable(getattr(module, "run", None)):
            benchmarks.add(info.name)
    assert benchmarks == {module_name for module_name, _ in BENCHMARKS.values()}
