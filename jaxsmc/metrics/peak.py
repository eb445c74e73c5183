"""Peak absolute tracking error, over the whole run and inside given time windows.

- ``peak``         (n_e,):   max_k |e_k|
- ``peak_windows`` (W, n_e): max |e_k| over the samples of window w = (t0, t1), in the order given.

Window bounds are snapped to the sample grid with a half-step tolerance: sample k belongs to
(t0, t1) when ``t0 − dt/2 < t_k < t1 + dt/2``, so a bound that sits on the grid always includes
its sample whatever the rounding of ``t_k`` (float32 at long horizons). A window holding no sample
of the run is an error (raised at trace time, where the horizon is known), not a silent 0.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax.numpy as jnp

from jaxsmc.metrics.accumulator import Metric, check_horizon, concrete_float

__all__ = ["PeakError", "peak_error"]


def _normalise_windows(windows) -> tuple[tuple[float, float], ...]:
    out = []
    for w in windows:
        try:
            t0, t1 = (float(v) for v in w)
        except (TypeError, ValueError):
            raise ValueError(f"peak window must be a pair (t0, t1), got {w!r}") from None
        if not (math.isfinite(t0) and math.isfinite(t1)) or t1 < t0:
            raise ValueError(f"peak window must be finite with t0 <= t1, got {w!r}")
        out.append((t0, t1))
    return tuple(out)


def _check_windows(windows, n_steps, dt) -> None:
    """Every window must hold at least one grid sample k = 0..n_steps−1 (dt concrete)."""
    if dt is None:
        return
    last = (n_steps - 1) * dt
    for t0, t1 in windows:
        kmin = max(0, math.floor(t0 / dt - 0.5) + 1)
        kmax = min(n_steps - 1, math.ceil(t1 / dt + 0.5) - 1)
        if kmin > kmax:
            raise ValueError(
                f"peak window ({t0}, {t1}) holds no sample of the run "
                f"(samples 0..{last:g} s, dt={dt})"
            )


def _in_windows(windows, t, dt):
    """Mask (W,) for a scalar t, (W, N) for t of shape (N,): which windows hold each time."""
    lo = jnp.asarray([w[0] for w in windows])
    hi = jnp.asarray([w[1] for w in windows])
    if jnp.ndim(t):
        lo, hi, t = lo[:, None], hi[:, None], t[None, :]
    half = 0.5 * dt
    return (t > lo - half) & (t < hi + half)


def peak_error(t, e, r, u, dt, windows=()) -> dict:
    """Pure peak |e| (n_e,) and per-window peaks (W, n_e) of ``e (N, n_e)``."""
    windows = _normalise_windows(windows)
    n, dt = check_horizon("peak_error", e.shape[0], dt)
    _check_windows(windows, n, concrete_float(dt))
    a = jnp.abs(e)
    out = {"peak": jnp.max(a, axis=0)}
    if windows:
        inside = _in_windows(windows, t, dt)[:, :, None]  # (W, N, 1)
        out["peak_windows"] = jnp.max(jnp.where(inside, a[None], 0), axis=1)
    return out


@dataclasses.dataclass(frozen=True)
class PeakError(Metric):
    """Running max of |e|, overall and per window. ``windows``: tuple of (t0, t1) in seconds."""

    windows: tuple[tuple[float, float], ...] = ()
    name: ClassVar[str] = "peak"

    def __post_init__(self):
        object.__setattr__(self, "windows", _normalise_windows(self.windows))

    def init(self, n_e, n_u, dtype):
        acc = {"peak": jnp.zeros((n_e,), dtype)}
        if self.windows:
            acc["peak_windows"] = jnp.zeros((len(self.windows), n_e), dtype)
        return acc

    def _update(self, acc, k, t, e, r, u, dt):
        a = jnp.abs(e)
        out = {"peak": jnp.maximum(acc["peak"], a)}
        if self.windows:
            inside = _in_windows(self.windows, t, dt)[:, None]  # (W, 1)
            w = acc["peak_windows"]
            out["peak_windows"] = jnp.where(inside, jnp.maximum(w, a[None]), w)
        return out

    def finalize(self, acc, n_steps, dt):
        n, dt = check_horizon(self.name, n_steps, dt)
        _check_windows(self.windows, n, concrete_float(dt))
        return dict(acc)

    def evaluate(self, t, e, r, u, dt):
        return peak_error(t, e, r, u, dt, windows=self.windows)
