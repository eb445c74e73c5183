"""Settling time: when each error component enters its band for good.

Band of component i: ``b_i = max(band_i, rel_band · |e_i(0)|)`` — an absolute band (units of e)
or a fraction of the initial error (the classic 2 % criterion of a regulation transient), whichever
is wider. Sample k is outside when ``|e_{i,k}| > b_i``; with k* the last outside sample,

    settling_time_i = t_{k*} + dt    (the next sample time: the error stays inside from there on),

0 when the error never leaves the band, and ``T = N·dt`` when the last sample is still outside (not
settled within the horizon). Streaming keeps only the last outside time, so memory is O(n_e).
Tracking runs that start on the reference (e(0) = 0) need an absolute ``band``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax.numpy as jnp

from jaxsmc.metrics.accumulator import Metric, check_horizon

__all__ = ["SettlingTime", "settling_time"]


def _normalise_band(band) -> float | tuple[float, ...]:
    values = tuple(float(b) for b in band) if isinstance(band, (tuple, list)) else (float(band),)
    if not all(math.isfinite(b) and b >= 0 for b in values):
        raise ValueError(f"settling band must be finite and >= 0, got {band!r}")
    return values if isinstance(band, (tuple, list)) else values[0]


def _normalise_rel_band(rel_band) -> float:
    rel = float(rel_band)
    if not (math.isfinite(rel) and rel >= 0):
        raise ValueError(f"settling rel_band must be finite and >= 0, got {rel_band!r}")
    return rel


def _band_array(band, n_e: int, dtype):
    b = jnp.asarray(band, dtype)
    if b.ndim and b.shape != (n_e,):
        raise ValueError(
            f"settling band has {b.shape[0]} entries but the error has {n_e} components"
        )
    return jnp.broadcast_to(b, (n_e,))


def settling_time(t, e, r, u, dt, band=0.0, rel_band=0.02) -> dict:
    """Pure settling time (n_e,) of ``e (N, n_e)``; see the module docstring."""
    _, dt = check_horizon("settling_time", e.shape[0], dt)
    band = _normalise_band(band)
    rel_band = _normalise_rel_band(rel_band)
    a = jnp.abs(e)
    b = jnp.maximum(_band_array(band, e.shape[1], a.dtype), rel_band * a[0])
    outside = a > b[None, :]
    return {"settling_time": jnp.max(jnp.where(outside, (t + dt)[:, None], 0), axis=0)}


@dataclasses.dataclass(frozen=True)
class SettlingTime(Metric):
    """Streaming settling time. ``band``: absolute band, a float or one per error component;
    ``rel_band``: fraction of |e(0)|; the wider of the two applies."""

    band: float | tuple[float, ...] = 0.0
    rel_band: float = 0.02
    name: ClassVar[str] = "settling"

    def __post_init__(self):
        object.__setattr__(self, "band", _normalise_band(self.band))
        object.__setattr__(self, "rel_band", _normalise_rel_band(self.rel_band))

    def init(self, n_e, n_u, dtype):
        return {
            "band": _band_array(self.band, n_e, dtype),
            "last_out": jnp.zeros((n_e,), dtype),
        }

    def _update(self, acc, k, t, e, r, u, dt):
        a = jnp.abs(e)
        # the relative part of the band is fixed by the first sample
        band = jnp.where(k == 0, jnp.maximum(acc["band"], self.rel_band * a), acc["band"])
        last = jnp.where(a > band, t + dt, acc["last_out"])
        return {"band": band, "last_out": last}

    def finalize(self, acc, n_steps, dt):
        check_horizon(self.name, n_steps, dt)
        return {"settling_time": acc["last_out"]}

    def evaluate(self, t, e, r, u, dt):
        return settling_time(t, e, r, u, dt, band=self.band, rel_band=self.rel_band)
