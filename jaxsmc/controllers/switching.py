"""Switching functions for sliding-mode laws, safe in value *and* gradient at s = 0.

``jnp.sqrt(|s|)`` has an infinite derivative at 0 and ``s / |s|`` is 0/0; under ``jax.grad`` either
poisons a whole batch with NaN. The "double where" below keeps the untaken branch's argument away
from the singularity, so both the value and the gradient stay finite.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["sign", "sat", "smooth_sign", "sqrt_abs", "sig", "unit", "unit_sqrt", "SWITCHING"]


def sign(s):
    """sign(s); derivative 0 everywhere (the discontinuity carries no gradient)."""
    return jnp.sign(s)


def sat(s, phi):
    """Boundary-layer saturation sat(s/φ) = clip(s/φ, −1, 1)."""
    return jnp.clip(s / phi, -1.0, 1.0)


def smooth_sign(s, eps):
    """s / (|s| + ε): a smooth approximation of sign (used for gradient-friendly tuning)."""
    return s / (jnp.abs(s) + eps)


def sqrt_abs(s):
    """|s|^½ with derivative 0 (not ∞) at s = 0."""
    a = jnp.abs(s)
    nz = a > 0
    return jnp.where(nz, jnp.sqrt(jnp.where(nz, a, 1.0)), 0.0)


def sig(s, p):
    """sig(s)^p = |s|^p sign(s), finite gradient at s = 0 for p > 0."""
    a = jnp.abs(s)
    nz = a > 0
    return jnp.where(nz, jnp.where(nz, a, 1.0) ** p, 0.0) * jnp.sign(s)


def unit(e, eps=0.0):
    """e / ‖e‖ for a vector e (last axis); 0 at e = 0 with a finite gradient."""
    n2 = jnp.sum(e * e, axis=-1, keepdims=True)
    nz = n2 > 0
    n = jnp.sqrt(jnp.where(nz, n2, 1.0))
    return jnp.where(nz, e / (n + eps), 0.0)


def unit_sqrt(e):
    """e / ‖e‖^½ for a vector e (last axis); 0 at e = 0 with a finite gradient."""
    n2 = jnp.sum(e * e, axis=-1, keepdims=True)
    nz = n2 > 0
    return jnp.where(nz, e / jnp.where(nz, n2, 1.0) ** 0.25, 0.0)


SWITCHING = ("sign", "sat", "tanh")
