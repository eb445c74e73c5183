"""The six error indices of paper D: IAE, ISE, ITAE, ITSE, MSE, MAE, per error component.

Paper D (section 5, conclusion) names the indices but prints no formulas; these are their standard
definitions, integrated with the left rectangle rule on the sample grid ``t_k = k·dt``, k = 0..N−1,
horizon ``T = N·dt``:

- IAE  = Σ_k |e_k| dt          ≈ ∫₀ᵀ |e| dt
- ISE  = Σ_k e_k² dt           ≈ ∫₀ᵀ e² dt
- ITAE = Σ_k t_k |e_k| dt      ≈ ∫₀ᵀ t |e| dt
- ITSE = Σ_k t_k e_k² dt       ≈ ∫₀ᵀ t e² dt
- MSE  = (1/N) Σ_k e_k²   (= ISE / T)
- MAE  = (1/N) Σ_k |e_k|  (= IAE / T)

Each value has shape (n_e,): one index per component of the tracking error.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax.numpy as jnp

from jaxsmc.metrics.accumulator import Metric, check_horizon

__all__ = ["IntegralErrors", "integral_errors"]


def integral_errors(t, e, r, u, dt) -> dict:
    """Pure IAE, ISE, ITAE, ITSE, MSE, MAE (each (n_e,)) of ``e (N, n_e)`` on times ``t (N,)``."""
    _, dt = check_horizon("integral_errors", e.shape[0], dt)
    a = jnp.abs(e)
    s = e * e
    tw = t[:, None]
    return {
        "iae": jnp.sum(a, axis=0) * dt,
        "ise": jnp.sum(s, axis=0) * dt,
        "itae": jnp.sum(tw * a, axis=0) * dt,
        "itse": jnp.sum(tw * s, axis=0) * dt,
        "mse": jnp.mean(s, axis=0),
        "mae": jnp.mean(a, axis=0),
    }


@dataclasses.dataclass(frozen=True)
class IntegralErrors(Metric):
    """Streaming IAE, ISE, ITAE, ITSE (running rectangle sums); MSE, MAE from them at the end."""

    name: ClassVar[str] = "integral"

    def init(self, n_e, n_u, dtype):
        z = jnp.zeros((n_e,), dtype)
        return {"iae": z, "ise": z, "itae": z, "itse": z}

    def _update(self, acc, k, t, e, r, u, dt):
        a = jnp.abs(e) * dt
        s = e * e * dt
        return {
            "iae": acc["iae"] + a,
            "ise": acc["ise"] + s,
            "itae": acc["itae"] + t * a,
            "itse": acc["itse"] + t * s,
        }

    def finalize(self, acc, n_steps, dt):
        n, dt = check_horizon(self.name, n_steps, dt)
        horizon = n * dt
        return {**acc, "mse": acc["ise"] / horizon, "mae": acc["iae"] / horizon}

    def evaluate(self, t, e, r, u, dt):
        return integral_errors(t, e, r, u, dt)
