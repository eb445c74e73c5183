"""What a closed loop is made of: a plant, an actuator stage, a controller and a reference.

These are static descriptions (hashable, holding only functions and names); every number they act
on arrives as an explicit pytree argument, so one compiled rollout serves every sample and gain set.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax.numpy as jnp

__all__ = ["Plant", "Controller", "no_actuator"]


def _identity_output(x, p):
    return x


def no_actuator_init(p, x0):
    return ()


def no_actuator(t, u_cmd, astate, p):
    return u_cmd, astate


def _no_bound(x, p):
    return jnp.asarray(True)


@dataclasses.dataclass(frozen=True)
class Plant:
    """A plant: ``dynamics(t, x, u, p) -> ẋ`` with ``p`` its (possibly sampled) parameter pytree.

    - ``output(x, p) -> y``: what the controller measures (default: the full state).
    - ``error(x, ref, p) -> e``: the tracking-error vector the metrics integrate (shape (n_err,)).
    - ``actuate(t, u_cmd, astate, p) -> (u, astate)``: actuator stage applied at each control
      sample and held between samples (faults, allocation, limits); state from
      ``actuator_init(p, x0)``.
    - ``within_bounds(x, p) -> bool``: False marks a diverged sample (checked with isfinite).
    - ``command(x, ref, p) -> r``: the commanded output matching ``e`` (so the output is e + r);
      used by the lag metric. None: zeros (regulation).
    - ``error_names``: labels of the components of ``e`` (for reports).
    """

    name: str
    dynamics: Callable[..., Any]
    error: Callable[..., Any]
    output: Callable[..., Any] = _identity_output
    actuate: Callable[..., Any] = no_actuator
    actuator_init: Callable[..., Any] = no_actuator_init
    within_bounds: Callable[..., Any] = _no_bound
    command: Callable[..., Any] | None = None
    error_names: tuple[str, ...] = ()
    state_names: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class Controller:
    """A sampled controller with its own state.

    - ``init(gains, model, t0, y0, ref0) -> state``
    - ``step(gains, model, state, t, y, ref, dt) -> (u, state)``: called every control period
      ``dt``; adaptive laws and internal filters advance ``state`` over ``dt``.
    ``model`` is the controller's *nominal* knowledge of the plant (never the sampled truth),
    ``gains`` a pytree of tunable numbers: both explicit, so they vmap and differentiate.
    ``default_gains(task)`` returns the paper's gains for a task name.
    ``surface(gains, model, state, t, y, ref) -> s`` (optional) exposes the sliding variable
    for plots.
    """

    name: str
    init: Callable[..., Any]
    step: Callable[..., Any]
    gains_type: type
    default_gains: Callable[..., Any]
    surface: Callable[..., Any] | None = None
    description: str = ""
