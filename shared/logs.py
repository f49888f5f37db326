"""Logging set-up shared by every process: one line per event, on stderr."""

from __future__ import annotations

import logging
import sys


def setup_logging(level: str = "info") -> None:
    """Our loggers at ``level``; Zenoh's own (e.g. a refused login, a lost link) at warnings and above,
    or as ``RUST_LOG`` says."""
    import zenoh

    zenoh.init_log_from_env_or("warn")
    logging.basicConfig(
        level=getattr(logging, level.upper()),
        stream=sys.stderr,
        format="%(asctime)s %(levelname)-7s %(name)s: %(message)s",
    )
