"""Plain super-twisting control ``sta`` on paper A's surface (eqs. (14)-(16), no adaptive terms).

``δ = (f2 B)⁻¹ (−c e2 − f1 + ẍ1d − λ ⊙ |s|^½ sign(s) + ν)``, ``ν̇ = −α ⊙ sign(s)``: on the nominal
model this is the reaching law eq. (15). ν advances by explicit Euler over the control period
(``ν ← ν − α sign(s) dt`` after δ is computed from the current ν). Gains as paper A §3: c = 1,
λ = 88, α = 5 on every channel.

Plant-agnostic: ``make(terms_fn)``, see ``jaxsmc.controllers.smc``.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsmc.controllers.smc import TASKS, equivalent_term, sliding_surface
from jaxsmc.controllers.switching import sig, sign
from jaxsmc.pytree import check_choice, check_positive, check_shape, pytree_dataclass
from jaxsmc.sim.system import Controller

__all__ = ["STAGains", "STAState", "reaching_law", "default_gains", "make"]


@pytree_dataclass
class STAGains:
    """Surface slope ``c``, super-twisting gains ``lam`` (λ) and ``alpha`` (α), one per channel."""

    c: jnp.ndarray
    lam: jnp.ndarray
    alpha: jnp.ndarray

    def validate(self):
        for name in ("c", "lam", "alpha"):
            check_positive(f"STAGains.{name}", getattr(self, name))
            check_shape(f"STAGains.{name}", getattr(self, name), (3,))
        return self


@pytree_dataclass
class STAState:
    """The super-twisting integral term ν (eq. (15))."""

    nu: jnp.ndarray


def reaching_law(lam, nu, s):
    """−λ |s|^½ sign(s) + ν, eq. (15); finite value and gradient at s = 0."""
    return -lam * sig(s, 0.5) + nu


def default_gains(task: str = "launch-vehicle") -> STAGains:
    check_choice("task", task, TASKS)
    return STAGains(c=jnp.ones(3), lam=jnp.full((3,), 88.0), alpha=jnp.full((3,), 5.0))


def make(terms_fn) -> Controller:
    def init(gains, model, t0, y0, ref0):
        return STAState(nu=jnp.zeros((3,), y0.dtype))

    def surface(gains, model, state, t, y, ref):
        return sliding_surface(gains.c, terms_fn(model, t, y, ref))

    def step(gains, model, state, t, y, ref, dt):
        terms = terms_fn(model, t, y, ref)
        s = sliding_surface(gains.c, terms)
        v = equivalent_term(gains.c, terms) + reaching_law(gains.lam, state.nu, s)
        return terms.g_inv(v), STAState(nu=state.nu - gains.alpha * sign(s) * dt)

    return Controller(
        name="sta",
        init=init,
        step=step,
        gains_type=STAGains,
        default_gains=default_gains,
        surface=surface,
        description="plain super-twisting sliding mode (same surface and gains)",
    )
