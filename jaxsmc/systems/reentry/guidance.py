"""Closed-loop reentry guidance by trajectory regulation (paper C §3.2, eq. (18)).

Along the nominal trajectory x*(t), u*(t) = (α*, σ*) (``jaxsmc.systems.reentry.trajectory``), the
translational error dynamics (eqs. (1)-(6)) are linearised, Δẋ = A(t) Δx + B(t) Δu (eq. (18)), and
the guidance law is ``u = u* + K(t) Δx`` with Δx measured on the true state (not on eq. (18)).

Decision (docs/assumptions.md): the paper obtains K(t) by an indirect pseudospectral method
(its ref. [42]); we take the time-varying LQR of eq. (18), K = −R⁻¹ Bᵀ P with the Riccati equation
−Ṗ = Aᵀ P + P A − P B R⁻¹ Bᵀ P + Q, P(t_f) = Q_f, integrated backward (RK4, float64 NumPy) on a
uniform grid. Q, R, Q_f follow Bryson's rule (1 / acceptable deviation²). A and B come from the
JAX plant by forward-mode differentiation. The table is computed once per (nominal, weights) and
travels in the scenario's ``ref_params`` (``GuidanceTable``), so a Monte-Carlo batch shares it.

The output is the attitude command Θ* = (α*, 0, σ*) + (Δα, 0, Δσ) with β* = 0 (coordinated flight),
Δα, Δσ clipped to ``gains.max_dalpha``, ``gains.max_dsigma`` and α to [``alpha_min``,
``alpha_max``]; ``gains.k_scale`` multiplies K (0: the open-loop nominal schedule).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmc.pytree import check_nonnegative, check_shape, pytree_dataclass, structure_field
from jaxsmc.sim.system import Controller

__all__ = [
    "GuidanceTable",
    "GuidanceRef",
    "GuidanceGains",
    "BRYSON_STATE",
    "BRYSON_CONTROL",
    "lqr_table",
    "reference",
    "GUIDANCE",
]

#: Bryson's rule scales (acceptable deviations) of Δx = (h ft, θ rad, φ rad, V ft/s, γ rad, χ rad)
#: and Δu = (α rad, σ rad): Q = diag(1/scale²), R likewise. The ground track (θ, φ, χ) has no
#: weight (scale ∞): holding the nominal track costs bank angle, hence lift and energy. Measured
#: with a 5 % lift-slope deficit: 18 700 ft and 1 320 ft/s short of TAEM when the track is held
#: too (scales 0.01 rad, 0.01 rad, 2°), 3 060 ft and 560 ft/s when only h, V, γ count.
BRYSON_STATE = (2000.0, np.inf, np.inf, 200.0, np.deg2rad(1.0), np.inf)
BRYSON_CONTROL = (np.deg2rad(2.0), np.deg2rad(10.0))


@pytree_dataclass
class GuidanceTable:
    """The nominal and its feedback gain on a uniform time grid ``t0 + i·step``, i = 0..n−1:
    ``x`` (n, 6) translational states, ``u`` (n, 2) (α, σ) rad, ``K`` (n, 2, 6)."""

    t0: Any
    step: Any
    x: Any
    u: Any
    K: Any

    def validate(self):
        n = np.shape(self.x)[0]
        check_shape("ref_params.x", self.x, (n, 6))
        check_shape("ref_params.u", self.u, (n, 2))
        check_shape("ref_params.K", self.K, (n, 2, 6))
        from jaxsmc.pytree import check_positive

        check_positive("ref_params.step", self.step)
        return self

    def span(self) -> tuple[float, float]:
        """[first, last] time of the grid (s): ``Scenario.validate`` refuses a run [0, t_final]
        outside it, where ``at`` would hold an end point instead of following the nominal."""
        t0, step = float(self.t0), float(self.step)
        return t0, t0 + (np.shape(self.x)[0] - 1) * step

    def at(self, t):
        """Linear interpolation at time ``t`` (clamped to the grid's ends)."""
        n = self.x.shape[0]
        s = (t - self.t0) / self.step
        i = jnp.clip(jnp.floor(s), 0, n - 2).astype(jnp.int32)
        w = jnp.clip(s - i, 0.0, 1.0)

        def lerp(a):
            return a[i] + w * (a[i + 1] - a[i])

        return lerp(self.x), lerp(self.u), lerp(self.K)


@pytree_dataclass
class GuidanceRef:
    """The scenario's reference at one time: nominal state ``x`` (6,), control ``u`` (2,), gain
    ``K`` (2, 6)."""

    x: Any
    u: Any
    K: Any


def reference(t, x, table: GuidanceTable) -> GuidanceRef:
    """The scenario reference law: the nominal and its gain at ``t``."""
    xn, un, k = table.at(t)
    return GuidanceRef(xn, un, k)


@pytree_dataclass
class GuidanceGains:
    """``k_scale`` multiplies K (1: the LQR design, 0: open-loop nominal); corrections limited to
    ``max_dalpha``, ``max_dsigma`` (rad); α command kept in [``alpha_min``, ``alpha_max``] (rad).
    The limits are structure (a specification of the command, never tuned)."""

    k_scale: Any = 1.0
    max_dalpha: Any = structure_field(float(np.deg2rad(10.0)))
    max_dsigma: Any = structure_field(float(np.deg2rad(30.0)))
    alpha_min: Any = structure_field(0.0)
    alpha_max: Any = structure_field(float(np.deg2rad(45.0)))

    def validate(self):
        for name in ("k_scale", "max_dalpha", "max_dsigma", "alpha_min"):
            check_nonnegative(f"gains.outer.{name}", getattr(self, name))
        if np.ndim(self.alpha_max) == 0 and np.ndim(self.alpha_min) == 0:
            if not float(self.alpha_max) > float(self.alpha_min):
                raise ValueError(
                    f"gains.outer.alpha_max must exceed alpha_min ({self.alpha_min!r}), "
                    f"got {self.alpha_max!r}"
                )
        return self


def lqr_table(
    t,
    x,
    u,
    dynamics,
    q_scale=BRYSON_STATE,
    r_scale=BRYSON_CONTROL,
    qf_scale=None,
    substeps: int = 4,
) -> np.ndarray:
    """K(t) (n, 2, 6) of the time-varying LQR of eq. (18) along the nominal ``x`` (n, 6), ``u``
    (n, 2) on the uniform grid ``t`` (n,).

    ``dynamics(xt, u) -> ẋt`` is the translational model (JAX); its Jacobians A, B are taken at
    each grid point in float64 and interpolated linearly inside an interval; the Riccati
    equation is integrated backward with RK4 (``substeps`` per interval) from P(t_f) =
    diag(1/qf_scale²) (default: the running weights).
    """
    t = np.asarray(t, np.float64)
    with jax.enable_x64(True):
        jac = jax.jit(jax.vmap(jax.jacfwd(dynamics, argnums=(0, 1))))
        a, b = jac(jnp.asarray(x, jnp.float64), jnp.asarray(u, jnp.float64))
        a, b = np.asarray(a), np.asarray(b)
    q = np.diag(1.0 / np.square(np.asarray(q_scale, np.float64)))
    r_inv = np.diag(np.square(np.asarray(r_scale, np.float64)))
    qf = q if qf_scale is None else np.diag(1.0 / np.square(np.asarray(qf_scale, np.float64)))

    def pdot(p, am, bm):
        return -(am.T @ p + p @ am - p @ bm @ r_inv @ bm.T @ p + q)

    n = len(t)
    k = np.zeros((n, 2, 6))
    p = qf.copy()
    k[-1] = -r_inv @ b[-1].T @ p
    for i in range(n - 1, 0, -1):
        h = (t[i - 1] - t[i]) / substeps  # negative: backward in time
        # A, B linear in the interval: w = 0 at t_i, 1 at t_{i-1}
        ab = [
            ((1 - w) * a[i] + w * a[i - 1], (1 - w) * b[i] + w * b[i - 1])
            for w in np.arange(2 * substeps + 1) / (2 * substeps)
        ]
        for j in range(substeps):
            k1 = pdot(p, *ab[2 * j])
            k2 = pdot(p + 0.5 * h * k1, *ab[2 * j + 1])
            k3 = pdot(p + 0.5 * h * k2, *ab[2 * j + 1])
            k4 = pdot(p + h * k3, *ab[2 * j + 2])
            p = p + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            p = 0.5 * (p + p.T)
        k[i - 1] = -r_inv @ b[i - 1].T @ p
    if not np.all(np.isfinite(k)):
        raise ValueError("the guidance Riccati equation diverged: check the weights and nominal")
    return k


def _init(gains, model, t0, y0, ref0):
    return ()


def _step(gains: GuidanceGains, model, state, t, y, ref: GuidanceRef, dt):
    dx = y[:6] - ref.x
    du = gains.k_scale * (ref.K @ dx)
    dalpha = jnp.clip(du[0], -gains.max_dalpha, gains.max_dalpha)
    dsigma = jnp.clip(du[1], -gains.max_dsigma, gains.max_dsigma)
    alpha = jnp.clip(ref.u[0] + dalpha, gains.alpha_min, gains.alpha_max)
    sigma = ref.u[1] + dsigma
    return jnp.stack([alpha, jnp.zeros_like(alpha), sigma]), state


def _signals(gains, model, state, t, y, ref: GuidanceRef):
    return {
        "alpha_nominal": ref.u[0],
        "sigma_nominal": ref.u[1],
        "dh": y[0] - ref.x[0],
        "dv": y[3] - ref.x[3],
        "dgamma": y[4] - ref.x[4],
    }


def _default_gains(task: str = "") -> GuidanceGains:
    return GuidanceGains()


GUIDANCE = Controller(
    "guidance",
    _init,
    _step,
    GuidanceGains,
    _default_gains,
    description="trajectory-regulation guidance u = u* + K(t)Δx, time-varying LQR (paper C eq. 18)",
    signals=_signals,
)
