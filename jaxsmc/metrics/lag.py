"""Lag of the output behind the command by cross-correlation (the "time delay" of paper B, Table 4).

Output ``y_k = e_k + r_k``, command ``r_k``. For each candidate shift ``j = 0..L−1``
(L = ``n_lags``, so the largest lag is (L−1)·dt), the pairs (y_k, r_{k−j}), k = j..N−1
(n_j = N − j pairs), give

- ``lag``      (n_e,): j*·dt with j* = argmax_j ρ_j, ρ_j the Pearson (mean-removed, normalised)
  correlation of y_k and r_{k−j} over those pairs;
- ``lag_corr`` (n_e,): ρ_{j*}, how well the shifted command explains the output (0 when the
  command or the output is constant over the window: then the lag is undefined and reported as 0);
- ``lag_raw``  (n_e,): argmax_j of the textbook sum c_j = Σ_{k=j}^{N−1} y_k r_{k−j}, for reference.
  It favours small shifts (n_j falls with j) and is dominated by the means of y and r, so a command
  with a large offset gives 0; ``lag`` is the one to use.

Ties go to the smallest shift. Only non-negative lags (output behind command) are searched.

Numerics: neighbouring shifts of a slow command differ in ρ by ~(ω dt)²/2, below float32
resolution if ρ is formed as cov/(σ_y σ_r) from raw sums. Both forms shift y and r by r_0 (ρ is
shift-invariant); the streaming form accumulates the differences d_{k,j} = y_k − r_{k−j} (Σd, Σd²)
per shift and uses the exact identity 1 − ρ_j = (V_j − (σ_y − σ_r)²) / (2 σ_y σ_r), V_j the
variance of d_j. The window sums of y are the totals minus a prefix (the first L samples, kept),
those of r the totals minus a suffix (the buffer of the last L command samples, which also gives
r_{k−j}). Memory: O(L·n_e), not O(N); cost per step: O(L·n_e).
The pure form uses the same identity with two-pass variances over the whole arrays (``lax.map``
over j), so both forms resolve a one-sample shift in float32.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax
import jax.numpy as jnp

from jaxsmc.metrics.accumulator import Metric, check_horizon, safe_div, safe_sqrt

__all__ = ["Lag", "command_lag"]


def _tol(dtype):
    # a window whose variance is below this share of its mean square is constant up to rounding
    return 16 * jnp.finfo(dtype).eps


def _normalise_n_lags(n_lags) -> int:
    if isinstance(n_lags, bool) or int(n_lags) != n_lags or int(n_lags) < 1:
        raise ValueError(f"lag n_lags must be an integer >= 1, got {n_lags!r}")
    return int(n_lags)


def _check_lags(n_lags: int, n_steps: int) -> None:
    if n_lags > n_steps:
        raise ValueError(f"lag: n_lags={n_lags} exceeds the run's {n_steps} samples")


def _pearson_from_moments(v_y, ms_y, v_r, ms_r, v_d, dtype):
    """ρ = 1 − (V_d − (σ_y − σ_r)²)/(2 σ_y σ_r), 0 where either window is constant."""
    ok = (v_y > _tol(dtype) * ms_y) & (v_r > _tol(dtype) * ms_r)
    s_y, s_r = safe_sqrt(v_y), safe_sqrt(v_r)
    ds = s_y - s_r
    return jnp.where(ok, 1 - safe_div(v_d - ds * ds, 2 * s_y * s_r), 0)


def _pick(rho, raw, dt):
    def seconds(j):
        return j.astype(rho.dtype) * dt

    return {
        "lag": seconds(jnp.argmax(rho, axis=0)),
        "lag_corr": jnp.max(rho, axis=0),
        "lag_raw": seconds(jnp.argmax(raw, axis=0)),
    }


def command_lag(t, e, r, u, dt, n_lags=1) -> dict:
    """Pure lag of y = e + r behind r (each (n_e,)); see the module docstring."""
    n_lags = _normalise_n_lags(n_lags)
    n, dt = check_horizon("command_lag", e.shape[0], dt)
    _check_lags(n_lags, n)
    c = r[0]
    rh = r - c[None]
    yh = e + rh
    y = e + r
    k = jnp.arange(n)

    def at_shift(j):
        m = (k >= j)[:, None]
        nj = (n - j).astype(e.dtype)

        def window_mean(x):
            return jnp.sum(jnp.where(m, x, 0), axis=0) / nj

        def window_var(x):
            dx = jnp.where(m, x - window_mean(x)[None], 0)
            return jnp.sum(dx * dx, axis=0) / nj

        rs = jnp.roll(rh, j, axis=0)
        d = e + (rh - rs)
        rho = _pearson_from_moments(
            window_var(yh),
            window_mean(yh * yh),
            window_var(rs),
            window_mean(rs * rs),
            window_var(d),
            e.dtype,
        )
        raw = jnp.sum(jnp.where(m, y * jnp.roll(r, j, axis=0), 0), axis=0)
        return rho, raw

    rho, raw = jax.lax.map(at_shift, jnp.arange(n_lags))
    return _pick(rho, raw, dt)


def _exclusive_cumsum(x):
    return jnp.cumsum(x, axis=0) - x


@dataclasses.dataclass(frozen=True)
class Lag(Metric):
    """Streaming cross-correlation lag over shifts of 0..n_lags−1 samples (see the module doc)."""

    n_lags: int = 1
    name: ClassVar[str] = "lag"

    def __post_init__(self):
        object.__setattr__(self, "n_lags", _normalise_n_lags(self.n_lags))

    @classmethod
    def up_to(cls, max_lag: float, dt: float) -> Lag:
        """Search lags 0, dt, ..., max_lag seconds (max_lag rounded to the grid)."""
        if not (math.isfinite(max_lag) and max_lag >= 0 and math.isfinite(dt) and dt > 0):
            raise ValueError(
                f"lag: need max_lag >= 0 and dt > 0, got max_lag={max_lag!r}, dt={dt!r}"
            )
        return cls(n_lags=int(round(max_lag / dt)) + 1)

    def init(self, n_e, n_u, dtype):
        zl = jnp.zeros((self.n_lags, n_e), dtype)
        z = jnp.zeros((n_e,), dtype)
        return {
            "shift": z,
            "ring": zl,  # ring[j] = r_{k−j} − r_0 after sample k (a shift register)
            "head": zl,  # y_k − r_0 for k < L
            "sum_d": zl,
            "sum_dd": zl,
            "sum_y": z,
            "sum_yy": z,
            "sum_r": z,
            "sum_rr": z,
        }

    def _update(self, acc, k, t, e, r, u, dt):
        shift = jnp.where(k == 0, r, acc["shift"])
        rh = r - shift
        yh = e + rh
        ring = jnp.concatenate([rh[None], acc["ring"][:-1]], axis=0)
        valid = (jnp.arange(self.n_lags) <= k)[:, None]
        d = e[None] + (rh[None] - ring)  # y_k − r_{k−j}, formed without cancelling r
        return {
            "shift": shift,
            "ring": ring,
            "head": acc["head"].at[k].set(yh, mode="drop"),
            "sum_d": acc["sum_d"] + jnp.where(valid, d, 0),
            "sum_dd": acc["sum_dd"] + jnp.where(valid, d * d, 0),
            "sum_y": acc["sum_y"] + yh,
            "sum_yy": acc["sum_yy"] + yh * yh,
            "sum_r": acc["sum_r"] + rh,
            "sum_rr": acc["sum_rr"] + rh * rh,
        }

    def finalize(self, acc, n_steps, dt):
        n, dt = check_horizon(self.name, n_steps, dt)
        _check_lags(self.n_lags, n)
        dtype = acc["sum_d"].dtype
        nj = (n - jnp.arange(self.n_lags)).astype(dtype)[:, None]
        head, ring = acc["head"], acc["ring"]
        # windows: y over k = j..N−1 (drop a prefix), r over k = 0..N−1−j (drop a suffix)
        s_y = acc["sum_y"][None] - _exclusive_cumsum(head)
        s_yy = acc["sum_yy"][None] - _exclusive_cumsum(head * head)
        s_r = acc["sum_r"][None] - _exclusive_cumsum(ring)
        s_rr = acc["sum_rr"][None] - _exclusive_cumsum(ring * ring)
        m_y, ms_y = s_y / nj, s_yy / nj
        m_r, ms_r = s_r / nj, s_rr / nj
        m_d = acc["sum_d"] / nj
        v_y = jnp.maximum(ms_y - m_y * m_y, 0)
        v_r = jnp.maximum(ms_r - m_r * m_r, 0)
        v_d = jnp.maximum(acc["sum_dd"] / nj - m_d * m_d, 0)
        rho = _pearson_from_moments(v_y, ms_y, v_r, ms_r, v_d, dtype)
        c = acc["shift"][None]
        raw = 0.5 * (s_yy + s_rr - acc["sum_dd"]) + c * (s_y + s_r) + nj * c * c
        return _pick(rho, raw, dt)

    def evaluate(self, t, e, r, u, dt):
        return command_lag(t, e, r, u, dt, n_lags=self.n_lags)
