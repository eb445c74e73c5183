"""Time-varying high-order sliding mode (TV-HOSM) with a convergence time fixed in advance.

Paper C (Tian, Fan, Zong, Wang & Wang 2013, J. Franklin Inst. 350, 1787-1807), eqs. (27)-(50),
as generic, jittable pieces for a MIMO system whose r-th output derivative is affine in the input,
``y^(r) = A_n + B_n u`` (eq. (28), nominal part of Assumption 1), with the same relative degree r
on every channel (the paper's two cases: r = 2 and r = 3 on all three attitude channels).

Index conventions (0-based in code, the paper is 1-based):

- ``ξ[i, k] = y_i^(k)``, k = 0..r−1 (the paper's ξ_(k+1)i, eq. (35)).
- ``c[i, k]`` multiplies ``ξ[i, k] − p_i^(k)`` (the paper's c_(k+1)i, eq. (36)); so
  ``c[i, r−1]`` is the paper's c_(r_i)i, the diagonal of C_M. Paper order: c1 = [200, 50, 1]
  means s = 200 e + 50 ė + ë.
- ``a[j, l]`` (``coefficients(r)``): j is the power index (the term t^(j+r)/tf^(j−l+r)), l the
  initial-derivative index (it multiplies ξ_(l+1)(0) = y^(l)(0)), as eq. (37)-(38) print it.

The polynomial (eq. (37)): for 0 ≤ t ≤ tf,
``p(t) = Σ_l ξ_l(0) [t^l / l! + Σ_j a[j, l] t^(j+r) / tf^(j−l+r)]`` and p(t) = 0 for t ≥ tf; in
τ = t/tf: ``p(t) = Σ_l ξ_l(0) tf^l φ_l(τ)``, ``φ_l(τ) = τ^l/l! + Σ_j a[j, l] τ^(j+r)``. Eq. (39)
says φ_l^(m)(1) = 0 for m = 0..r−1: r·r linear equations, r for each l, with the same matrix
``M[m, j] = (j+r)!/(j+r−m)!`` for every l and right-hand side ``−1/(l−m)!`` (m ≤ l; else 0).
``p^(m)(t) = Σ_l ξ_l(0) tf^(l−m) φ_l^(m)(τ)``. p is C^(r−1) on [0, ∞); p^(r), which the control
needs (P_f), jumps at tf (the "large discontinuity at tf" of the paper's case 1).

Sliding variable (eq. (36)): ``s_i = Σ_k c[i, k] (ξ[i, k] − p_i^(k)(t))``; s(0) = 0 exactly,
because p matches ξ(0) (Assumption 3).

Control (eqs. (32), (40), (44)): along the nominal model ṡ = C_M (u_s − P_f) + P_I with

- ``C_M = diag(c[i, r−1])`` (the coefficient of the highest derivative, eq. (44)),
- ``P_f = [p_i^(r)(t)]`` (the r-th derivative of the polynomial, eq. (44)),
- ``P_I = [Σ_{k=0}^{r−2} c[i, k] (ξ[i, k+1] − p_i^(k+1)(t))]`` (the lower-order part of ṡ: the
  paper's Σ_{k=1}^{r−1} c_ki (ξ̇_ki − p_i^(k)), with ξ̇_ki = ξ_(k+1)i; its last entry prints
  p_1 for p_m, a typo),

so ``u_s = P_f − C_M⁻¹ P_I − G switch(s)`` (eq. (40)) gives ṡ = −C_M G switch(s) and
``u = B_n⁻¹ (−A_n + u_s)`` (eq. (32)). ``switch`` is the core's ``Switching``: the paper's
simulations use sat(s/0.01) (§4.1), the default here; sign is ``Switching()``.

Case 2 (virtual control, eqs. (48)-(50)) is the same law with r = 3 on the moment derivative: the
state carries the integral of the virtual control (``TVHOSMState.integral``,
``integrate_virtual``), and the plant input is a function of it (eq. (50): M = I R⁻¹ ∫Ũ).

``make(terms_fn, r, virtual=..., apply=...)`` binds the law to a plant's error system as a
jaxsmc ``Controller`` (with the core's ``Clock``); ``make_chain(channels, r)`` is that for a chain
of integrators ``y^(r) = u + d(t)`` (A_n = −y_d^(r), B_n = I), the pattern of the RLV wrapper.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmc.controllers.error_system import OutputChain
from jaxsmc.controllers.switching import Switching, switch
from jaxsmc.pytree import check_choice, check_positive, pytree_dataclass, static_field
from jaxsmc.sim.system import Controller

__all__ = [
    "coefficients",
    "polynomial",
    "sliding_variable",
    "law_terms",
    "discontinuous_input",
    "decoupling_control",
    "evaluate",
    "TVHOSMGains",
    "TVHOSMState",
    "init_state",
    "integrate_virtual",
    "default_gains",
    "default_switching",
    "BOUNDARY_LAYER",
    "TASKS",
    "make",
    "make_chain",
]

#: Width of the paper's boundary layer, sat(s/0.01) (§4.1), in the units of s.
BOUNDARY_LAYER = 0.01
#: The paper's two gain sets (§4.2), by task (the word every controller uses for its variants).
TASKS = ("case1", "case2")


def _check_order(r) -> int:
    if isinstance(r, bool) or not isinstance(r, (int, np.integer)):
        raise ValueError(f"relative degree r must be an integer >= 1, got {r!r}")
    if r < 1:
        raise ValueError(f"relative degree r must be >= 1, got {r!r}")
    return int(r)


def _solve_exact(mat, rhs):
    """Gauss-Jordan elimination in exact rationals: ``mat`` (n×n), ``rhs`` (n×k) of Fractions."""
    n, k = len(mat), len(rhs[0])
    aug = [list(mat[i]) + list(rhs[i]) for i in range(n)]
    for col in range(n):
        piv = next(i for i in range(col, n) if aug[i][col] != 0)
        aug[col], aug[piv] = aug[piv], aug[col]
        pv = aug[col][col]
        aug[col] = [v / pv for v in aug[col]]
        for i in range(n):
            if i != col and aug[i][col] != 0:
                f = aug[i][col]
                aug[i] = [a - f * b for a, b in zip(aug[i], aug[col], strict=True)]
    return [[aug[i][n + q] for q in range(k)] for i in range(n)]


def _coefficients_exact(r: int):
    """a[j][l] as Fractions: eq. (39), φ_l^(m)(1) = 0 for m, l = 0..r−1."""
    mat = [
        [Fraction(math.factorial(j + r), math.factorial(j + r - m)) for j in range(r)]
        for m in range(r)
    ]
    rhs = [
        [Fraction(-1, math.factorial(q - m)) if m <= q else Fraction(0) for q in range(r)]
        for m in range(r)
    ]
    return _solve_exact(mat, rhs)  # rows j, columns l


def coefficients(r: int) -> np.ndarray:
    """The r×r array ``a[j, l]`` of eq. (39) (float64, solved exactly in rationals).

    j: power index (a[j, l] multiplies t^(j+r)/tf^(j−l+r), eq. (37)); l: initial-derivative index
    (the term multiplies ξ_(l+1)(0) = y^(l)(0)). r = 2: a00 = −3, a10 = 2, a01 = −2, a11 = 1.
    Depends on r only, not on tf. ValueError for r < 1 or a non-integer r.
    """
    r = _check_order(r)
    return np.array([[float(v) for v in row] for row in _coefficients_exact(r)], np.float64)


def _tables(r: int) -> np.ndarray:
    """D[m, l, n]: the coefficient of τ^n in φ_l^(m)(τ), m = 0..r, l = 0..r−1, n = 0..2r−1."""
    a = _coefficients_exact(r)
    k = [[Fraction(0)] * (2 * r) for _ in range(r)]  # φ_l(τ) = Σ_n k[l][n] τ^n
    for q in range(r):
        k[q][q] += Fraction(1, math.factorial(q))
        for j in range(r):
            k[q][j + r] += a[j][q]
    d = np.zeros((r + 1, r, 2 * r))
    for m in range(r + 1):
        for q in range(r):
            for n in range(2 * r - m):
                d[m, q, n] = float(k[q][n + m] * math.factorial(n + m) / math.factorial(n))
    return d


def polynomial(xi0, t, tf):
    """p(t) and its derivatives 0..r (eqs. (37)-(38)): shape ``xi0.shape[:-1] + (r + 1,)``.

    ``xi0[..., l] = y^(l)(0)`` (l = 0..r−1; r = ``xi0.shape[-1]``, static) are the output error
    and its derivatives captured at the start; ``t`` the time since then (≥ 0; earlier times give
    p(0)); ``tf`` > 0 the convergence time (a scalar or one per channel; may be traced). Entry m
    of the last axis is p^(m)(t): p^(m)(0) = xi0[..., m] for m < r, and every entry is exactly 0
    for t ≥ tf. Entry r (p^(r), used by P_f) is discontinuous at tf. Jittable, differentiable
    in xi0, t and tf (finite everywhere: τ is clipped to [0, 1] in both branches).
    """
    xi0 = jnp.asarray(xi0)
    r = xi0.shape[-1]
    dtype = jnp.result_type(xi0.dtype, jnp.asarray(t).dtype, jnp.asarray(tf).dtype, float)
    xi0 = xi0.astype(dtype)
    t = jnp.asarray(t, dtype)
    tf = jnp.asarray(tf, dtype)
    batch = jnp.broadcast_shapes(xi0.shape[:-1], t.shape, tf.shape)
    t = jnp.broadcast_to(t, batch)
    tf = jnp.broadcast_to(tf, batch)
    xi0 = jnp.broadcast_to(xi0, batch + (r,))
    tau = jnp.clip(t / tf, 0.0, 1.0)
    pw = [jnp.ones_like(tau)]  # τ^n, n = 0..2r−1
    for _ in range(2 * r - 1):
        pw.append(pw[-1] * tau)
    tfp = [jnp.ones_like(tf)]  # tf^q, q = 0..r
    for _ in range(r):
        tfp.append(tfp[-1] * tf)
    # p^(m) = tf^(−m) Σ_l ξ_l(0) tf^l φ_l^(m)(τ), φ_l^(m)(τ) = Σ_n D[m, l, n] τ^n: written out over
    # the constant table's nonzero entries (an einsum became a small matrix product, which
    # XLA:CPU runs as a kernel of its own: docs/performance.md, "Session 16").
    d = _tables(r)
    z = [xi0[..., q] * tfp[q] for q in range(r)]  # ξ_l(0) tf^l
    p = []
    for m in range(r + 1):
        terms = [z[q] * _weighted_sum(d[m, q], pw) for q in range(r) if np.any(d[m, q] != 0.0)]
        pm = sum(terms[1:], terms[0]) if terms else jnp.zeros_like(tau)
        p.append(pm / tfp[m])
    p = jnp.stack(p, axis=-1)
    return jnp.where((t < tf)[..., None], p, jnp.zeros_like(p))


def _weighted_sum(coeffs, values):
    """Σ_n coeffs[n]·values[n] over the nonzero constant coefficients (at least one)."""
    out = None
    for c, v in zip(coeffs, values, strict=True):
        if c != 0.0:
            out = float(c) * v if out is None else out + float(c) * v
    return out


def sliding_variable(c, xi, pd):
    """s_i = Σ_k c[i, k] (ξ[i, k] − p_i^(k)), eq. (36); ``pd`` may carry p^(r) (ignored)."""
    r = jnp.shape(xi)[-1]
    return jnp.sum(c * (xi - pd[..., :r]), axis=-1)


def law_terms(c, xi, pd):
    """(P_f, P_I, C_M) of eq. (44): P_f = p^(r), P_I = Σ_{k<r−1} c_k (ξ_(k+1) − p^(k+1)),
    C_M = c_(r−1) (the diagonal, as a vector). Shapes: c, xi (..., r); pd (..., r+1)."""
    r = jnp.shape(xi)[-1]
    p_f = pd[..., r]
    p_i = jnp.sum(c[..., : r - 1] * (xi[..., 1:] - pd[..., 1:r]), axis=-1)
    return p_f, p_i, c[..., r - 1]


def discontinuous_input(gains, xi, pd):
    """u_s = P_f − C_M⁻¹ P_I − G switch(s), eq. (40); returns ``(u_s, s)``."""
    s = sliding_variable(gains.c, xi, pd)
    p_f, p_i, c_m = law_terms(gains.c, xi, pd)
    return p_f - p_i / c_m - gains.G * switch(s, gains.switching), s


def _solve3(m, v):
    """m⁻¹ v for a 3×3 ``m`` by cofactors (Cramer), ``m`` scaled by its largest entry first (the
    RLV's B = R J⁻¹ is ~1e-8 in slug ft²: its determinant would underflow float32)."""
    s = jnp.max(jnp.abs(m))
    m = m / s
    c0 = jnp.stack([m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1], m[1, 2] * m[2, 0] - m[1, 0] * m[2, 2],
                    m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]])  # fmt: skip
    c1 = jnp.stack([m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2], m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0],
                    m[0, 1] * m[2, 0] - m[0, 0] * m[2, 1]])  # fmt: skip
    c2 = jnp.stack([m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1], m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2],
                    m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]])  # fmt: skip
    det = m[0, 0] * c0[0] + m[0, 1] * c0[1] + m[0, 2] * c0[2]
    # (m⁻¹)[i, j] = c_j[i] / det, so m⁻¹ v = (c0 v0 + c1 v1 + c2 v2) / det.
    return (c0 * v[0] + c1 * v[1] + c2 * v[2]) / (det * s)


def decoupling_control(u_s, a_n=None, b_n=None):
    """u = B_n⁻¹(−A_n + u_s), eq. (32); ``a_n`` None: 0, ``b_n`` None: the identity. A 3×3 B_n
    is solved in closed form (``_solve3``: a batched LAPACK LU was a quarter of the RLV loop's
    step on XLA:CPU), any other size with ``jnp.linalg.solve``."""
    v = u_s if a_n is None else u_s - a_n
    if b_n is None:
        return v
    if jnp.shape(b_n) == (3, 3):
        return _solve3(b_n, v)
    return jnp.linalg.solve(b_n, v)


@pytree_dataclass
class TVHOSMGains:
    """Surface coefficients ``c`` (channels × r, paper order: ``c[i, k]`` multiplies the k-th
    derivative of the error), switching gain ``G`` (units of y^(r); a number or one per channel),
    convergence time ``tf`` (s; a number or one per channel), the ``switching`` that replaces
    sign(s) (default sat with the paper's 0.01 layer), and the relative degree ``r`` (static)."""

    c: Any
    G: Any
    tf: Any
    switching: Switching = Switching(kind="sat", eps=BOUNDARY_LAYER)
    r: int = static_field(2)

    @property
    def channels(self) -> int:
        return int(np.shape(self.c)[0])

    def validate(self):
        _check_order(self.r)
        shape = np.shape(self.c)
        if len(shape) != 2 or shape[1] != self.r:
            raise ValueError(
                f"TVHOSMGains.c must have shape (channels, r={self.r}), got shape {shape}"
            )
        m = shape[0]
        check_positive("TVHOSMGains.c", self.c)
        for name in ("G", "tf"):
            value = getattr(self, name)
            check_positive(f"TVHOSMGains.{name}", value)
            if np.shape(value) not in ((), (m,)):
                raise ValueError(
                    f"TVHOSMGains.{name} must be a number or have shape ({m},), got shape "
                    f"{np.shape(value)}"
                )
        if not isinstance(self.c, jax.core.Tracer) and self.r > 1:
            for i, row in enumerate(np.asarray(self.c, np.float64)):
                roots = np.roots(row[::-1])  # c_(r−1) λ^(r−1) + … + c_0
                if np.any(roots.real >= 0):
                    raise ValueError(
                        f"TVHOSMGains.c[{i}] = {row.tolist()} is not Hurwitz (roots of "
                        f"Σ_k c_k λ^k: {np.round(roots, 6).tolist()}); the error would not stay "
                        "bounded inside the boundary layer"
                    )
        self.switching.validate("TVHOSMGains.switching", channels=m)
        return self


@pytree_dataclass
class TVHOSMState:
    """What the law remembers: ``xi0`` (channels × r) the output error and its derivatives at the
    capture time ``t0`` (the data of p, eq. (37)), and ``integral`` (channels; None unless the
    virtual control of case 2 is used): the integral of the virtual control, ∫Ũ dt (eq. (50))."""

    xi0: Any
    t0: Any
    integral: Any = None


def init_state(xi0, t0, integral=None) -> TVHOSMState:
    """The state that starts p at ``xi0`` at time ``t0`` (so s(t0) = 0)."""
    return TVHOSMState(xi0=jnp.asarray(xi0), t0=jnp.asarray(t0), integral=integral)


def evaluate(gains: TVHOSMGains, state: TVHOSMState, t, xi):
    """The whole law at time ``t`` for the measured ξ (channels × r): ``(u_s, s, pd)`` with
    pd = p^(0..r)(t − t0) (eq. (37)), s (eq. (36)) and u_s (eq. (40))."""
    pd = polynomial(state.xi0, t - state.t0, gains.tf)
    u_s, s = discontinuous_input(gains, xi, pd)
    return u_s, s, pd


def integrate_virtual(state: TVHOSMState, u_virtual, dt) -> TVHOSMState:
    """Case 2: advance ∫Ũ by explicit Euler over the control period (eqs. (49)-(50))."""
    return state.replace(integral=state.integral + u_virtual * dt)


def default_switching() -> Switching:
    """sat(s/0.01): the paper's boundary layer (§4.1)."""
    return Switching(kind="sat", eps=BOUNDARY_LAYER)


def default_gains(task: str = "case1", tf: float | None = None) -> TVHOSMGains:
    """The paper's gains (§4.2), three channels (α, β, σ).

    ``"case1"``: r = 2, tf = 2 s, G = 15, c = (5, 1) on every channel: the paper prints
    c = [10, 5, 1] for a relative-degree-2 surface, which has two coefficients; the last two are
    kept (MODELS.md decision). ``"case2"`` (virtual control): r = 3, tf = 2 s (the paper also
    runs 5 and 10: pass ``tf``), G = 20, c1 = [200, 50, 1], c2 = [300, 50, 1], c3 = [400, 50, 1].
    """
    check_choice("TV-HOSM task", task, TASKS)
    if task == "case1":
        c, g, r = np.tile([5.0, 1.0], (3, 1)), 15.0, 2
    else:
        c, g, r = np.array([[200.0, 50.0, 1.0], [300.0, 50.0, 1.0], [400.0, 50.0, 1.0]]), 20.0, 3
    return TVHOSMGains(
        c=jnp.asarray(c),
        G=jnp.asarray(g),
        tf=jnp.asarray(2.0 if tf is None else float(tf)),
        switching=default_switching(),
        r=r,
    )


def make(
    terms_fn,
    r: int,
    *,
    virtual: bool = False,
    apply=None,
    name: str = "tvhosm",
    default_gains_fn=None,
    description: str = "time-varying HOSM with prescribed convergence time (paper C)",
) -> Controller:
    """A ``Controller`` (``uses_clock``) running the TV-HOSM law on a plant's error system.

    ``terms_fn(model, t, y, ref, integral) -> OutputChain``: the measured ξ (channels × r:
    output error and its derivatives 0..r−1), the nominal A_n (channels; None: 0) and B_n
    (channels × channels; None: I) of y^(r) = A_n + B_n u (eq. (28),
    ``jaxsmc.controllers.error_system.OutputChain``); ``integral`` is the integrated virtual
    control (None unless ``virtual``), which ξ_(r−1) and A_n may depend on.

    - ``virtual`` False (case 1): the plant input is u = B_n⁻¹(−A_n + u_s), or
      ``apply(model, t, y, ref, u)`` when given.
    - ``virtual`` True (case 2, eqs. (48)-(50)): u is the virtual control Ũ = dM̃/dt; the state's
      ``integral`` M̃ starts at 0 and advances by explicit Euler over the control period
      (M̃ ← M̃ + Ũ dt); the plant input is ``apply(model, t, y, ref, M̃_new)`` (e.g. the RLV's
      M = I R⁻¹ M̃, eq. (50)), or M̃_new itself when ``apply`` is None; it is held over the period.

    ``init`` captures ξ(t0) (with M̃ = 0) and t0 = clock.t, so s(t0) = 0; ``step`` evaluates p
    at clock.t − t0. Signals: ``p`` (channels × (r+1)), ``s``, and ``integral`` when virtual.
    """
    r = _check_order(r)

    def _terms(gains, model, t, y, ref, integral):
        chain = terms_fn(model, t, y, ref, integral)
        return jnp.reshape(chain.xi, (gains.channels, r)), chain.drift, chain.gain

    def init(gains, model, t0, y0, ref0, *, clock):
        dtype = jnp.result_type(jnp.asarray(y0).dtype, float)
        integral = jnp.zeros((gains.channels,), dtype) if virtual else None
        xi0, _, _ = _terms(gains, model, clock.t, y0, ref0, integral)
        return init_state(xi0, clock.t, integral)

    def step(gains, model, state, t, y, ref, dt, *, clock):
        xi, a_n, b_n = _terms(gains, model, clock.t, y, ref, state.integral)
        u_s, _, _ = evaluate(gains, state, clock.t, xi)
        u = decoupling_control(u_s, a_n, b_n)
        if not virtual:
            return (u if apply is None else apply(model, t, y, ref, u)), state
        state = integrate_virtual(state, u, dt)
        m = state.integral
        return (m if apply is None else apply(model, t, y, ref, m)), state

    def surface(gains, model, state, t, y, ref):
        xi, _, _ = _terms(gains, model, t, y, ref, state.integral)
        return evaluate(gains, state, t, xi)[1]

    def signals(gains, model, state, t, y, ref):
        xi, _, _ = _terms(gains, model, t, y, ref, state.integral)
        _, s, pd = evaluate(gains, state, t, xi)
        out = {"p": pd, "s": s}
        if virtual:
            out["integral"] = state.integral
        return out

    def gains_for(task: str = ""):
        if default_gains_fn is not None:
            return default_gains_fn(task)
        if r not in (2, 3):
            raise ValueError(f"no paper gains for relative degree {r} (the paper's: 2 and 3)")
        return default_gains("case1" if r == 2 else "case2")

    return Controller(
        name=name,
        init=init,
        step=step,
        gains_type=TVHOSMGains,
        default_gains=gains_for,
        surface=surface,
        description=description,
        signals=signals,
        uses_clock=True,
    )


def make_chain(channels: int, r: int) -> Controller:
    """TV-HOSM for ``channels`` chains of integrators ``y_i^(r) = u_i + d_i(t)`` (nominal
    A_n = −y_d^(r), B_n = I): ``make`` with the chain's error system.

    The plant output ``y`` is the state, channel-major: ``y.reshape(channels, r)[i, k] = y_i^(k)``.
    The reference is the desired output and its derivatives 0..r, ``ref.reshape(channels, r+1)``
    (a scalar 0: regulation). ``model`` is unused (the nominal model is the chain). The RLV
    wrapper has the same shape, with ξ = (Z, Ż) from the attitude kinematics and A_n, B_n from
    eq. (46) (case 1), or ξ = (Z, Ż, Z̈) with Z̈ = Ξ + M̃ and ``virtual=True`` (case 2).
    """
    r = _check_order(r)

    def terms(model, t, y, ref, integral):
        refm = jnp.broadcast_to(jnp.asarray(ref, y.dtype).reshape(-1), (channels * (r + 1),))
        refm = refm.reshape(channels, r + 1)
        return OutputChain(y.reshape(channels, r) - refm[:, :r], drift=-refm[:, r])

    return make(
        terms,
        r,
        name="tvhosm-chain",
        description="time-varying HOSM with prescribed convergence time on integrator chains",
    )
