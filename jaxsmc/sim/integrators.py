"""Fixed-step integrators for ``dynamics(t, x, u, p)`` with the input held over the step (ZOH).

The state may be any pytree of arrays (``dynamics`` returns ẋ with the same structure); the update
is applied leaf by leaf, with the same operations in the same order as for a single array.

``forcing`` (optional): the plant's time-dependent inputs already evaluated at the integrator's
stage times (``stage_times``), one per distinct time; ``dynamics`` then receives them as a fifth
argument, ``dynamics(t, x, u, p, f)`` (``Plant.forcing``).
"""

from __future__ import annotations

import jax

__all__ = ["rk4", "euler", "INTEGRATOR_FNS", "stage_times"]

_map = jax.tree_util.tree_map


def _call(f, forcing, i):
    if forcing is None:
        return lambda t, x, u, p: f(t, x, u, p)
    return lambda t, x, u, p: f(t, x, u, p, forcing[i])


def euler(f, t, x, u, p, dt, forcing=None):
    """Explicit (forward) Euler; u is constant over [t, t + dt]."""
    return _map(lambda xi, fi: xi + dt * fi, x, _call(f, forcing, 0)(t, x, u, p))


def rk4(f, t, x, u, p, dt, forcing=None):
    """Classical fourth-order Runge-Kutta; u is constant over [t, t + dt]."""
    h = 0.5 * dt
    k1 = _call(f, forcing, 0)(t, x, u, p)
    k2 = _call(f, forcing, 1)(t + h, _map(lambda xi, ki: xi + h * ki, x, k1), u, p)
    k3 = _call(f, forcing, 1)(t + h, _map(lambda xi, ki: xi + h * ki, x, k2), u, p)
    k4 = _call(f, forcing, 2)(t + dt, _map(lambda xi, ki: xi + dt * ki, x, k3), u, p)
    return _map(lambda xi, a, b, c, d: xi + (dt / 6.0) * (a + 2.0 * (b + c) + d), x, k1, k2, k3, k4)


INTEGRATOR_FNS = {"rk4": rk4, "euler": euler}


def stage_times(integrator: str, t, dt) -> tuple:
    """The distinct times at which ``integrator`` evaluates the dynamics over [t, t + dt], computed
    exactly as the integrator computes them (so a forcing evaluated there is the same bits)."""
    if integrator == "rk4":
        return (t, t + 0.5 * dt, t + dt)
    if integrator == "euler":
        return (t,)
    raise ValueError(f"integrator must be one of {sorted(INTEGRATOR_FNS)}, got {integrator!r}")
