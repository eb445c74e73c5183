"""Statistics for Monte-Carlo results: binomial intervals, bootstrap percentiles, CVaR, paired
differences and sample-size planning. NumPy only (host side, float64)."""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = [
    "wilson_interval",
    "clopper_pearson_interval",
    "describe",
    "bootstrap_percentile",
    "bootstrap_risk",
    "cvar",
    "cvar_count",
    "paired_difference",
    "paired_proportion_difference",
    "samples_for_proportion",
    "samples_for_mean",
    "normal_quantile",
    "t_quantile",
    "spearman",
]

PERCENTILES = (50, 95, 99)


def normal_quantile(p: float) -> float:
    """Φ⁻¹(p) by Acklam's rational approximation refined with one Newton step (|err| < 1e-12)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {p!r}")
    a = [
        -3.969683028665376e01,
        2.209460984245205e02,
        -2.759285104469687e02,
        1.383577518672690e02,
        -3.066479806614716e01,
        2.506628277459239e00,
    ]
    b = [
        -5.447609879822406e01,
        1.615858368580409e02,
        -1.556989798598866e02,
        6.680131188771972e01,
        -1.328068155288572e01,
    ]
    c = [
        -7.784894002430293e-03,
        -3.223964580411365e-01,
        -2.400758277161838e00,
        -2.549732539343734e00,
        4.374664141464968e00,
        2.938163982698783e00,
    ]
    d = [7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00, 3.754408661907416e00]
    lo = 0.02425
    if p < lo:
        q = math.sqrt(-2 * math.log(p))
        x = (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) / (
            (((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1
        )
    elif p > 1 - lo:
        q = math.sqrt(-2 * math.log(1 - p))
        x = -(((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) / (
            (((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1
        )
    else:
        q = p - 0.5
        r = q * q
        x = (
            (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5])
            * q
            / (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1)
        )
    e = 0.5 * math.erfc(-x / math.sqrt(2)) - p
    return x - e * math.sqrt(2 * math.pi) * math.exp(x * x / 2)


def _z(level: float) -> float:
    if not 0.0 < level < 1.0:
        raise ValueError(f"confidence level must be in (0, 1), got {level!r}")
    return normal_quantile(0.5 + level / 2)


def wilson_interval(successes: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion."""
    if n <= 0:
        return (0.0, 1.0)
    z = _z(level)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _betainc(a: float, b: float, x: float) -> float:
    """Regularised incomplete beta I_x(a, b) by Lentz's continued fraction (Num. Recipes 6.4)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    if x > (a + 1) / (a + b + 2):
        return 1.0 - _betainc(b, a, 1.0 - x)
    ln = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    tiny = 1e-300
    c, d = 1.0, 1.0 - (a + b) * x / (a + 1)
    d = 1.0 / (d if abs(d) > tiny else tiny)
    f = d
    for m in range(1, 500):
        for num in (
            m * (b - m) * x / ((a + 2 * m - 1) * (a + 2 * m)),
            -(a + m) * (a + b + m) * x / ((a + 2 * m) * (a + 2 * m + 1)),
        ):
            d = 1.0 + num * d
            d = 1.0 / (d if abs(d) > tiny else tiny)
            c = 1.0 + num / c
            c = c if abs(c) > tiny else tiny
            f *= c * d
        if abs(c * d - 1.0) < 1e-15:
            break
    return math.exp(ln) * f / a


def _beta_quantile(q: float, a: float, b: float) -> float:
    lo, hi = 0.0, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _betainc(a, b, mid) < q:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _t_tail(t: float, df: float) -> float:
    """P(T > t) for t ≥ 0, T Student-t on ``df`` degrees of freedom, from whichever incomplete
    beta is not a difference of nearly equal numbers."""
    y = t * t / (df + t * t)
    if y < 0.5:
        return 0.5 - 0.5 * _betainc(0.5, df / 2, y)
    return 0.5 * _betainc(df / 2, 0.5, df / (df + t * t))


def t_quantile(p: float, df: float) -> float:
    """Student-t quantile F⁻¹(p) on ``df`` > 0 degrees of freedom: the incomplete-beta inverse
    (bisection) refined with two Newton steps on the tail (|rel. err| < 1e-9 for df ≤ 1e4)."""
    if not 0.0 < p < 1.0:
        raise ValueError(f"probability must be in (0, 1), got {p!r}")
    if not df > 0:
        raise ValueError(f"degrees of freedom must be > 0, got {df!r}")
    q = min(p, 1.0 - p)  # the tail beyond |t|
    if q == 0.5:
        return 0.0
    if q < 0.25:  # P(|T| > t) = I_{df/(df+t²)}(df/2, 1/2)
        x = _beta_quantile(2 * q, df / 2, 0.5)
        t = math.sqrt(df * (1 - x) / x)
    else:  # near the centre: P(|T| < t) = I_{t²/(df+t²)}(1/2, df/2)
        y = _beta_quantile(1 - 2 * q, 0.5, df / 2)
        t = math.sqrt(df * y / (1 - y))
    log_c = math.lgamma((df + 1) / 2) - math.lgamma(df / 2) - 0.5 * math.log(df * math.pi)
    for _ in range(2):
        pdf = math.exp(log_c - (df + 1) / 2 * math.log1p(t * t / df))
        t += (_t_tail(t, df) - q) / pdf
    return t if p > 0.5 else -t


@functools.lru_cache(maxsize=256)  # one quantile per (level, n): comparisons ask it per metric
def _t(level: float, df: float) -> float:
    _z(level)  # checks the level
    return t_quantile(0.5 + level / 2, df)


def clopper_pearson_interval(successes: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) interval from the beta quantiles; conservative by construction."""
    if n <= 0:
        return (0.0, 1.0)
    alpha = 1.0 - level
    k = successes
    lo = 0.0 if k == 0 else _beta_quantile(alpha / 2, k, n - k + 1)
    hi = 1.0 if k == n else _beta_quantile(1 - alpha / 2, k + 1, n - k)
    return (lo, hi)


def cvar(values, level: float = 0.95) -> float:
    """Conditional value at risk: the mean of the worst (largest) 1 − level share of the values."""
    v = np.sort(np.asarray(values, dtype=np.float64).ravel())
    if v.size == 0:
        return float("nan")
    return float(v[-cvar_count(v.size, level) :].mean())


def cvar_count(n: int, level: float = 0.95) -> int:
    """How many of n values the CVaR at ``level`` averages: the worst ⌈(1 − level) n⌉, ≥ 1."""
    return max(1, int(math.ceil(round((1.0 - level) * n, 9))))


def bootstrap_percentile(
    values, q: float, level: float = 0.95, n_boot: int = 2000, seed: int = 0
) -> tuple[float, float, float]:
    """(estimate, low, high): the q-th percentile with a percentile-bootstrap interval."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return (float("nan"),) * 3
    rng = np.random.default_rng(seed)
    boots = np.percentile(v[rng.integers(0, v.size, (n_boot, v.size))], q, axis=1)
    a = 100 * (1 - level) / 2
    return (
        float(np.percentile(v, q)),
        float(np.percentile(boots, a)),
        float(np.percentile(boots, 100 - a)),
    )


def bootstrap_risk(
    a,
    b=None,
    *,
    cvar_level: float | None = None,
    n_boot: int = 2000,
    seed: int = 0,
    level: float = 0.95,
) -> list[float]:
    """[low, high]: the percentile-bootstrap interval of the risk of ``a`` — its mean, or with
    ``cvar_level`` its CVaR at that level (as ``cvar``) —, or given ``b`` (paired with ``a``: the
    same resamples) of risk(b) − risk(a)."""
    a = np.asarray(a, dtype=np.float64)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, a.size, (n_boot, a.size))
    k = None if cvar_level is None else cvar_count(a.size, cvar_level)

    def risk(v):
        return v[idx].mean(axis=1) if k is None else np.sort(v[idx], axis=1)[:, -k:].mean(axis=1)

    boots = risk(a) if b is None else risk(np.asarray(b, dtype=np.float64)) - risk(a)
    q = 100 * (1 - level) / 2
    return [float(np.percentile(boots, q)), float(np.percentile(boots, 100 - q))]


def paired_difference(a, b, level: float = 0.95) -> dict:
    """Mean of a − b over paired samples with its Student-t interval on n − 1 degrees of freedom
    (``method`` says so): a paired test, which removes the sample-to-sample variation both share
    (common random numbers). ``t`` is the statistic mean / se; one pair has no interval (±inf)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    n = d.size
    if n == 0:
        return {"n": 0}
    mean = float(d.mean())
    se = float(d.std(ddof=1) / math.sqrt(n)) if n > 1 else float("inf")
    half = _t(level, n - 1) * se if n > 1 else float("inf")
    frac = float((d < 0).mean())
    return {
        "n": n,
        "mean": mean,
        "se": se,
        "ci": [mean - half, mean + half],
        "method": f"Student t, {n - 1} degrees of freedom",
        "share_a_better": frac,
        # se = 0: every difference is the same; t is 0 for none, ±inf (certain) otherwise
        "t": mean / se if se > 0 else (math.copysign(math.inf, mean) if mean else 0.0),
    }


def paired_proportion_difference(a, b, level: float = 0.95) -> dict:
    """Difference of two success rates on the same samples, mean(a) − mean(b), with Newcombe's
    hybrid score interval for paired proportions (Newcombe 1998, Stat. Med. 17:2635, method 10):
    the two Wilson intervals combined through the pairs' correlation φ. Unlike the normal
    interval of ``paired_difference`` it does not collapse to [0, 0] when every pair agrees
    (both controllers succeed on every sample), and it stays inside [−1, 1]."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    n = a.size
    if n == 0:
        return {"n": 0}
    both, a_only, b_only = int(np.sum(a & b)), int(np.sum(a & ~b)), int(np.sum(~a & b))
    neither = n - both - a_only - b_only
    p1, p2 = (both + a_only) / n, (both + b_only) / n
    (l1, u1), (l2, u2) = (
        wilson_interval(both + a_only, n, level),
        wilson_interval(both + b_only, n, level),
    )
    margins = (both + a_only) * (b_only + neither) * (both + b_only) * (a_only + neither)
    phi = (both * neither - a_only * b_only) / math.sqrt(margins) if margins else 0.0
    theta = p1 - p2
    lower = theta - math.sqrt(
        max((p1 - l1) ** 2 - 2 * phi * (p1 - l1) * (u2 - p2) + (u2 - p2) ** 2, 0.0)
    )
    upper = theta + math.sqrt(
        max((u1 - p1) ** 2 - 2 * phi * (u1 - p1) * (p2 - l2) + (p2 - l2) ** 2, 0.0)
    )
    return {
        "n": n,
        "mean": theta,
        "ci": [max(lower, -1.0), min(upper, 1.0)],
        "only_a": a_only,
        "only_b": b_only,
        "share_a_better": a_only / n,
    }


def samples_for_proportion(width: float, p: float = 0.5, level: float = 0.95) -> int:
    """Samples for a two-sided interval of total ``width`` on a proportion near ``p``
    (normal approximation)."""
    if not 0 < width < 1:
        raise ValueError(f"interval width must be in (0, 1), got {width!r}")
    z = _z(level)
    return int(math.ceil(z * z * max(p * (1 - p), 1e-12) / (width / 2) ** 2))


def samples_for_mean(width: float, std: float, level: float = 0.95) -> int:
    """Samples for a two-sided Student-t interval (that of ``paired_difference``) of total
    ``width`` on a mean with standard deviation ``std``: the smallest n ≥ 2 with
    2 t(n − 1) std / √n ≤ width."""
    if not width > 0:
        raise ValueError(f"interval width must be > 0, got {width!r}")
    n = max(2, int(math.ceil((2 * _z(level) * std / width) ** 2)))  # the normal n: a lower bound
    while 2 * _t(level, n - 1) * std / math.sqrt(n) > width:
        n += 1
    return n


def spearman(x, y) -> float:
    """Spearman rank correlation (average ranks for ties)."""

    def ranks(v):
        v = np.asarray(v, dtype=np.float64)
        order = np.argsort(v, kind="mergesort")
        r = np.empty(v.size)
        r[order] = np.arange(v.size)
        _, inv, counts = np.unique(v, return_inverse=True, return_counts=True)
        sums = np.bincount(inv, r)
        return sums[inv] / counts[inv]

    rx, ry = ranks(x), ranks(y)
    if np.ptp(rx) == 0 or np.ptp(ry) == 0:
        return 0.0
    return float(np.corrcoef(rx, ry)[0, 1])


def describe(values, level: float = 0.95) -> dict:
    """Count, mean, std, p50/p95/p99 (with bootstrap intervals), CVaR95, best and worst (max)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return {"count": 0}
    out = {
        "count": int(v.size),
        "mean": float(v.mean()),
        "std": float(v.std(ddof=1)) if v.size > 1 else 0.0,
    }
    for q in PERCENTILES:
        est, lo, hi = bootstrap_percentile(v, q, level, n_boot=500)
        out[f"p{q}"] = est
        out[f"p{q}_ci"] = [lo, hi]
    out["cvar95"] = cvar(v, 0.95)
    out["worst"] = float(v.max())
    out["best"] = float(v.min())
    return out
