"""What a closed loop is made of: a plant, an actuator stage, a controller and a reference.

These are static descriptions (hashable, holding only functions and names); every number they act
on arrives as an explicit pytree argument, so one compiled rollout serves every sample and gain set.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

__all__ = ["Plant", "Controller", "Clock", "no_actuator"]


def _identity_output(x, p):
    return x


def no_actuator_init(p, x0):
    return ()


def no_actuator(t, u_cmd, astate, p):
    """The identity actuator stage: the command is applied as is (no faults, no limits)."""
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
    - ``project(x, p) -> x`` (optional): applied to the state after every integration step (e.g.
      renormalise a quaternion, wrap an angle); None: no projection. The initial state is not
      projected.
    - ``forcing(t, p) -> f`` (optional): the dynamics' inputs that depend on time and parameters
      but not on the state (disturbances, fuel use J(t), ...). When set, the rollout evaluates it
      once per integrator stage time for the whole step and calls ``dynamics(t, x, u, p, f)``
      with ``f = forcing(t, p)``; ``dynamics`` must give the same ẋ as without ``f`` (it computes
      ``forcing(t, p)`` itself when called with four arguments). On XLA:CPU this stops the
      time-only terms (sin ωt, ...) from being re-evaluated inside every kernel that reads them
      (docs/performance.md, "Performance II").
    - ``stage_forcing(t, offsets, p) -> (f, ...)`` (optional, with ``forcing``): ``forcing(t + δ,
      p)`` for each δ of ``offsets`` (Python floats, ``integrators.stage_offsets``: the step's
      stage times are t + δ), equal to it up to rounding. For a plant that can get the later
      stages from the first more cheaply than by evaluating each (harmonics by angle addition,
      e^(−a(t+δ)) = e^(−at) e^(−aδ)); when set, the rollout calls it once per step instead of
      ``forcing`` at each stage time.
    - ``compensated`` (default False): add each step's increment to the state by compensated
      (Kahan) summation, carrying the rounding error of x + Δx into the next step. For states
      much larger than their change per step: in float32 the RLV's V ≈ 2.4e4 ft/s changes by
      ~3e-4 ft/s per 0.5 ms step at entry, under half its ulp (1e-3), so plain summation leaves
      V frozen (+10 ft/s against float64 after 20 s). Costs one state-sized carry and three
      additions per state per step; a ``project`` acts on the sum, the carried error unchanged.
    - ``error_names``: labels of the components of ``e`` (for reports).
    - ``horizon_warnings(p, t_final) -> [str]`` (optional): what is legal but noteworthy about
      parameters ``p`` over the horizon (a fault that starts after it and never acts), said
      before a run (``jaxsmc.scenarios.check``); None: nothing to say.

    The state ``x`` may be any pytree of arrays (a 1-D vector is the common case); ``dynamics``
    returns ẋ with the same structure. The integrators, the divergence check and the freezing of a
    failed sample act leaf by leaf.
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
    project: Callable[..., Any] | None = None
    forcing: Callable[..., Any] | None = None
    stage_forcing: Callable[..., Any] | None = None
    compensated: bool = False
    horizon_warnings: Callable[..., Any] | None = None

    def __post_init__(self):
        if self.stage_forcing is not None and self.forcing is None:
            raise ValueError(
                f"Plant {self.name!r}: stage_forcing is set but forcing is None; the dynamics "
                "read the stage forcing only through forcing's f (set both, or neither)"
            )


@dataclasses.dataclass(frozen=True)
class Clock:
    """The exact time of a control sample, for time-varying laws (``Controller.uses_clock``).

    ``k`` (int32): the integration-step index of the sample, ``sample`` (int32) its control-sample
    index (k / steps per control period); ``t = k·dt``; ``t_go = (N − k)·dt`` the time to go to
    ``t_final = N·dt``. Both times are computed from the integers, so each is
    accurate to its own float resolution: in float32 at t ≈ 2000 s, ``t_final − t`` would be off
    by up to ulp(2000) ≈ 1.2e-4 s, while ``t_go`` is within one ulp of itself (about 1e-7
    relative) however small it is.
    """

    k: Any
    sample: Any
    t: Any
    t_go: Any

    @classmethod
    def at(cls, k, n_steps: int, dt: float, dtype, steps_per_control: int = 1) -> Clock:
        """The clock of integration step ``k`` (an int32 array) of an ``n_steps``-step run with
        integration step ``dt``."""
        k = jnp.asarray(k, jnp.int32)
        return cls(
            k=k,
            sample=k // steps_per_control,
            t=k.astype(dtype) * dt,
            t_go=(n_steps - k).astype(dtype) * dt,
        )


jax.tree_util.register_dataclass(Clock, data_fields=["k", "sample", "t", "t_go"], meta_fields=[])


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
    for plots (the rollout evaluates it on the state *before* the step at the row's sample).
    ``signals(gains, model, state, t, y, ref) -> dict[str, array]`` (optional) exposes internal
    quantities (adaptive estimates, held commands, inner-loop references) for plots and metrics;
    the rollout records them at each logged row (``Trajectory.signals``) and passes them to metrics
    that read signals. It is evaluated on the state *after* the controller's step at the row's
    control sample (the state that step carried forward, like ``u_cmd`` its output), with the
    row's time, true output and reference.
    ``uses_clock``: when True, ``init`` and ``step`` also receive the keyword ``clock``, a
    ``Clock`` with the sample's integer step index and its exact time and time to go (the other
    controllers keep their signatures). Call a controller through ``call_init``, ``call_step``
    and ``call_signals``, which pass ``clock`` only to controllers that take it.
    """

    name: str
    init: Callable[..., Any]
    step: Callable[..., Any]
    gains_type: type
    default_gains: Callable[..., Any]
    surface: Callable[..., Any] | None = None
    description: str = ""
    signals: Callable[..., Any] | None = None
    uses_clock: bool = False

    def call_init(self, gains, model, t0, y0, ref0, clock: Clock | None = None):
        if self.uses_clock:
            return self.init(gains, model, t0, y0, ref0, clock=clock)
        return self.init(gains, model, t0, y0, ref0)

    def call_step(self, gains, model, state, t, y, ref, dt, clock: Clock | None = None):
        if self.uses_clock:
            return self.step(gains, model, state, t, y, ref, dt, clock=clock)
        return self.step(gains, model, state, t, y, ref, dt)

    def call_signals(self, gains, model, state, t, y, ref) -> dict:
        """The controller's signals, ``{}`` when it has none."""
        if self.signals is None:
            return {}
        return dict(self.signals(gains, model, state, t, y, ref))
