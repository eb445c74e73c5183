"""Chattering indices of the control signal, per channel.

- ``tv_rate``  (n_u,): total variation per second, Σ_{k=1}^{N−1} |u_k − u_{k−1}| / T with T = N·dt.
- ``hf_share`` (n_u,): share of control energy above the cut-off, Σ_k v_k² / Σ_k u_k² with
  v = HPF(u) (0 for an all-zero channel).

The high-pass filter is the 2nd-order Butterworth, discretised by the bilinear transform with the
cut-off pre-warped (``scipy.signal.butter(2, cutoff, 'high', fs=1/dt)``), run causally in transposed
direct form II. It starts in the steady state of a constant input u_0 (``lfilter_zi`` times u_0), as
if u had been held at u_0 before t = 0: the initial value is not a jump, consistently with the total
variation, which starts at k = 1. The streaming and the pure forms run the same recurrence.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax
import jax.numpy as jnp

from jaxsmc.metrics.accumulator import Metric, check_horizon, concrete_float, safe_div

__all__ = ["Chattering", "chattering_index", "butter2_highpass", "highpass"]


def butter2_highpass(cutoff, dt):
    """Coefficients ``(b0, b1, b2, a1, a2)`` (a0 = 1) of the bilinear 2nd-order Butterworth HPF.

    With K = tan(π f_c dt) (pre-warping), the analogue s²/(s² + √2 ω s + ω²) becomes
    b = (1, −2, 1)/D, a1 = 2(K² − 1)/D, a2 = (1 − √2 K + K²)/D, D = 1 + √2 K + K².
    """
    dtf = concrete_float(dt)
    tan = jnp.tan if dtf is None else math.tan
    k = tan(math.pi * cutoff * (dt if dtf is None else dtf))
    d = 1.0 + math.sqrt(2.0) * k + k * k
    return (
        1.0 / d,
        -2.0 / d,
        1.0 / d,
        2.0 * (k * k - 1.0) / d,
        (1.0 - math.sqrt(2.0) * k + k * k) / d,
    )


def _filter_init(coef, u0):
    """Transposed-direct-form-II state (z1, z2) at rest under the constant input u0.

    At rest the output is 0 (a high-pass has no DC gain), so z2 = b2 u0 and z1 = b1 u0 + z2.
    """
    _, b1, b2, _, _ = coef
    return ((b1 + b2) * u0, b2 * u0)


def _filter_step(coef, z, x):
    b0, b1, b2, a1, a2 = coef
    z1, z2 = z
    y = b0 * x + z1
    return (b1 * x - a1 * y + z2, b2 * x - a2 * y), y


def highpass(u, cutoff, dt):
    """HPF(u) along axis 0 of ``u (N, ...)``, started at rest under u_0 (see the module doc)."""
    coef = butter2_highpass(cutoff, dt)
    _, v = jax.lax.scan(lambda z, x: _filter_step(coef, z, x), _filter_init(coef, u[0]), u)
    return v


def _check_cutoff(cutoff, dt) -> None:
    if dt is not None and not cutoff < 0.5 / dt:
        raise ValueError(
            f"chattering cutoff {cutoff} Hz must be below the Nyquist frequency "
            f"1/(2 dt) = {0.5 / dt:g} Hz"
        )


def _normalise_cutoff(cutoff) -> float:
    c = float(cutoff)
    if not (math.isfinite(c) and c > 0):
        raise ValueError(f"chattering cutoff must be finite and > 0 Hz, got {cutoff!r}")
    return c


def chattering_index(t, e, r, u, dt, cutoff=10.0) -> dict:
    """Pure total variation per second and high-frequency energy share of ``u (N, n_u)``."""
    cutoff = _normalise_cutoff(cutoff)
    n, dt = check_horizon("chattering_index", u.shape[0], dt)
    _check_cutoff(cutoff, concrete_float(dt))
    v = highpass(u, cutoff, dt)
    tv = jnp.sum(jnp.abs(u[1:] - u[:-1]), axis=0)
    return {
        "tv_rate": tv / (n * dt),
        "hf_share": safe_div(jnp.sum(v * v, axis=0), jnp.sum(u * u, axis=0)),
    }


@dataclasses.dataclass(frozen=True)
class Chattering(Metric):
    """Streaming total variation per second and energy share above ``cutoff`` (Hz)."""

    cutoff: float = 10.0
    name: ClassVar[str] = "chattering"

    def __post_init__(self):
        object.__setattr__(self, "cutoff", _normalise_cutoff(self.cutoff))

    def init(self, n_e, n_u, dtype):
        z = jnp.zeros((n_u,), dtype)
        return {"u_prev": z, "tv": z, "z1": z, "z2": z, "energy_hf": z, "energy": z}

    def _update(self, acc, k, t, e, r, u, dt):
        coef = butter2_highpass(self.cutoff, dt)
        first = k == 0
        z0 = _filter_init(coef, u)
        z = (jnp.where(first, z0[0], acc["z1"]), jnp.where(first, z0[1], acc["z2"]))
        (z1, z2), v = _filter_step(coef, z, u)
        return {
            "u_prev": u,
            "tv": acc["tv"] + jnp.where(first, 0, jnp.abs(u - acc["u_prev"])),
            "z1": z1,
            "z2": z2,
            "energy_hf": acc["energy_hf"] + v * v,
            "energy": acc["energy"] + u * u,
        }

    def finalize(self, acc, n_steps, dt):
        n, dt = check_horizon(self.name, n_steps, dt)
        _check_cutoff(self.cutoff, concrete_float(dt))
        return {
            "tv_rate": acc["tv"] / (n * dt),
            "hf_share": safe_div(acc["energy_hf"], acc["energy"]),
        }

    def evaluate(self, t, e, r, u, dt):
        return chattering_index(t, e, r, u, dt, cutoff=self.cutoff)
