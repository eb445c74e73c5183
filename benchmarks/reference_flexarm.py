"""The flexible-arm closed loop written three ways outside jaxsmc (the light end of the range).

Same equations as ``flexarm-tracking`` with the ``asosmc`` controller in jaxsmc: the linear
two-link plant of paper D eqs. (11)-(12) with the matched current disturbance
(``jaxsmc.systems.flexible_arm.plant.dynamics``: A (sin ωt cos φ + cos ωt sin φ) when the scenario's
``Params.fast_math`` says so, its default, else A sin(ωt + φ), as jaxsmc computes it), RK4 with
the input held over the step, the adaptive super-twisting law eqs. (22)-(23) on the surfaces
(27)-(30) with the estimates b̂ of eq. (38) advanced by explicit Euler
(``jaxsmc.systems.flexible_arm.controllers``), the rectangle-rule metrics IAE, ISE, ITAE, ITSE
and the peak |e| on e = (θ11 − x_d1, θ12, θ21 − x_d2, θ22), and a sample frozen when it leaves the
valid set (|θ_i1| < 2π, |θ_i2| < π/2, finite).

``run_loop`` (per-sample Python/NumPy loop), ``run_vectorized`` (NumPy across the samples, sample
axis last) and ``run_numba`` (scalar kernel, ``prange`` over samples), as in ``reference_lv``.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from benchmarks.reference_common import (
    METRIC_KEYS,
    BatchProblem,
    accumulate,
    batched,
    first,
    shared,
    stack_samples,
)
from jaxsmc.systems.flexible_arm.controllers import ESTIMATED
from jaxsmc.systems.flexible_arm.plant import ANGLE_BOUND, DEFLECTION_BOUND

__all__ = ["ArmProblem", "problem", "run_loop", "run_vectorized", "run_numba", "METRIC_KEYS"]

_PHYS = ("J11", "J12", "B11", "Ks1", "Ktg1", "J21", "J22", "B21", "B22", "B22h", "Ks2", "Ktg2")
_GAINS = ("c1", "c2", "c3", "c4", "a11", "a12", "a21", "a22", "k11", "k12", "k21", "k22")


@dataclasses.dataclass
class ArmProblem(BatchProblem):
    """Host arrays of one batch (sample axis last): true plant ``p``, nominal ``m``, gains ``g``,
    reference ``r`` (shared, trailing axis 1), ``x0`` (8, N), ``dt``, ``n_steps``, ``kc``;
    ``angle_addition``: the disturbance by angle addition (``Params.fast_math``)."""

    angle_addition: bool = False


def problem(batch) -> ArmProblem:
    """Host arrays of a batched flexible-arm Scenario with the ``asosmc`` controller."""
    if batch.controller.name != "asosmc":
        raise ValueError(f"the flexarm reference implements asosmc, got {batch.controller.name!r}")
    if batch.gains.estimate_init != "zero":
        raise ValueError("the flexarm reference starts the estimates at zero (the paper's choice)")
    m, g, r = (shared(first(t)) for t in (batch.model, batch.gains, batch.ref_params))
    return ArmProblem(
        p=batched(batch.params),
        m=m,
        g=g,
        r=r,
        x0=np.moveaxis(np.asarray(batch.x0, np.float64), 0, -1),
        dt=float(batch.dt),
        n_steps=batch.n_steps,
        kc=batch.steps_per_control,
        angle_addition=bool(batch.params.fast_math),
    )


# -- NumPy functions (leading axes the model's, optional trailing sample axis) -------------------
def _b(p):
    """b1..b10 of eqs. (7)-(12)."""
    inv12 = 1.0 / p["J11"] + 1.0 / p["J12"]
    inv22 = 1.0 / p["J21"] + 1.0 / p["J22"]
    return [
        p["B11"] / p["J11"],
        p["Ks1"] / p["J11"],
        p["Ktg1"] / p["J11"],
        p["Ks1"] * inv12,
        p["Ks2"] / p["J21"],
        p["Ktg2"] / p["J21"],
        p["B21"] / p["J21"],
        p["Ks2"] * inv22,
        p["B22h"] / p["J21"],
        p["B22"] * inv22,
    ]


def _disturbance(t, p, angle_addition):
    a, w, ph = p["dist_amp"], p["dist_freq"], p["dist_phase"]
    if angle_addition:
        return a * (np.sin(w * t) * np.cos(ph) + np.cos(w * t) * np.sin(ph))
    return a * np.sin(w * t + ph)


def _dynamics(t, x, u, p, angle_addition=False):
    b1, b2, b3, b4, b5, b6, b7, b8, b9, b10 = _b(p)
    i = u + _disturbance(t, p, angle_addition)
    acc1 = -b1 * x[2] + b2 * x[1] + b3 * i[0]
    acc2 = -b7 * x[6] + b5 * x[5] + b9 * x[7] + b6 * i[1]
    return np.stack(
        [
            x[2],
            x[3],
            acc1,
            b1 * x[2] - b4 * x[1] - b3 * i[0],
            x[6],
            x[7],
            acc2,
            b7 * x[6] - b8 * x[5] - b10 * x[7] - b6 * i[1],
        ]
    )


def _rk4(t, x, u, p, dt, aa):
    h = 0.5 * dt
    k1 = _dynamics(t, x, u, p, aa)
    k2 = _dynamics(t + h, x + h * k1, u, p, aa)
    k3 = _dynamics(t + h, x + h * k2, u, p, aa)
    k4 = _dynamics(t + dt, x + dt * k3, u, p, aa)
    return x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def _reference(t, r):
    a, w = r["amp"], r["omega"]
    sn, cs = np.sin(w * t), np.cos(w * t)
    return a * sn, a * w * cs, -a * w * w * sn


def _error(x, pos):
    return np.stack([x[0] - pos[0], x[1], x[4] - pos[1], x[5]])


def _control(t, y, z, bhat, m, g, r, dtc):
    """u of eqs. (22)-(23) with b̂ substituted, and (z, b̂) advanced by eq. (38) over ``dtc``."""
    b = _b(m)
    for slot, idx in enumerate(ESTIMATED):
        b[idx] = bhat[slot]
    b1, b2, b3, b4, b5, b6, b7, b8, b9, b10 = b
    xd, vd, ad = _reference(t, r)
    s1 = (y[2] - vd[0]) + g["c1"] * (y[0] - xd[0])
    s2 = y[3] + g["c2"] * y[1]
    s3 = (y[6] - vd[1]) + g["c3"] * (y[4] - xd[1])
    s4 = y[7] + g["c4"] * y[5]
    s11 = g["a11"] * s1 + g["a12"] * s2
    s12 = g["a21"] * s3 + g["a22"] * s4
    f1 = (
        (g["a11"] * b2 - g["a12"] * b4) * y[1]
        + ((g["a12"] - g["a11"]) * b1 + g["a11"] * g["c1"]) * y[2]
        + g["a12"] * g["c2"] * y[3]
        - g["a11"] * (ad[0] + g["c1"] * vd[0])
    )
    f2 = (
        (g["a21"] * b5 - g["a22"] * b8) * y[5]
        + ((g["a22"] - g["a21"]) * b7 + g["a21"] * g["c3"]) * y[6]
        + (g["a21"] * b9 - g["a22"] * b10 + g["a22"] * g["c4"]) * y[7]
        - g["a21"] * (ad[1] + g["c3"] * vd[1])
    )
    p1 = (g["a11"] - g["a12"]) * b3
    p2 = (g["a21"] - g["a22"]) * b6
    sg1, sg2 = np.sign(s11), np.sign(s12)
    v1 = g["k11"] * np.sqrt(np.abs(s11)) * sg1 + g["k12"] * z[0]
    v2 = g["k21"] * np.sqrt(np.abs(s12)) * sg2 + g["k22"] * z[1]
    u = np.stack([-(f1 + v1) / p1, -(f2 + v2) / p2])
    rates = np.stack(
        [
            s11 * y[2] * (g["a12"] - g["a11"]),
            s11 * y[1] * g["a11"],
            -s11 * y[1] * g["a12"],
            s12 * y[5] * g["a21"],
            s12 * y[6] * (g["a22"] - g["a21"]),
            -s12 * y[5] * g["a22"],
            s12 * y[7] * g["a21"],
            -s12 * y[7] * g["a22"],
        ]
    )
    return u, z + dtc * np.stack([sg1, sg2]), bhat + dtc * (g["gamma"] * rates)


def _ok(x):
    ang = np.stack([x[0], x[4]])
    defl = np.stack([x[1], x[5]])
    return (
        np.all(np.isfinite(x), axis=0)
        & np.all(np.abs(ang) < ANGLE_BOUND, axis=0)
        & np.all(np.abs(defl) < DEFLECTION_BOUND, axis=0)
    )


def _loop_one(prob: ArmProblem) -> dict:
    p, m, g, r, dt = prob.p, prob.m, prob.g, prob.r, prob.dt
    x = prob.x0.copy()
    z = np.zeros(2, prob.dtype)
    bhat = np.zeros(len(ESTIMATED), prob.dtype)
    u = np.zeros(2, prob.dtype)
    acc = {k: np.zeros(4, prob.dtype) for k in METRIC_KEYS}
    fail = -1
    for k in range(prob.n_steps):
        t = k * dt
        if k % prob.kc == 0:
            u, z, bhat = _control(t, x, z, bhat, m, g, r, prob.kc * dt)
        e = _error(x, _reference(t, r)[0])
        acc = accumulate(acc, e, t, dt)
        x_new = _rk4(t, x, u, p, dt, prob.angle_addition)
        if not _ok(x_new):
            fail = k
            break
        x = x_new
    return {**acc, "fail_step": fail}


def run_loop(prob: ArmProblem) -> dict:
    """Per-sample Python/NumPy loop: metrics (N, 4) and ``fail_step`` (N,)."""
    return stack_samples([_loop_one(prob.sample(i)) for i in range(prob.n)])


def run_vectorized(prob: ArmProblem) -> dict:
    """NumPy vectorised across the samples."""
    p, m, g, r, dt = prob.p, prob.m, prob.g, prob.r, prob.dt
    n = prob.n
    x = prob.x0.copy()
    z = np.zeros((2, n), prob.dtype)
    bhat = np.zeros((len(ESTIMATED), n), prob.dtype)
    u = np.zeros((2, n), prob.dtype)
    acc = {k: np.zeros((4, n), prob.dtype) for k in METRIC_KEYS}
    fail = np.full(n, -1)
    for k in range(prob.n_steps):
        t = k * dt
        alive = fail < 0
        if k % prob.kc == 0:
            u_new, z_new, b_new = _control(t, x, z, bhat, m, g, r, prob.kc * dt)
            u, z, bhat = (np.where(alive, a, b) for a, b in ((u_new, u), (z_new, z), (b_new, bhat)))
        e = _error(x, _reference(t, r)[0])
        new = accumulate(acc, e, t, dt)
        acc = {k2: np.where(alive, new[k2], acc[k2]) for k2 in acc}
        x_new = _rk4(t, x, u, p, dt, prob.angle_addition)
        ok = _ok(x_new)
        fail = np.where(alive & ~ok, k, fail)
        x = np.where(alive & ok, x_new, x)
    return {**{k: v.T for k, v in acc.items()}, "fail_step": fail}


# -- Numba --------------------------------------------------------------------------------------
def _pack(prob: ArmProblem):
    per = np.concatenate(
        [prob.p[k][None] for k in _PHYS]
        + [prob.p[k] for k in ("dist_amp", "dist_freq", "dist_phase")]
        + [prob.x0],
        axis=0,
    )
    shared = np.concatenate(
        [np.ravel(prob.m[k]) for k in _PHYS]
        + [np.ravel(prob.g[k]) for k in _GAINS + ("gamma",)]
        + [np.ravel(prob.r[k]) for k in ("amp", "omega")]
    )
    return np.ascontiguousarray(per.T, prob.dtype), shared.astype(prob.dtype)


@functools.cache
def _numba_kernel(dtype: str = "float64", angle_addition: bool = False):
    import numba as nb
    from numba import prange

    fm = {"nsz", "arcp", "contract", "afn", "reassoc"}
    F = np.dtype(dtype).type  # every literal typed: a Python float would promote float32 to 64
    njit = functools.partial(nb.njit, fastmath=fm, cache=False, error_model="numpy")
    n_phys = len(_PHYS)
    D0 = n_phys  # dist_amp(2), dist_freq(2), dist_phase(2)
    X0 = D0 + 6
    G0 = n_phys
    GAM = G0 + len(_GAINS)
    R0 = GAM + 8
    est = np.array(ESTIMATED)
    ang_b, defl_b = F(ANGLE_BOUND), F(DEFLECTION_BOUND)

    @njit
    def coeffs(A, o, b):
        J11, J12, B11, Ks1, Ktg1 = A[o], A[o + 1], A[o + 2], A[o + 3], A[o + 4]
        J21, J22, B21, B22, B22h = A[o + 5], A[o + 6], A[o + 7], A[o + 8], A[o + 9]
        Ks2, Ktg2 = A[o + 10], A[o + 11]
        inv12 = F(1.0) / J11 + F(1.0) / J12
        inv22 = F(1.0) / J21 + F(1.0) / J22
        b[0], b[1], b[2], b[3] = B11 / J11, Ks1 / J11, Ktg1 / J11, Ks1 * inv12
        b[4], b[5], b[6], b[7] = Ks2 / J21, Ktg2 / J21, B21 / J21, Ks2 * inv22
        b[8], b[9] = B22h / J21, B22 * inv22

    @njit
    def deriv(t, x, u, b, P, ph, out):
        if angle_addition:  # ph: cos φ0, sin φ0, cos φ1, sin φ1 of this sample
            w0, w1 = P[D0 + 2] * t, P[D0 + 3] * t
            i0 = u[0] + P[D0] * (np.sin(w0) * ph[0] + np.cos(w0) * ph[1])
            i1 = u[1] + P[D0 + 1] * (np.sin(w1) * ph[2] + np.cos(w1) * ph[3])
        else:
            i0 = u[0] + P[D0] * np.sin(P[D0 + 2] * t + P[D0 + 4])
            i1 = u[1] + P[D0 + 1] * np.sin(P[D0 + 3] * t + P[D0 + 5])
        out[0], out[1] = x[2], x[3]
        out[2] = -b[0] * x[2] + b[1] * x[1] + b[2] * i0
        out[3] = b[0] * x[2] - b[3] * x[1] - b[2] * i0
        out[4], out[5] = x[6], x[7]
        out[6] = -b[6] * x[6] + b[4] * x[5] + b[8] * x[7] + b[5] * i1
        out[7] = b[6] * x[6] - b[7] * x[5] - b[9] * x[7] - b[5] * i1

    @njit
    def sample(P, sh, n_steps, dt, kc, res, fail):
        x = P[X0 : X0 + 8].copy()
        xs, xn = np.empty(8, F), np.empty(8, F)
        k1, k2, k3, k4 = np.empty(8, F), np.empty(8, F), np.empty(8, F), np.empty(8, F)
        b = np.empty(10, F)
        bm = np.empty(10, F)
        ph = np.empty(4, F)
        ph[0], ph[1] = np.cos(P[D0 + 4]), np.sin(P[D0 + 4])
        ph[2], ph[3] = np.cos(P[D0 + 5]), np.sin(P[D0 + 5])
        coeffs(P, 0, b)
        coeffs(sh, 0, bm)
        c1, c2, c3, c4 = sh[G0], sh[G0 + 1], sh[G0 + 2], sh[G0 + 3]
        a11, a12, a21, a22 = sh[G0 + 4], sh[G0 + 5], sh[G0 + 6], sh[G0 + 7]
        k11, k12, k21, k22 = sh[G0 + 8], sh[G0 + 9], sh[G0 + 10], sh[G0 + 11]
        amp0, amp1, om0, om1 = sh[R0], sh[R0 + 1], sh[R0 + 2], sh[R0 + 3]
        z0 = z1 = F(0.0)
        bh = np.zeros(8, F)
        u = np.zeros(2, F)
        e = np.empty(4, F)
        dtc = F(kc) * dt
        fail[0] = -1
        for k in range(n_steps):
            t = F(k) * dt
            sn0, cs0 = np.sin(om0 * t), np.cos(om0 * t)
            sn1, cs1 = np.sin(om1 * t), np.cos(om1 * t)
            xd0, vd0, ad0 = amp0 * sn0, amp0 * om0 * cs0, -amp0 * om0 * om0 * sn0
            xd1, vd1, ad1 = amp1 * sn1, amp1 * om1 * cs1, -amp1 * om1 * om1 * sn1
            if k % kc == 0:
                for j in range(8):
                    bm[est[j]] = bh[j]
                s1 = (x[2] - vd0) + c1 * (x[0] - xd0)
                s2 = x[3] + c2 * x[1]
                s3 = (x[6] - vd1) + c3 * (x[4] - xd1)
                s4 = x[7] + c4 * x[5]
                s11 = a11 * s1 + a12 * s2
                s12 = a21 * s3 + a22 * s4
                f1 = (
                    (a11 * bm[1] - a12 * bm[3]) * x[1]
                    + ((a12 - a11) * bm[0] + a11 * c1) * x[2]
                    + a12 * c2 * x[3]
                    - a11 * (ad0 + c1 * vd0)
                )
                f2 = (
                    (a21 * bm[4] - a22 * bm[7]) * x[5]
                    + ((a22 - a21) * bm[6] + a21 * c3) * x[6]
                    + (a21 * bm[8] - a22 * bm[9] + a22 * c4) * x[7]
                    - a21 * (ad1 + c3 * vd1)
                )
                sg1, sg2 = np.sign(s11), np.sign(s12)
                u[0] = -(f1 + k11 * np.sqrt(abs(s11)) * sg1 + k12 * z0) / ((a11 - a12) * bm[2])
                u[1] = -(f2 + k21 * np.sqrt(abs(s12)) * sg2 + k22 * z1) / ((a21 - a22) * bm[5])
                z0 += dtc * sg1
                z1 += dtc * sg2
                bh[0] += dtc * sh[GAM] * (s11 * x[2] * (a12 - a11))
                bh[1] += dtc * sh[GAM + 1] * (s11 * x[1] * a11)
                bh[2] += dtc * sh[GAM + 2] * (-s11 * x[1] * a12)
                bh[3] += dtc * sh[GAM + 3] * (s12 * x[5] * a21)
                bh[4] += dtc * sh[GAM + 4] * (s12 * x[6] * (a22 - a21))
                bh[5] += dtc * sh[GAM + 5] * (-s12 * x[5] * a22)
                bh[6] += dtc * sh[GAM + 6] * (s12 * x[7] * a21)
                bh[7] += dtc * sh[GAM + 7] * (-s12 * x[7] * a22)
            e[0], e[1], e[2], e[3] = x[0] - xd0, x[1], x[4] - xd1, x[5]
            for i in range(4):
                ae = abs(e[i])
                res[0, i] += ae * dt
                res[1, i] += e[i] * e[i] * dt
                res[2, i] += t * (ae * dt)
                res[3, i] += t * (e[i] * e[i] * dt)
                res[4, i] = max(res[4, i], ae)
            h = F(0.5) * dt
            deriv(t, x, u, b, P, ph, k1)
            for i in range(8):
                xs[i] = x[i] + h * k1[i]
            deriv(t + h, xs, u, b, P, ph, k2)
            for i in range(8):
                xs[i] = x[i] + h * k2[i]
            deriv(t + h, xs, u, b, P, ph, k3)
            for i in range(8):
                xs[i] = x[i] + dt * k3[i]
            deriv(t + dt, xs, u, b, P, ph, k4)
            ok = True
            for i in range(8):
                xn[i] = x[i] + (dt / F(6.0)) * (k1[i] + F(2.0) * (k2[i] + k3[i]) + k4[i])
                if not np.isfinite(xn[i]):
                    ok = False
            if abs(xn[0]) >= ang_b or abs(xn[4]) >= ang_b:
                ok = False
            if abs(xn[1]) >= defl_b or abs(xn[5]) >= defl_b:
                ok = False
            if not ok:
                fail[0] = k
                return
            for i in range(8):
                x[i] = xn[i]

    @nb.njit(parallel=True, fastmath=fm, cache=False)
    def run(per, sh, n_steps, dt, kc, res, fail):
        for i in prange(per.shape[0]):
            sample(per[i], sh, n_steps, dt, kc, res[i], fail[i : i + 1])

    return run


def run_numba(prob: ArmProblem) -> dict:
    """Numba ``prange`` over samples in ``prob``'s precision, float64 or float32 (raises
    ImportError without numba)."""
    run = _numba_kernel(prob.dtype.name, prob.angle_addition)
    per, shared = _pack(prob)
    res = np.zeros((prob.n, 5, 4), prob.dtype)
    fail = np.zeros(prob.n, dtype=np.int64)
    run(per, shared, prob.n_steps, prob.dtype.type(prob.dt), prob.kc, res, fail)
    return {**{k: res[:, i] for i, k in enumerate(METRIC_KEYS)}, "fail_step": fail}
