"""``hmi-bench fuzz``: at least 100,000 random and mutated payloads at a running ``hmi-site``
through a real router, with a legitimate station interleaved (``experiment.hardening.fuzz``).

Router and site (simulated arm, direct mapping) run as subprocesses on a free loopback port, the
router without the shipped cap on the hand stream (so that every payload reaches the site's
decoder, not one every 20 ms); the campaign, its phases and its checks are described in :mod:`experiment.hardening.fuzz`. The JSON has the
payloads sent per key and category, the site's rejections against the expected ones (total and
per reason), limit violations, modes, the EE's following error per move, the wild phase, the
e-stop check, the site's RSS every second and ``failures`` (empty: every check passed).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from experiment.hardening import fuzz
from experiment.live import LiveSite


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--messages", type=int, default=100_000,
                        help="fuzzed payloads, at least (default 100000; the campaign ends after a whole move)")
    parser.add_argument("--rate", type=float, default=5000.0, help="payloads per second (default 5000)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the fuzzer (default 0)")
    parser.add_argument("--out", default=None, metavar="DIR",
                        help="keep the site's and router's logs and telemetry in DIR (default: a temporary directory)")


def run(args: argparse.Namespace) -> dict:
    if args.messages < 1 or not 1.0 <= args.rate <= 100_000.0:
        raise SystemExit("hmi-bench fuzz: --messages must be >= 1 and --rate within 1..100000")
    with tempfile.TemporaryDirectory(prefix="hmi-fuzz-") as tmp:
        out = Path(args.out or tmp)
        with LiveSite(out, "fuzz0", fuzz.site_args(out), capped=False) as live:
            result = fuzz.run_fuzz(live, fuzz.FuzzConfig(messages=args.messages, rate_hz=args.rate, seed=args.seed))
        result["failures"] = fuzz.failures(result)
        result["passed"] = not result["failures"]
        result["logs"] = str(out) if args.out else "(temporary, removed)"
    return result
