"""Classical sliding-mode control on paper A's surface: ``smc`` (sign), ``smc-bl`` (boundary layer).

Both use the surface of eq. (14), ``s = c e1 + e2``, and the equivalent control of the error system
eq. (9): ``δ = (f2 B)⁻¹ (−c e2 − f1 + ẍ1d − k ⊙ sw(s))`` so that ``ṡ = −k ⊙ sw(s)`` on the nominal
model, with ``sw`` the gains' ``switching`` (``jaxsmc.controllers.switching``): sign for ``smc``,
the boundary layer sat(s/φ) for ``smc-bl`` (the law paper A cites as its ref. [8]). The two are one
law with different default switching; either takes any switching.

``gains.switching.discretization``: ``"explicit"`` (the default: sw(s) at the sample, held) or
``"implicit"``: ``v = … − k ξ`` with ξ = clip(s/(k dt), −1, 1) (sign; clip(s/(ε + k dt)) for sat,
a fixed-step solve for tanh), the selection of Sgn at the next sample's predicted s
(``jaxsmc.controllers.implicit.first_order``; docs/discretization.md).

The law is written once against the error system ṡ = F + G u (``jaxsmc.controllers.error_system``):
``first_order(es, k, dt, switching)`` is the input of ṡ = −k sw(s). ``make(system)`` binds it to a
plant, ``system(gains, model, state, t, y, ref)`` returning the ``ErrorSystem`` on the surface of
the gains (paper A's: ``jaxsmc.systems.launch_vehicle.plant.error_system``).

Default gains for task ``"launch-vehicle"`` (paper A gives none for these baselines):
- c = 1 (paper A's surface);
- k = [0.5, 0.05, 0.05] rad/s²: about 2.5× the largest fault-induced ṡ perturbation of paper A's
  scenarios on each channel (|f2 B θ| = 0.20 rad/s² roll, 0.02 yaw/pitch for booster 3's 3.5° bias),
  so the reaching condition holds with margin;
- switching width ε = φ = 1e-3 rad/s (``smc-bl``'s layer, and the width of every launch-vehicle
  law's sat/tanh switching): the thinnest layer whose discrete linear gain k·dt/φ stays ≤ 0.5 at
  dt = 1 ms, so the sampled loop inside the layer is monotone (no period-2 chatter).
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsmc.controllers import implicit
from jaxsmc.controllers.switching import Switching, switch
from jaxsmc.pytree import check_choice, check_positive, check_shape, pytree_dataclass
from jaxsmc.sim.system import Controller

__all__ = [
    "ClassicalSMCGains",
    "first_order",
    "make",
    "make_bl",
    "default_gains",
    "default_gains_bl",
    "default_switching",
    "EPS",
    "TASKS",
]

TASKS = ("launch-vehicle",)
#: Default switching width ε (rad/s) of the launch-vehicle laws (smc-bl's boundary layer φ).
EPS = 1e-3


def default_switching(kind: str = "sign") -> Switching:
    """The launch-vehicle laws' default switching: ``kind`` with ε = 1e-3 rad/s on each channel.

    ε is a (3,) array, as smc-bl's φ always was: with a scalar ε the batched rollout (vmap)
    compiled to different rounding, so smc-bl's Monte-Carlo metrics were no longer bit-identical.
    """
    return Switching(kind, jnp.full((3,), EPS))


def validate_channels(gains, names):
    """Each of ``names`` > 0 with one entry per channel (3), and the gains' switching."""
    cls = type(gains).__name__
    for name in names:
        value = getattr(gains, name)
        check_positive(f"{cls}.{name}", value)
        check_shape(f"{cls}.{name}", value, (3,))
    gains.switching.validate(f"{cls}.switching", channels=3)
    return gains


@pytree_dataclass
class ClassicalSMCGains:
    """Surface slope ``c`` (1/s) and switching gain ``k`` (rad/s²), one per channel, and the
    ``switching`` that replaces sign(s) (sign for ``smc``, sat with φ = ε for ``smc-bl``)."""

    c: jnp.ndarray
    k: jnp.ndarray
    switching: Switching = Switching()

    def validate(self):
        return validate_channels(self, ("c", "k"))


def first_order(es, k, dt, switching: Switching):
    """The input of the first-order law ṡ = −k sw(s) on the error system ``es`` (eq. (16) of
    paper A with its reaching term; eqs. (15)-(16), (33) of paper D): sw(s) at the sample, held
    (explicit), or the selection ξ of Sgn(s⁺) that puts the predicted s one period ahead on the
    surface when |s| ≤ k dt (implicit, ``jaxsmc.controllers.implicit.first_order``)."""
    if switching.discretization == "implicit":
        xi = implicit.first_order(es.s, k, dt, switching)
    else:
        xi = switch(es.s, switching)
    return es.input(k * xi)


def default_gains(task: str = "launch-vehicle") -> ClassicalSMCGains:
    """``smc``: c = 1, k = [0.5, 0.05, 0.05], sign switching (width ε = 1e-3 kept for sat/tanh)."""
    check_choice("task", task, TASKS)
    return ClassicalSMCGains(
        c=jnp.ones(3), k=jnp.asarray([0.5, 0.05, 0.05]), switching=default_switching()
    )


def default_gains_bl(task: str = "launch-vehicle") -> ClassicalSMCGains:
    """``smc-bl``: the gains of ``smc`` with the boundary layer sat(s/φ), φ = 1e-3 rad/s."""
    return default_gains(task).replace(switching=default_switching("sat"))


def _init(gains, model, t0, y0, ref0):
    return ()


def _make(name, defaults, description, system):
    def surface(gains, model, state, t, y, ref):
        return system(gains, model, state, t, y, ref).s

    def step(gains, model, state, t, y, ref, dt):
        es = system(gains, model, state, t, y, ref)
        return first_order(es, gains.k, dt, gains.switching), state

    return Controller(
        name=name,
        init=_init,
        step=step,
        gains_type=ClassicalSMCGains,
        default_gains=defaults,
        surface=surface,
        description=description,
    )


def make(system) -> Controller:
    """Classical SMC ``smc``: ṡ = −k sign(s) (eqs. (9), (14); any ``gains.switching``)."""
    return _make("smc", default_gains, "classical sliding mode, sign switching", system)


def make_bl(system) -> Controller:
    """Boundary-layer SMC ``smc-bl``: ṡ = −k sat(s/φ), the law of ``smc`` with sat switching."""
    return _make(
        "smc-bl",
        default_gains_bl,
        "sliding mode with a boundary layer, sat(s/phi)",
        system,
    )
