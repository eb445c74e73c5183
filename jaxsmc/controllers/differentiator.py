"""Levant's robust exact differentiator of arbitrary order n, sampled.

Levant (2003), "Higher-order sliding modes, differentiation and output-feedback control", Int. J.
Control 76(9-10), 924-941, recursive form: for an input f(t) with |f^(n+1)| ≤ L,

    ż_0 = v_0,  v_0 = −λ_n L^(1/(n+1)) |z_0 − f|^(n/(n+1)) sign(z_0 − f) + z_1,
    ż_i = v_i,  v_i = −λ_(n−i) L^(1/(n−i+1)) |z_i − v_(i−1)|^((n−i)/(n−i+1)) sign(z_i − v_(i−1))
                      + z_(i+1),                                           i = 1..n−1,
    ż_n = −λ_0 L sign(z_n − v_(n−1)),

so that z_i → f^(i) in finite time. ``LAMBDA`` = (λ_0, …, λ_5) = (1.1, 1.5, 2, 3, 5, 8), the
coefficients Levant (2003) gives for n ≤ 5 (n = 1 is the super-twisting differentiator
λ_1 = 1.5, λ_0 = 1.1). L (``DifferentiatorGains.L``) is a leaf: it may be per channel, traced,
batched.

Accuracy (Levant 2003, Theorems 5-7): with samples every τ and no noise,
|z_i − f^(i)| ≤ μ_i L τ^(n−i+1); with measurement noise bounded by ε (τ small),
|z_i − f^(i)| ≤ μ_i L^(i/(n+1)) ε^((n−i+1)/(n+1)), constants μ_i depending on n and λ only.

Discretisation: explicit (forward) Euler of the recursive form over the sample period τ, with the
Taylor terms of Livne & Levant (2014, "Proper discretization of homogeneity-based differentiators",
Proc. VSS) when ``taylor`` is True (the default):

    z_i ← z_i + τ v_i + Σ_(s=2)^(n−i) τ^s/s! z_(i+s).

Why: on the sliding mode z_i = f^(i) the plain Euler update z_i + τ z_(i+1) drops the Taylor
terms τ^s/s! f^(i+s) of f^(i)(t + τ); the differentiator must then absorb an O(τ²) error per step
with its discontinuous correction, which for n ≥ 2 degrades the homogeneous accuracy of the upper
derivatives (Livne & Levant). Adding the known Taylor terms costs n² multiplications and keeps
the O(τ^(n−i+1)) accuracy; for n = 1 the two schemes coincide. ``taylor=False`` is plain Euler.

The state (``DifferentiatorState.z``, shape (..., n+1)) is initialised from the first sample:
z_0 = f(t0), higher derivatives 0 (``init``). Every function broadcasts over leading (channel)
axes and vmaps.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmc.controllers.switching import sig
from jaxsmc.pytree import check_positive, pytree_dataclass, static_field, structure_field
from jaxsmc.sim.fusion import materialize

__all__ = [
    "LAMBDA",
    "DifferentiatorGains",
    "DifferentiatorState",
    "levant_gains",
    "init",
    "update",
    "run",
]

#: Levant's (2003) λ_0..λ_5 for differentiators of order n ≤ 5 (stage i of order n uses λ_(n−i)).
LAMBDA = (1.1, 1.5, 2.0, 3.0, 5.0, 8.0)


@pytree_dataclass
class DifferentiatorGains:
    """Lipschitz constant ``L`` of f^(n) (a bound on |f^(n+1)|; a number or one per channel, a
    leaf), the coefficients ``lam`` = (λ_0, …, λ_n) (a leaf of shape (n+1,); structure: Levant's
    table, whose ratios make the differentiator converge, never tuned: ``L`` scales it), and the
    static ``order`` n and ``taylor`` (Livne-Levant Taylor terms in the Euler step)."""

    L: Any
    lam: Any = structure_field()
    order: int = static_field(1)
    taylor: bool = static_field(True)

    def validate(self):
        n = self.order
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"DifferentiatorGains.order must be an integer >= 1, got {n!r}")
        check_positive("DifferentiatorGains.L", self.L)
        check_positive("DifferentiatorGains.lam", self.lam)
        if np.shape(self.lam) != (n + 1,):
            raise ValueError(
                f"DifferentiatorGains.lam must have shape ({n + 1},) (λ_0..λ_{n}), got shape "
                f"{np.shape(self.lam)}"
            )
        return self


@pytree_dataclass
class DifferentiatorState:
    """z[..., i] ≈ f^(i), i = 0..n."""

    z: Any


def levant_gains(order: int, L, taylor: bool = True) -> DifferentiatorGains:
    """Gains with Levant's λ for ``order`` ≤ 5 (``LAMBDA``); ValueError beyond (give ``lam``)."""
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise ValueError(f"differentiator order must be an integer >= 1, got {order!r}")
    if order >= len(LAMBDA):
        raise ValueError(
            f"Levant's λ are tabulated for orders up to {len(LAMBDA) - 1}, got order {order}; "
            "build DifferentiatorGains with your own lam"
        )
    return DifferentiatorGains(
        L=jnp.asarray(L), lam=jnp.asarray(LAMBDA[: order + 1]), order=int(order), taylor=taylor
    )


def init(f0, order: int) -> DifferentiatorState:
    """The state at the first sample: z_0 = f0, z_1..z_n = 0."""
    f0 = jnp.asarray(f0)
    dtype = jnp.result_type(f0.dtype, float)
    z = jnp.zeros(f0.shape + (order + 1,), dtype).at[..., 0].set(f0)
    return DifferentiatorState(z=z)


def _velocities(gains: DifferentiatorGains, z, f):
    """v_0..v_n of the recursive form (v_n = ż_n)."""
    n = gains.order
    L = jnp.asarray(gains.L, z.dtype)
    lam = jnp.asarray(gains.lam, z.dtype)
    v = []
    prev = f
    for i in range(n):
        k = n - i  # stage i uses λ_(n−i), L^(1/(n−i+1)), power (n−i)/(n−i+1)
        corr = -lam[k] * L ** (1.0 / (k + 1)) * sig(z[..., i] - prev, k / (k + 1))
        vi = corr + z[..., i + 1]
        v.append(vi)
        prev = vi
    v.append(-lam[0] * L * jnp.sign(z[..., n] - prev))
    return v


def update(
    gains: DifferentiatorGains, state: DifferentiatorState, f, dt, t=None
) -> DifferentiatorState:
    """One sample: the explicit Euler step over ``dt`` (with the Livne-Levant Taylor terms when
    ``gains.taylor``) driven by the new sample ``f``. ``t`` (optional, the unbatched time of
    the call): the velocities are computed once into a buffer (``sim.fusion.materialize``)."""
    z = state.z
    n = gains.order
    f = jnp.asarray(f, z.dtype)
    v = _velocities(gains, z, f)
    if t is not None:
        v = materialize(v, t)
    new = []
    for i in range(n + 1):
        zi = z[..., i] + dt * v[i]
        if gains.taylor:
            for s in range(2, n - i + 1):
                zi = zi + dt**s / math.factorial(s) * z[..., i + s]
        new.append(zi)
    return DifferentiatorState(z=jnp.stack(new, axis=-1))


def run(gains: DifferentiatorGains, f_samples, dt):
    """Differentiate the samples ``f_samples`` (time first, shape (T, ...)) taken every ``dt``:
    returns z (T, ..., n+1), row k the estimate of f^(0..n)(t_k) (row 0: ``init``; row k+1 is
    ``update`` of row k with sample k, explicit Euler)."""
    f_samples = jnp.asarray(f_samples)
    st0 = init(f_samples[0], gains.order)

    def body(st, f):
        st = update(gains, st, f, dt)
        return st, st.z

    _, zs = jax.lax.scan(body, st0, f_samples[:-1])
    return jnp.concatenate([st0.z[None], zs], axis=0)
