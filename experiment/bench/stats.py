"""Summaries of measured times shared by the benchmarks: medians and percentiles, in µs or ms."""

from __future__ import annotations

import numpy as np

#: the optional figures of :func:`stats_us`, by key, from the times in µs
_EXTRAS = {"mean_us": np.mean, "max_us": np.max, "n": np.size, "count": np.size}


def stats_us(seconds, *extras: str) -> dict:
    """Median and p99 (µs, 0.1 µs) of times given in seconds, then the ``extras`` asked for, in
    that order: ``mean_us``, ``max_us`` (µs) or the number of times as ``n`` or ``count``."""
    us = np.asarray(seconds, dtype=float) * 1e6
    out = {"median_us": round(float(np.median(us)), 1), "p99_us": round(float(np.percentile(us, 99)), 1)}
    for key in extras:
        value = _EXTRAS[key](us)
        out[key] = int(value) if key in ("n", "count") else round(float(value), 1)
    return out


def percentile(values, q: float, digits: int = 3) -> float | None:
    """The ``q``-th percentile of ``values`` (the median at 50), rounded to ``digits``; None if empty."""
    values = np.asarray(values, dtype=float)
    return round(float(np.percentile(values, q)), digits) if values.size else None
