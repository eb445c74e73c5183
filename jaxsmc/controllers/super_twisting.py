"""Plain super-twisting control ``sta`` on paper A's surface (eqs. (14)-(16), no adaptive terms).

``δ = (f2 B)⁻¹ (−c e2 − f1 + ẍ1d − λ ⊙ |s|^½ sign(s) + ν)``, ``ν̇ = −α ⊙ sign(s)``: on the nominal
model this is the reaching law eq. (15). ν advances by explicit Euler over the control period
(``ν ← ν − α sign(s) dt`` after δ is computed from the current ν). Gains as paper A §3: c = 1,
λ = 88, α = 5 on every channel. Both sign(s) (in |s|^½ sign(s) and in ν̇) are the gains'
``switching`` (``jaxsmc.controllers.switching``; default sign, the paper's; width ε = 1e-3 rad/s
for sat/tanh).

``gains.switching.discretization = "implicit"``: the backward-Euler super-twisting law of
Brogliato, Polyakov & Efimov (2020) in closed form (``jaxsmc.controllers.implicit``): with
r = s + dt (ν + δ̂), ξ = clip(r/(dt² α), −1, 1), √|s⁺| = y the root of y² + dt λ y + dt² α = |r|
(0 when |r| ≤ dt² α), the reaching term −λ y ξ + ν − α ξ dt and ν ← ν − α ξ dt; δ̂ is the
perturbation of ṡ measured over the last periods (the reconstruction of x2 = ν + δ).

Plant-agnostic: ``make(terms_fn)``, see ``jaxsmc.controllers.smc``.
"""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp

from jaxsmc.controllers import implicit
from jaxsmc.controllers.smc import (
    TASKS,
    default_switching,
    equivalent_term,
    sliding_surface,
    validate_channels,
)
from jaxsmc.controllers.switching import SIGN, Switching, sig, switch
from jaxsmc.pytree import check_choice, pytree_dataclass
from jaxsmc.sim.system import Controller

__all__ = ["STAGains", "STAState", "reaching_law", "default_gains", "make"]


@pytree_dataclass
class STAGains:
    """Surface slope ``c``, super-twisting gains ``lam`` (λ) and ``alpha`` (α), one per channel,
    and the ``switching`` that replaces sign(s) in both terms."""

    reads_observer = True  # its implicit law reconstructs the perturbation (switching.observer)

    c: jnp.ndarray
    lam: jnp.ndarray
    alpha: jnp.ndarray
    switching: Switching = Switching()

    def validate(self):
        return validate_channels(self, ("c", "lam", "alpha"))


@pytree_dataclass
class STAState:
    """The super-twisting integral term ν (eq. (15)); ``predictor``: the implicit law's
    reconstruction of the perturbation (``implicit.Predictor``; None for the explicit law)."""

    nu: jnp.ndarray
    predictor: Any = None


def reaching_law(lam, nu, s, switching: Switching = SIGN):
    """−λ |s|^½ sign(s) + ν, eq. (15), sign(s) as ``switching``; finite value and gradient at
    s = 0."""
    return -lam * sig(s, 0.5, switching) + nu


def default_gains(task: str = "launch-vehicle") -> STAGains:
    """Paper A §3's gains: c = 1, λ = 88, α = 5 on every channel."""
    check_choice("task", task, TASKS)
    return STAGains(
        c=jnp.ones(3),
        lam=jnp.full((3,), 88.0),
        alpha=jnp.full((3,), 5.0),
        switching=default_switching(),
    )


def make(terms_fn) -> Controller:
    """The super-twisting law (eqs. (14)-(16)) on a plant's error terms ``terms_fn``
    (see ``jaxsmc.controllers.smc.make``)."""

    def init(gains, model, t0, y0, ref0):
        nu = jnp.zeros((3,), y0.dtype)
        if gains.switching.discretization == "implicit":
            s0 = sliding_surface(gains.c, terms_fn(model, t0, y0, ref0)).astype(y0.dtype)
            return STAState(nu=nu, predictor=implicit.predictor_init(s0))
        return STAState(nu=nu)

    def surface(gains, model, state, t, y, ref):
        return sliding_surface(gains.c, terms_fn(model, t, y, ref))

    def step(gains, model, state, t, y, ref, dt):
        terms = terms_fn(model, t, y, ref)
        s = sliding_surface(gains.c, terms)
        if gains.switching.discretization == "implicit":
            w, xi, pred = implicit.super_twisting_step(
                s, state.nu, state.predictor, gains.lam, gains.alpha, dt, gains.switching
            )
            v = equivalent_term(gains.c, terms) + w
            nu = state.nu - gains.alpha * xi * dt  # ν⁺ = ν − α ξ dt, ξ ∈ Sgn(s⁺)
            return terms.g_inv(v), STAState(nu=nu, predictor=pred)
        v = equivalent_term(gains.c, terms) + reaching_law(gains.lam, state.nu, s, gains.switching)
        nu = state.nu - gains.alpha * switch(s, gains.switching) * dt  # ν̇ = −α sign(s)
        return terms.g_inv(v), STAState(nu=nu)

    return Controller(
        name="sta",
        init=init,
        step=step,
        gains_type=STAGains,
        default_gains=default_gains,
        surface=surface,
        description="plain super-twisting sliding mode (same surface and gains)",
    )
