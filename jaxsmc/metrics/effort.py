"""Control effort per control channel (left rectangle rule, u_k held over [t_k, t_k + dt)).

- ``effort_sq``  (n_u,): Σ_k u_k² dt   ≈ ∫ u² dt   (its sum over channels is ∫ ‖u‖² dt)
- ``effort_abs`` (n_u,): Σ_k |u_k| dt  ≈ ∫ |u| dt
- ``u_peak``     (n_u,): max_k |u_k|   (for actuator-limit checks)
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

import jax.numpy as jnp

from jaxsmc.metrics.accumulator import Metric, check_horizon

__all__ = ["ControlEffort", "control_effort"]


def control_effort(t, e, r, u, dt) -> dict:
    """Pure control effort of ``u (N, n_u)``; see the module docstring."""
    _, dt = check_horizon("control_effort", u.shape[0], dt)
    a = jnp.abs(u)
    return {
        "effort_sq": jnp.sum(u * u, axis=0) * dt,
        "effort_abs": jnp.sum(a, axis=0) * dt,
        "u_peak": jnp.max(a, axis=0),
    }


@dataclasses.dataclass(frozen=True)
class ControlEffort(Metric):
    """Streaming ∫u² dt, ∫|u| dt and max |u| per channel."""

    name: ClassVar[str] = "effort"

    def init(self, n_e, n_u, dtype):
        z = jnp.zeros((n_u,), dtype)
        return {"effort_sq": z, "effort_abs": z, "u_peak": z}

    def _update(self, acc, k, t, e, r, u, dt):
        a = jnp.abs(u)
        return {
            "effort_sq": acc["effort_sq"] + u * u * dt,
            "effort_abs": acc["effort_abs"] + a * dt,
            "u_peak": jnp.maximum(acc["u_peak"], a),
        }

    def finalize(self, acc, n_steps, dt):
        check_horizon(self.name, n_steps, dt)
        return dict(acc)

    def evaluate(self, t, e, r, u, dt):
        return control_effort(t, e, r, u, dt)
