"""Statistics for Monte-Carlo results: binomial intervals and summaries of per-sample metrics."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["wilson_interval", "describe"]

PERCENTILES = (50, 95, 99)


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95 % by default)."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def describe(values) -> dict:
    """Mean, std, p50/p95/p99 and worst (max) of a 1-D sample, ignoring nothing: pass clean data."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return {"count": 0}
    out = {"count": int(v.size), "mean": float(v.mean()), "std": float(v.std(ddof=1)) if v.size > 1 else 0.0}
    for q in PERCENTILES:
        out[f"p{q}"] = float(np.percentile(v, q))
    out["worst"] = float(v.max())
    out["best"] = float(v.min())
    return out
