"""Classical sliding-mode control on paper A's surface: ``smc`` (sign), ``smc-bl`` (boundary layer).

Both use the surface of eq. (14), ``s = c e1 + e2``, and the equivalent control of the error system
eq. (9): ``δ = (f2 B)⁻¹ (−c e2 − f1 + ẍ1d − k ⊙ sw(s))`` so that ``ṡ = −k ⊙ sw(s)`` on the nominal
model, with ``sw = sign`` (``smc``) or ``sat(s/φ)`` (``smc-bl``, the boundary-layer law paper A
cites as its ref. [8]).

The controllers are plant-agnostic: ``make(terms_fn)`` binds them to a plant's error system,
``terms_fn(model, t, y, ref)`` returning an object with ``e1``, ``e2``, ``f1``, ``ddx1d`` and
``g_inv(v)`` (see ``jaxsmc.plants.launch_vehicle.TrackingTerms``).

Default gains for task ``"launch-vehicle"`` (paper A gives none for these baselines):
- c = 1 (paper A's surface);
- k = [0.5, 0.05, 0.05] rad/s²: about 2.5× the largest fault-induced ṡ perturbation of paper A's
  scenarios on each channel (|f2 B θ| = 0.20 rad/s² roll, 0.02 yaw/pitch for booster 3's 3.5° bias),
  so the reaching condition holds with margin;
- φ = 1e-3 rad/s (``smc-bl``): the thinnest layer whose discrete linear gain k·dt/φ stays ≤ 0.5
  at dt = 1 ms, so the sampled loop inside the layer is monotone (no period-2 chatter).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsmc.controllers.switching import sat, sign
from jaxsmc.pytree import check_choice, check_positive, check_shape, pytree_dataclass
from jaxsmc.sim.system import Controller

__all__ = [
    "SMCGains",
    "SMCBLGains",
    "sliding_surface",
    "equivalent_term",
    "make",
    "make_bl",
    "default_gains",
    "default_gains_bl",
    "TASKS",
]

TASKS = ("launch-vehicle",)


def _validate(gains, names):
    for name in names:
        value = getattr(gains, name)
        check_positive(f"{type(gains).__name__}.{name}", value)
        check_shape(f"{type(gains).__name__}.{name}", value, (3,))
    return gains


@pytree_dataclass
class SMCGains:
    """Surface slope ``c`` (1/s) and switching gain ``k`` (rad/s²), one per channel."""

    c: jnp.ndarray
    k: jnp.ndarray

    def validate(self):
        return _validate(self, ("c", "k"))


@pytree_dataclass
class SMCBLGains:
    """``c``, ``k`` as ``SMCGains`` and the boundary-layer width ``phi`` (units of s, rad/s)."""

    c: jnp.ndarray
    k: jnp.ndarray
    phi: jnp.ndarray

    def validate(self):
        return _validate(self, ("c", "k", "phi"))


def sliding_surface(c, terms):
    """s = c e1 + e2, eq. (14) of paper A."""
    return c * terms.e1 + terms.e2


def equivalent_term(c, terms):
    """−c e2 − f1 + ẍ1d: the part of eq. (16) that cancels the nominal ṡ dynamics."""
    return -c * terms.e2 - terms.f1 + terms.ddx1d


def default_gains(task: str = "launch-vehicle") -> SMCGains:
    check_choice("task", task, TASKS)
    return SMCGains(c=jnp.ones(3), k=jnp.asarray([0.5, 0.05, 0.05]))


def default_gains_bl(task: str = "launch-vehicle") -> SMCBLGains:
    g = default_gains(task)
    return SMCBLGains(c=g.c, k=g.k, phi=jnp.full((3,), 1e-3))


def _init(gains, model, t0, y0, ref0):
    return ()


def _make(name, switch, gains_type, defaults, description, terms_fn):
    def surface(gains, model, state, t, y, ref):
        return sliding_surface(gains.c, terms_fn(model, t, y, ref))

    def step(gains, model, state, t, y, ref, dt):
        terms = terms_fn(model, t, y, ref)
        s = sliding_surface(gains.c, terms)
        return terms.g_inv(equivalent_term(gains.c, terms) - gains.k * switch(gains, s)), state

    return Controller(
        name=name,
        init=_init,
        step=step,
        gains_type=gains_type,
        default_gains=defaults,
        surface=surface,
        description=description,
    )


def make(terms_fn) -> Controller:
    """Classical SMC ``smc``: ṡ = −k sign(s)."""
    return _make(
        "smc",
        lambda g, s: sign(s),
        SMCGains,
        default_gains,
        "classical sliding mode, sign switching",
        terms_fn,
    )


def make_bl(terms_fn) -> Controller:
    """Boundary-layer SMC ``smc-bl``: ṡ = −k sat(s/φ)."""
    return _make(
        "smc-bl",
        lambda g, s: sat(s, g.phi),
        SMCBLGains,
        default_gains_bl,
        "sliding mode with a boundary layer, sat(s/phi)",
        terms_fn,
    )
