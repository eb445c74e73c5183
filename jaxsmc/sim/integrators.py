"""Fixed-step integrators for ``dynamics(t, x, u, p)`` with the input held over the step (ZOH).

The state may be any pytree of arrays (``dynamics`` returns ẋ with the same structure); the update
is applied leaf by leaf, with the same operations in the same order as for a single array.

``forcing`` (optional): the plant's time-dependent inputs already evaluated at the integrator's
stage times (``stage_times``), one per distinct time; ``dynamics`` then receives them as a fifth
argument, ``dynamics(t, x, u, p, f)`` (``Plant.forcing``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = [
    "rk4",
    "euler",
    "rk4_increment",
    "euler_increment",
    "compensated_add",
    "INTEGRATOR_FNS",
    "INCREMENT_FNS",
    "stage_times",
]

_map = jax.tree_util.tree_map


def _call(f, forcing, i):
    def dynamics(t, x, u, p):
        dx = f(t, x, u, p) if forcing is None else f(t, x, u, p, forcing[i])
        _check_derivative(x, dx)
        return dx

    return dynamics


def _check_derivative(x, dx) -> None:
    """ẋ must have the state's structure and shapes (checked while tracing, so free at run time):
    a (1,) ẋ for a (2,) state would broadcast into every component, silently."""
    xs, dxs = jax.tree_util.tree_structure(x), jax.tree_util.tree_structure(dx)
    if xs != dxs:
        raise ValueError(f"the plant's dynamics returned ẋ of structure {dxs} for a state {xs}")
    for a, b in zip(jax.tree_util.tree_leaves(x), jax.tree_util.tree_leaves(dx)):
        if jnp.shape(a) != jnp.shape(b):
            raise ValueError(
                f"the plant's dynamics returned ẋ of shape {jnp.shape(b)} for a state of shape "
                f"{jnp.shape(a)}: it must match the state, leaf for leaf"
            )


def euler_increment(f, t, x, u, p, dt, forcing=None):
    """Explicit (forward) Euler's Δx over [t, t + dt]; u is constant over the step."""
    return _map(lambda fi: dt * fi, _call(f, forcing, 0)(t, x, u, p))


def rk4_increment(f, t, x, u, p, dt, forcing=None):
    """Classical fourth-order Runge-Kutta's Δx over [t, t + dt]; u is constant over the step."""
    h = 0.5 * dt
    k1 = _call(f, forcing, 0)(t, x, u, p)
    k2 = _call(f, forcing, 1)(t + h, _map(lambda xi, ki: xi + h * ki, x, k1), u, p)
    k3 = _call(f, forcing, 1)(t + h, _map(lambda xi, ki: xi + h * ki, x, k2), u, p)
    k4 = _call(f, forcing, 2)(t + dt, _map(lambda xi, ki: xi + dt * ki, x, k3), u, p)
    return _map(lambda a, b, c, d: (dt / 6.0) * (a + 2.0 * (b + c) + d), k1, k2, k3, k4)


def euler(f, t, x, u, p, dt, forcing=None):
    """Explicit (forward) Euler; u is constant over [t, t + dt]."""
    return _map(lambda xi, di: xi + di, x, euler_increment(f, t, x, u, p, dt, forcing))


def rk4(f, t, x, u, p, dt, forcing=None):
    """Classical fourth-order Runge-Kutta; u is constant over [t, t + dt]."""
    return _map(lambda xi, di: xi + di, x, rk4_increment(f, t, x, u, p, dt, forcing))


def compensated_add(x, c, dx):
    """``x + dx`` with Kahan's compensated summation: ``c`` is the rounding error the previous
    additions left out (start at zeros); returns (x + dx, the new c). An increment below half an
    ulp of x (float32: the RLV's V ≈ 2.4e4 ft/s changes by ~3e-4 ft/s per 0.5 ms step, half an
    ulp is 1e-3) is lost by ``x + dx``, every step; here it accumulates in c until it counts."""
    leaves, tree = jax.tree_util.tree_flatten(x)
    new, comp = [], []
    for xi, ci, di in zip(leaves, tree.flatten_up_to(c), tree.flatten_up_to(dx), strict=True):
        y = di - ci
        s = xi + y
        new.append(s)
        comp.append((s - xi) - y)
    return tree.unflatten(new), tree.unflatten(comp)


INTEGRATOR_FNS = {"rk4": rk4, "euler": euler}
INCREMENT_FNS = {"rk4": rk4_increment, "euler": euler_increment}


def stage_offsets(integrator: str, dt) -> tuple:
    """The offsets δ from the step's start t of ``stage_times``: t + δ is each stage time."""
    if integrator == "rk4":
        return (0.0, 0.5 * dt, dt)
    if integrator == "euler":
        return (0.0,)
    raise ValueError(f"integrator must be one of {sorted(INTEGRATOR_FNS)}, got {integrator!r}")


def stage_times(integrator: str, t, dt) -> tuple:
    """The distinct times at which ``integrator`` evaluates the dynamics over [t, t + dt], computed
    exactly as the integrator computes them (so a forcing evaluated there is the same bits)."""
    offsets = stage_offsets(integrator, dt)
    return (t,) + tuple(t + d for d in offsets[1:])
