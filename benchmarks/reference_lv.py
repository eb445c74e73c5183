"""The launch-vehicle closed loop written three ways outside jaxsmc, to benchmark and check it.

Same equations as ``lv-multi-fault`` with the ``adaptive-sta`` controller in jaxsmc:

- plant: eqs. (2)-(4) of paper A (``jaxsmc.systems.launch_vehicle.plant.dynamics``) with J(t),
  the κJ̇ω term, the paper's sinusoidal disturbance and, when the sample switches them on,
  sloshing and aerodynamics (``launch_vehicle.disturbance.torque``); RK4 with the input held
  over the step;
- engines: minimum-norm allocation δ_eng = A⁺ δ, per-engine faults ρ δ_eng + θ(t) (bias, loss,
  lock-in-place, float; eq. (7)), δ_f = A δ_eng,f
  (``launch_vehicle.engines.engine_step``, ideal actuators);
- controller: eq. (16) with the super-twisting term (15), the fuzzy basis (10) and the adaptive laws
  (18)-(20) advanced by explicit Euler (``jaxsmc.controllers.adaptive_sta``);
- rollout: the controller and actuators every ``kc`` steps (ZOH), the rectangle-rule metrics IAE,
  ISE, ITAE, ITSE and the peak |e| on e = Ω − x1d, and a sample frozen at its last good state when
  it leaves the valid set (|ψ| < ψ_max, |ω| < ω_max, finite), as ``jaxsmc.sim.rollout`` does.

Implementations (float64):

- ``run_loop``: a Python loop over samples and steps calling small-array NumPy functions — what a
  paper reproduction usually is;
- ``run_vectorized``: the same NumPy functions on (·, N) arrays, every quantity vectorised across
  the samples (batch axis last, so each component is a contiguous row);
- ``run_numba``: a scalar Numba kernel, ``prange`` over samples, each sample run for the whole
  horizon in registers (fastmath without the no-NaN/no-Inf assumptions the divergence check needs).

The NumPy functions take arrays whose *first* axes are the model's (3 axes, 8 engines, m rules) and
whose trailing axis, if any, is the sample: one code path serves the loop and the vectorised form.
``problem(batch)`` turns a batch of jaxsmc scenarios (leaves with a leading sample axis) into the
host arrays these functions read.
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
from jaxsmc.systems.launch_vehicle import engines as eng

__all__ = ["LVProblem", "problem", "run_loop", "run_vectorized", "run_numba", "METRIC_KEYS"]


_A = eng.ALLOCATION  # (3, 8)
_A_PINV = eng.ALLOCATION_PINV  # (8, 3)


@dataclasses.dataclass
class LVProblem(BatchProblem):
    """Host float64 arrays of one batch (``BatchProblem``: sample axis last, ``p`` per sample,
    ``m``, ``g``, ``r`` shared with a trailing axis of 1); ``slosh``/``aero`` the disturbance
    switches. The gains' ``centres`` (m, q) carry no trailing axis."""

    slosh: bool = False
    aero: bool = False

    def sample(self, i: int) -> LVProblem:
        """Sample ``i`` alone, its arrays without the trailing sample axis."""
        one = super().sample(i)
        return dataclasses.replace(
            one, g={k: v if k == "centres" else v[..., 0] for k, v in self.g.items()}
        )


def problem(batch, kc: int | None = None) -> LVProblem:
    """Host arrays of a batched launch-vehicle Scenario (leaves with a leading sample axis).

    The controller's model, gains and reference must be the same for every sample (the
    dispersion never touches them); the first sample's are used.
    """
    if batch.params.limit_engines:
        raise ValueError("the references model ideal engines (limit_engines=False)")
    m, g, r = (shared(first(t)) for t in (batch.model, batch.gains, batch.ref_params))
    g["centres"] = g["centres"][..., 0]
    g["widths2"] = g.pop("widths") ** 2
    g["csq"] = np.sum(g["centres"] ** 2, axis=1)[:, None]
    p = batched(batch.params)
    p["faults.kind"] = np.rint(p["faults.kind"]).astype(np.int64)
    d = batch.params.disturbance
    return LVProblem(
        p=p,
        m=m,
        g=g,
        r=r,
        x0=np.moveaxis(np.asarray(batch.x0, np.float64), 0, -1),
        slosh=bool(d.slosh),
        aero=bool(d.aero),
        dt=float(batch.dt),
        n_steps=batch.n_steps,
        kc=batch.steps_per_control if kc is None else kc,
    )


# -- NumPy functions on arrays with an optional trailing sample axis (the plant, eqs. (2)-(4)) --
def _trig(x):
    return np.sin(x[0]), np.cos(x[0]), np.sin(x[1]), np.cos(x[1])


def _z(trig, v):
    """Z(Ω) v, eq. (3)."""
    sphi, cphi, spsi, cpsi = trig
    sec = 1.0 / cpsi
    a = sphi * v[1] + cphi * v[2]
    return np.stack([v[0] + spsi * sec * a, cphi * v[1] - sphi * v[2], sec * a])


def _zt(trig, v):
    sphi, cphi, spsi, cpsi = trig
    sec = 1.0 / cpsi
    k = spsi * sec * v[0] + sec * v[2]
    return np.stack([v[0], sphi * k + cphi * v[1], cphi * k - sphi * v[1]])


def _zinv(trig, v):
    sphi, cphi, spsi, cpsi = trig
    return np.stack(
        [v[0] - spsi * v[2], cphi * v[1] + sphi * cpsi * v[2], -sphi * v[1] + cphi * cpsi * v[2]]
    )


def _zdot_omega(trig, w):
    sphi, cphi, spsi, cpsi = trig
    sec = 1.0 / cpsi
    tpsi = spsi * sec
    a = sphi * w[1] + cphi * w[2]
    b = cphi * w[1] - sphi * w[2]
    phi_dot = w[0] + tpsi * a
    return np.stack(
        [b * sec * sec * a + tpsi * phi_dot * b, -phi_dot * a, sec * (phi_dot * b + b * tpsi * a)]
    )


def _gyro(w, j):
    h0, h1, h2 = j[0] * w[0], j[1] * w[1], j[2] * w[2]
    return -np.stack([w[1] * h2 - w[2] * h1, w[2] * h0 - w[0] * h2, w[0] * h1 - w[1] * h0]) / j


def _inertia(t, p):
    frac = 1.0 - p["inertia_rate"] * t
    above = frac > p["inertia_floor"]
    return (
        p["inertia"] * np.where(above, frac, p["inertia_floor"]),
        np.where(above, -p["inertia_rate"] * p["inertia"], 0.0),
    )


def _effectiveness(p):
    arm = 3.0 * (p["x_r"] - p["x_z"])
    return -p["thrust"] * np.stack([4.0 * p["R"] + 2.0 * p["r"], arm, arm])


def _disturbance(t, p, slosh, aero):
    out = p["amp"] * np.sin(p["freq"] * t + p["phase"])
    if slosh:
        w = p["slosh_freq"]
        out = out + np.exp(-p["slosh_damping"] * w * t) * (
            p["slosh_sin"] * np.sin(w * t) + p["slosh_cos"] * np.cos(w * t)
        )
    if aero:
        tau = (t - p["t_max_q"]) / p["q_width"]
        q = p["q_max"] * np.square(np.maximum(1.0 - tau * tau, 0.0))
        w = p["gust_freq"]
        coeff = p["cm"] + p["gust_sin"] * np.sin(w * t) + p["gust_cos"] * np.cos(w * t)
        out = out + (q * p["ref_area"] * p["ref_length"]) * coeff
    return out


def _dynamics(t, x, u, p, slosh, aero):
    w = x[3:]
    j, j_dot = _inertia(t, p)
    moment = _effectiveness(p) * u + _disturbance(t, p, slosh, aero) - p["jdot_gain"] * j_dot * w
    return np.concatenate([_z(_trig(x), w), _gyro(w, j) + moment / j])


def _rk4(t, x, u, p, dt, slosh, aero):
    h = 0.5 * dt
    k1 = _dynamics(t, x, u, p, slosh, aero)
    k2 = _dynamics(t + h, x + h * k1, u, p, slosh, aero)
    k3 = _dynamics(t + h, x + h * k2, u, p, slosh, aero)
    k4 = _dynamics(t + dt, x + dt * k3, u, p, slosh, aero)
    return x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def _reference(t, r):
    w = r["wn"]
    decay = np.exp(-w * t)
    step = r["command"] - r["start"]
    return (
        r["start"] + step * (1.0 - (1.0 + w * t) * decay),
        step * (w * w * t * decay),
        step * (w * w * (1.0 - w * t) * decay),
    )


# -- the controller, eqs. (10), (14)-(20) ----------------------------------------------------------
def _terms(t, y, m, ref):
    trig = _trig(y)
    w = y[3:]
    j, _ = _inertia(t, m)
    f1 = _zdot_omega(trig, w) + _z(trig, _gyro(w, j))
    return trig, _z(trig, w), f1, _effectiveness(m) / j


def _basis(lam, g):
    """S(Λ) of eq. (10) as a softmax over the rules (axis 0)."""
    d2 = (
        np.sum(lam * lam, axis=0)
        - 2.0 * (g["centres"] @ lam)
        + g["csq"].reshape(g["csq"].shape[:1] + (1,) * (lam.ndim - 1))
    )
    z = -d2 / g["widths2"]
    e = np.exp(z - np.max(z, axis=0))
    return e / np.sum(e, axis=0)


def _control(t, y, cs, m, g, r):
    """δ of eq. (16) and the controller state advanced over one control period."""
    nu, p_hat, theta_hat, d_hat, x2_dot = cs
    x1d, dx1d, ddx1d = (np.broadcast_to(a, y[:3].shape) for a in _reference(t, r))
    trig, x2, f1, beta = _terms(t, y, m, (x1d, dx1d, ddx1d))
    e2 = x2 - dx1d
    s = g["c"] * (y[:3] - x1d) + e2
    lam = np.concatenate([y[:3], x2, x2_dot, x1d, dx1d, ddx1d]) / g["scale"]
    basis = _basis(lam, g)
    ss = np.sum(basis * basis, axis=0)
    sgn = np.sign(s)
    v = (
        -g["lam"] * np.sqrt(np.abs(s)) * sgn
        + nu
        - g["c"] * e2
        - f1
        + ddx1d
        - 0.5 * (s * p_hat * ss)
        - 0.5 * s
        - d_hat
    )
    delta = _zinv(trig, v) / beta - theta_hat
    return delta, (
        nu - g["alpha"] * sgn * g["dtc"],
        p_hat + g["gamma_p"] * (s * s * ss) * g["dtc"],
        theta_hat + g["gamma_theta"] * (beta * _zt(trig, s)) * g["dtc"],
        d_hat + g["gamma_d"] * s * g["dtc"],
        f1 + _z(trig, beta * delta),
    )


def _actuate(t, delta, prev, p):
    """Allocation, per-engine faults (eq. (7)), equivalent deflection δ_f."""
    kind = np.where(t >= p["faults.onset"], p["faults.kind"], eng.NONE)
    eff = p["faults.efficiency"]
    rho = np.where(kind == eng.LOSS, eff, (kind != eng.FLOAT).astype(eff.dtype))
    theta = np.where(
        kind == eng.BIAS,
        p["faults.bias"] + p["faults.amp"] * np.sin(p["faults.freq"] * t + p["faults.phase"]),
        0.0,
    )
    applied = np.where(kind == eng.STUCK, prev, rho * (_A_PINV.astype(delta.dtype) @ delta) + theta)
    return _A.astype(delta.dtype) @ applied, applied


def _init(prob: LVProblem, x0):
    ref0 = _reference(0.0, prob.r)
    f1 = _terms(0.0, x0, prob.m, ref0)[2]
    zero = np.zeros_like(f1)
    return (zero, zero, zero, zero, f1)


def _ok(x, p):
    return (
        np.all(np.isfinite(x), axis=0)
        & (np.abs(x[1]) < p["psi_limit"])
        & np.all(np.abs(x[3:]) < p["rate_bound"], axis=0)
    )


def _with_dtc(prob):
    return {**prob.g, "dtc": prob.kc * prob.dt}


def _loop_one(prob: LVProblem) -> dict:
    """One sample, step by step, on (3,)/(6,)/(8,) NumPy arrays."""
    p, m, g, r, dt = prob.p, prob.m, _with_dtc(prob), prob.r, prob.dt
    x = prob.x0.copy()
    cs = _init(prob, x)
    u = np.zeros(3, prob.dtype)
    eng_prev = np.zeros(eng.N_ENGINES, prob.dtype)
    acc = {k: np.zeros(3, prob.dtype) for k in METRIC_KEYS}
    fail = -1
    for k in range(prob.n_steps):
        t = k * dt
        if k % prob.kc == 0:
            delta, cs = _control(t, x, cs, m, g, r)
            u, eng_prev = _actuate(t, delta, eng_prev, p)
        e = x[:3] - _reference(t, r)[0]
        acc = accumulate(acc, e, t, dt)
        x_new = _rk4(t, x, u, p, dt, prob.slosh, prob.aero)
        if not _ok(x_new, p):
            fail = k
            break
        x = x_new
    return {**acc, "fail_step": fail}


def run_loop(prob: LVProblem) -> dict:
    """Per-sample Python/NumPy loop: metrics (N, 3) and ``fail_step`` (N,)."""
    return stack_samples([_loop_one(prob.sample(i)) for i in range(prob.n)])


def run_vectorized(prob: LVProblem) -> dict:
    """NumPy vectorised across the samples (each quantity an (N,) row)."""
    p, m, g, r, dt = prob.p, prob.m, _with_dtc(prob), prob.r, prob.dt
    n = prob.n
    x = prob.x0.copy()
    cs = _init(prob, x)
    u = np.zeros((3, n), prob.dtype)
    eng_prev = np.zeros((eng.N_ENGINES, n), prob.dtype)
    acc = {k: np.zeros((3, n), prob.dtype) for k in METRIC_KEYS}
    fail = np.full(n, -1)
    for k in range(prob.n_steps):
        t = k * dt
        alive = fail < 0
        if k % prob.kc == 0:
            delta, cs_new = _control(t, x, cs, m, g, r)
            u_new, eng_new = _actuate(t, delta, eng_prev, p)
            cs = tuple(np.where(alive, a, b) for a, b in zip(cs_new, cs, strict=True))
            u, eng_prev = np.where(alive, u_new, u), np.where(alive, eng_new, eng_prev)
        e = x[:3] - _reference(t, r)[0]
        new = accumulate(acc, e, t, dt)
        acc = {k2: np.where(alive, new[k2], acc[k2]) for k2 in acc}
        x_new = _rk4(t, x, u, p, dt, prob.slosh, prob.aero)
        ok = _ok(x_new, p)
        fail = np.where(alive & ~ok, k, fail)
        x = np.where(alive & ok, x_new, x)
    return {**{k: v.T for k, v in acc.items()}, "fail_step": fail}


# -- Numba --------------------------------------------------------------------------------------
# Column layout of the per-sample parameter matrix the kernel reads.
_SCALARS = (
    "r",
    "R",
    "thrust",
    "x_r",
    "x_z",
    "inertia_floor",
    "jdot_gain",
    "slosh_freq",
    "slosh_damping",
    "q_max",
    "t_max_q",
    "q_width",
    "ref_area",
    "ref_length",
    "gust_freq",
    "psi_limit",
    "rate_bound",
)
_VEC3 = (
    "inertia",
    "inertia_rate",
    "amp",
    "freq",
    "phase",
    "slosh_sin",
    "slosh_cos",
    "cm",
    "gust_sin",
    "gust_cos",
)
_VEC8 = (
    "faults.kind",
    "faults.onset",
    "faults.bias",
    "faults.amp",
    "faults.freq",
    "faults.phase",
    "faults.efficiency",
)
_MODEL = ("r", "R", "thrust", "x_r", "x_z", "inertia_floor")
_MODEL3 = ("inertia", "inertia_rate")
_GAIN3 = ("c", "lam", "alpha", "gamma_p", "gamma_theta", "gamma_d")


def _pack(prob: LVProblem):
    """(P (N, 17 + 30 + 56 + 6) per-sample, shared (6 + 6 + 18 + 7), centres, widths², csq)."""
    cols = [prob.p[k][None] for k in _SCALARS] + [prob.p[k] for k in _VEC3]
    cols += [prob.p[k].astype(prob.dtype) for k in _VEC8] + [prob.x0]
    per = np.ascontiguousarray(np.concatenate(cols, axis=0).T)
    shared = np.concatenate(
        [np.ravel(prob.m[k]) for k in _MODEL + _MODEL3]
        + [np.ravel(prob.g[k]) for k in _GAIN3]
        + [np.ravel(prob.r[k]) for k in ("start", "command", "wn")]
    )
    return (
        per,
        shared,
        np.ascontiguousarray(prob.g["centres"]),
        np.ravel(prob.g["widths2"]).copy(),
        np.ravel(prob.g["csq"]).copy(),
        np.ravel(prob.g["scale"]).copy(),
    )


@functools.cache
def _numba_kernel(dtype: str = "float64"):
    import numba as nb
    from numba import prange

    fm = {"nsz", "arcp", "contract", "afn", "reassoc"}  # no nnan/ninf: isfinite must work
    # Every float literal and temporary is typed F: in Numba a Python float (or an int times a
    # float32) promotes to float64, which would silently turn a float32 kernel into float64.
    F = np.dtype(dtype).type
    njit = functools.partial(nb.njit, fastmath=fm, cache=False, error_model="numpy")
    S = {k: i for i, k in enumerate(_SCALARS)}
    V0 = len(_SCALARS)
    V = {k: V0 + 3 * i for i, k in enumerate(_VEC3)}
    E0 = V0 + 3 * len(_VEC3)
    E = {k: E0 + 8 * i for i, k in enumerate(_VEC8)}
    X0 = E0 + 8 * len(_VEC8)
    M = {k: i for i, k in enumerate(_MODEL)}
    M3 = {k: len(_MODEL) + 3 * i for i, k in enumerate(_MODEL3)}
    G0 = len(_MODEL) + 3 * len(_MODEL3)
    G = {k: G0 + 3 * i for i, k in enumerate(_GAIN3)}
    R0 = G0 + 3 * len(_GAIN3)
    BIAS, LOSS, STUCK, FLOAT = eng.BIAS, eng.LOSS, eng.STUCK, eng.FLOAT
    apinv, amat = _A_PINV.astype(F), _A.astype(F)
    # Python ints baked into the kernels as constants
    s_r, s_R, s_P, s_xr, s_xz, s_fl, s_jd = (S[k] for k in _SCALARS[:7])
    s_sf, s_sd, s_qm, s_tq, s_qw, s_ra, s_rl, s_gf, s_psi, s_rb = (S[k] for k in _SCALARS[7:])
    v_J, v_Jr, v_a, v_f, v_ph, v_ss, v_sc, v_cm, v_gs, v_gc = (V[k] for k in _VEC3)
    e_k, e_on, e_b, e_am, e_fr, e_ph, e_ef = (E[k] for k in _VEC8)
    m_r, m_R, m_P, m_xr, m_xz, m_fl = (M[k] for k in _MODEL)
    m_J, m_Jr = M3["inertia"], M3["inertia_rate"]
    g_c, g_lam, g_al, g_gp, g_gt, g_gd = (G[k] for k in _GAIN3)

    @njit
    def inertia_axis(A, o_j, o_rate, o_floor, i, t):
        """J_i(t) and J̇_i(t), as ``launch_vehicle.inertia``."""
        frac = F(1.0) - A[o_rate + i] * t
        if frac > A[o_floor]:
            return A[o_j + i] * frac, -A[o_rate + i] * A[o_j + i]
        return A[o_j + i] * A[o_floor], F(0.0)

    @njit
    def deriv(t, x, u, P, slosh, aero, out):
        sphi, cphi = np.sin(x[0]), np.cos(x[0])
        spsi, cpsi = np.sin(x[1]), np.cos(x[1])
        sec = F(1.0) / cpsi
        w0, w1, w2 = x[3], x[4], x[5]
        a = sphi * w1 + cphi * w2
        out[0] = w0 + spsi * sec * a
        out[1] = cphi * w1 - sphi * w2
        out[2] = sec * a
        arm = F(3.0) * (P[s_xr] - P[s_xz])
        bb = (-P[s_P] * (F(4.0) * P[s_R] + F(2.0) * P[s_r]), -P[s_P] * arm, -P[s_P] * arm)
        if slosh:
            sw = P[s_sf]
            decay = np.exp(-P[s_sd] * sw * t)
            ssn, scs = np.sin(sw * t), np.cos(sw * t)
        if aero:
            tau = (t - P[s_tq]) / P[s_qw]
            qq = max(F(1.0) - tau * tau, F(0.0))
            qsd = P[s_qm] * qq * qq * P[s_ra] * P[s_rl]
            gw = P[s_gf]
            gsn, gcs = np.sin(gw * t), np.cos(gw * t)
        j0, jd0 = inertia_axis(P, v_J, v_Jr, s_fl, 0, t)
        j1, jd1 = inertia_axis(P, v_J, v_Jr, s_fl, 1, t)
        j2, jd2 = inertia_axis(P, v_J, v_Jr, s_fl, 2, t)
        j = (j0, j1, j2)
        jd = (jd0, jd1, jd2)
        w = (w0, w1, w2)
        h0, h1, h2 = j0 * w0, j1 * w1, j2 * w2
        gyro = (-(w1 * h2 - w2 * h1), -(w2 * h0 - w0 * h2), -(w0 * h1 - w1 * h0))
        for i in range(3):
            d = P[v_a + i] * np.sin(P[v_f + i] * t + P[v_ph + i])
            if slosh:
                d += decay * (P[v_ss + i] * ssn + P[v_sc + i] * scs)
            if aero:
                d += qsd * (P[v_cm + i] + P[v_gs + i] * gsn + P[v_gc + i] * gcs)
            mom = bb[i] * u[i] + d - P[s_jd] * jd[i] * w[i]
            out[3 + i] = gyro[i] / j[i] + mom / j[i]

    @njit
    def sample(P, sh, centres, widths2, csq, scale, n_steps, dt, kc, slosh, aero, res, fail):
        x = P[X0 : X0 + 6].copy()
        xn = np.empty(6, F)
        xs = np.empty(6, F)
        k1, k2, k3, k4 = np.empty(6, F), np.empty(6, F), np.empty(6, F), np.empty(6, F)
        u = np.zeros(3, F)
        prev = np.zeros(8, F)
        nu, ph, th = np.zeros(3, F), np.zeros(3, F), np.zeros(3, F)
        dh, x2d = np.zeros(3, F), np.zeros(3, F)
        nr, nq = centres.shape
        lam = np.empty(nq, F)
        zz = np.empty(nr, F)
        v = np.empty(3, F)
        s = np.empty(3, F)
        delta = np.empty(3, F)
        jm = np.empty(3, F)
        beta = np.empty(3, F)
        x1d, dx1d, ddx1d = np.empty(3, F), np.empty(3, F), np.empty(3, F)
        arm_m = F(3.0) * (sh[m_xr] - sh[m_xz])
        bm = (-sh[m_P] * (F(4.0) * sh[m_R] + F(2.0) * sh[m_r]), -sh[m_P] * arm_m, -sh[m_P] * arm_m)
        wn = sh[R0 + 6]
        dtc = F(kc) * dt
        fail[0] = -1
        for k in range(n_steps):
            t = F(k) * dt
            decay = np.exp(-wn * t)
            for i in range(3):
                st = sh[R0 + 3 + i] - sh[R0 + i]
                x1d[i] = sh[R0 + i] + st * (F(1.0) - (F(1.0) + wn * t) * decay)
                dx1d[i] = st * (wn * wn * t * decay)
                ddx1d[i] = st * (wn * wn * (F(1.0) - wn * t) * decay)
            if k % kc == 0:
                sphi, cphi = np.sin(x[0]), np.cos(x[0])
                spsi, cpsi = np.sin(x[1]), np.cos(x[1])
                sec = F(1.0) / cpsi
                tpsi = spsi * sec
                w0, w1, w2 = x[3], x[4], x[5]
                for i in range(3):
                    jm[i] = inertia_axis(sh, m_J, m_Jr, m_fl, i, t)[0]
                    beta[i] = bm[i] / jm[i]
                a = sphi * w1 + cphi * w2
                b = cphi * w1 - sphi * w2
                x2 = (w0 + tpsi * a, b, sec * a)
                phid = w0 + tpsi * a
                zd = (
                    b * sec * sec * a + tpsi * phid * b,
                    -phid * a,
                    sec * (phid * b + b * tpsi * a),
                )
                h0, h1, h2 = jm[0] * w0, jm[1] * w1, jm[2] * w2
                g0 = -(w1 * h2 - w2 * h1) / jm[0]
                g1 = -(w2 * h0 - w0 * h2) / jm[1]
                g2 = -(w0 * h1 - w1 * h0) / jm[2]
                ga = sphi * g1 + cphi * g2
                f1 = (zd[0] + g0 + tpsi * ga, zd[1] + cphi * g1 - sphi * g2, zd[2] + sec * ga)
                for i in range(3):
                    s[i] = sh[g_c + i] * (x[i] - x1d[i]) + (x2[i] - dx1d[i])
                    lam[i] = x[i] / scale[i]
                    lam[3 + i] = x2[i] / scale[3 + i]
                    lam[6 + i] = x2d[i] / scale[6 + i]
                    lam[9 + i] = x1d[i] / scale[9 + i]
                    lam[12 + i] = dx1d[i] / scale[12 + i]
                    lam[15 + i] = ddx1d[i] / scale[15 + i]
                l2 = F(0.0)
                for q in range(nq):
                    l2 += lam[q] * lam[q]
                zmax = F(-np.inf)
                for jr in range(nr):
                    cl = F(0.0)
                    for q in range(nq):
                        cl += centres[jr, q] * lam[q]
                    zz[jr] = -(l2 - F(2.0) * cl + csq[jr]) / widths2[jr]
                    zmax = max(zmax, zz[jr])
                tot = F(0.0)
                for jr in range(nr):
                    zz[jr] = np.exp(zz[jr] - zmax)
                    tot += zz[jr]
                ss = F(0.0)
                for jr in range(nr):
                    bj = zz[jr] / tot
                    ss += bj * bj
                for i in range(3):
                    si = s[i]
                    sg = np.sign(si)
                    e2 = x2[i] - dx1d[i]
                    v[i] = (
                        -sh[g_lam + i] * np.sqrt(abs(si)) * sg
                        + nu[i]
                        - sh[g_c + i] * e2
                        - f1[i]
                        + ddx1d[i]
                        - F(0.5) * (si * ph[i] * ss)
                        - F(0.5) * si
                        - dh[i]
                    )
                zi = (
                    v[0] - spsi * v[2],
                    cphi * v[1] + sphi * cpsi * v[2],
                    -sphi * v[1] + cphi * cpsi * v[2],
                )
                for i in range(3):
                    delta[i] = zi[i] / beta[i] - th[i]
                kz = tpsi * s[0] + sec * s[2]
                zts = (s[0], sphi * kz + cphi * s[1], cphi * kz - sphi * s[1])
                bd = (beta[0] * delta[0], beta[1] * delta[1], beta[2] * delta[2])
                ab = sphi * bd[1] + cphi * bd[2]
                zbd = (bd[0] + tpsi * ab, cphi * bd[1] - sphi * bd[2], sec * ab)
                for i in range(3):
                    si = s[i]
                    nu[i] -= sh[g_al + i] * np.sign(si) * dtc
                    ph[i] += sh[g_gp + i] * (si * si * ss) * dtc
                    th[i] += sh[g_gt + i] * (beta[i] * zts[i]) * dtc
                    dh[i] += sh[g_gd + i] * si * dtc
                    x2d[i] = f1[i] + zbd[i]
                for i in range(3):
                    u[i] = F(0.0)
                for ei in range(8):
                    de = apinv[ei, 0] * delta[0] + apinv[ei, 1] * delta[1] + apinv[ei, 2] * delta[2]
                    kind = int(P[e_k + ei]) if t >= P[e_on + ei] else 0
                    if kind == STUCK:
                        de = prev[ei]
                    elif kind == BIAS:
                        de = (
                            de
                            + P[e_b + ei]
                            + P[e_am + ei] * np.sin(P[e_fr + ei] * t + P[e_ph + ei])
                        )
                    elif kind == LOSS:
                        de = P[e_ef + ei] * de
                    elif kind == FLOAT:
                        de = F(0.0)
                    prev[ei] = de
                    for i in range(3):
                        u[i] += amat[i, ei] * de
            for i in range(3):
                ae = abs(x[i] - x1d[i])
                e = x[i] - x1d[i]
                res[0, i] += ae * dt
                res[1, i] += e * e * dt
                res[2, i] += t * (ae * dt)
                res[3, i] += t * (e * e * dt)
                res[4, i] = max(res[4, i], ae)
            h = F(0.5) * dt
            deriv(t, x, u, P, slosh, aero, k1)
            for i in range(6):
                xs[i] = x[i] + h * k1[i]
            deriv(t + h, xs, u, P, slosh, aero, k2)
            for i in range(6):
                xs[i] = x[i] + h * k2[i]
            deriv(t + h, xs, u, P, slosh, aero, k3)
            for i in range(6):
                xs[i] = x[i] + dt * k3[i]
            deriv(t + dt, xs, u, P, slosh, aero, k4)
            ok = True
            for i in range(6):
                xn[i] = x[i] + (dt / F(6.0)) * (k1[i] + F(2.0) * (k2[i] + k3[i]) + k4[i])
                if not np.isfinite(xn[i]):
                    ok = False
            if abs(xn[1]) >= P[s_psi]:
                ok = False
            for i in range(3, 6):
                if abs(xn[i]) >= P[s_rb]:
                    ok = False
            if not ok:
                fail[0] = k
                return
            for i in range(6):
                x[i] = xn[i]

    @nb.njit(parallel=True, fastmath=fm, cache=False)
    def run(per, sh, centres, widths2, csq, scale, n_steps, dt, kc, slosh, aero, res, fail):
        for i in prange(per.shape[0]):
            sample(
                per[i],
                sh,
                centres,
                widths2,
                csq,
                scale,
                n_steps,
                dt,
                kc,
                slosh,
                aero,
                res[i],
                fail[i : i + 1],
            )

    return run


def run_numba(prob: LVProblem) -> dict:
    """Numba ``prange`` over samples in ``prob``'s precision, float64 or float32 (raises
    ImportError without numba; compiles on first use)."""
    run = _numba_kernel(prob.dtype.name)
    f = prob.dtype.type
    per, shared, centres, widths2, csq, scale = _pack(prob)
    res = np.zeros((prob.n, 5, 3), prob.dtype)
    fail = np.zeros(prob.n, dtype=np.int64)
    run(
        per,
        shared,
        centres,
        widths2,
        csq,
        scale,
        prob.n_steps,
        f(prob.dt),
        prob.kc,
        prob.slosh,
        prob.aero,
        res,
        fail,
    )
    return {**{k: res[:, i] for i, k in enumerate(METRIC_KEYS)}, "fail_step": fail}
