"""Fixed-step integrators for ``dynamics(t, x, u, p)`` with the input held over the step (ZOH)."""

from __future__ import annotations

__all__ = ["rk4", "euler", "INTEGRATOR_FNS"]


def euler(f, t, x, u, p, dt):
    return x + dt * f(t, x, u, p)


def rk4(f, t, x, u, p, dt):
    """Classical fourth-order Runge-Kutta; u is constant over [t, t + dt]."""
    h = 0.5 * dt
    k1 = f(t, x, u, p)
    k2 = f(t + h, x + h * k1, u, p)
    k3 = f(t + h, x + h * k2, u, p)
    k4 = f(t + dt, x + dt * k3, u, p)
    return x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


INTEGRATOR_FNS = {"rk4": rk4, "euler": euler}
