"""The hypersonic-vehicle closed loop written three ways outside jaxsmc (paper B, FANNC).

Same equations as ``hsv-case3`` with the ``fannc`` controller in jaxsmc, written here from the
paper's equations (as ``jaxsmc.systems.hypersonic.plant`` and
``jaxsmc.systems.hypersonic.controllers`` state them), not by calling them:

- plant, eq. (7) with the relative structural uncertainty (Tables 2-3):
  η̇ = A11(η)(I + diag k_A11) ω + (I + diag k_A12) A12(η) (CF0 + CF1 η) + g(η) + d1(t),
  ω̇ = f(ω) + Δf + B̄ (CM0 + CM1 η + CM2 ω) + B̄ CM3 (I + diag k_B) δ + d2(t), q = ρ(h) V²/2 with
  ρ the US Standard Atmosphere 1976 (0-47 km), d1, d2 = amp · sin(freq t + phase);
- FANNC, eqs. (13)-(43): the super-twisting predictor (sign switching: e/‖e‖^½, e/‖e‖, 0 at
  e = 0), η_p = Tp ς + η_d, the inner loop's ω_c = A11⁻¹[...] with the 9-node RBF network Φ(η),
  ω_v = (I − Ŵ_A) ω_c, the second-order command filter (symplectic Euler) whose ω̇_f stands for
  ω̇_v, the outer loop's δ_c = B⁻¹[...] with the 9-node network Φ(η, ω), δ = (I − Ŵ_B) δ_c,
  and the σ-modified adaptive laws advanced by explicit Euler over the control period, δ
  computed from the state before the update; every known term from the nominal ``model``;
- RK4 with δ held over the step, control every ``kc`` steps (1 ms, 1 ms in the scenario), the
  rectangle-rule metrics IAE, ISE, ITAE, ITSE and the peak |e| on e = η − η_d, and a sample
  frozen when it leaves the valid set (|α|, |β| < 1 rad, |γv| < π, |ω| < 10 rad/s, finite).

Constants of a sample (its q, B̄, the model's B⁻¹, ...) are computed once per run, as a hand
written loop would. ``run_loop`` (per-sample Python/NumPy loop), ``run_vectorized`` (NumPy across
the samples, sample axis last) and ``run_numba`` (scalar kernel, ``prange`` over samples), as in
``reference_lv``. Only the scenario's structure is read from jaxsmc (the values of the batch).
"""

from __future__ import annotations

import dataclasses
import functools
import math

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

__all__ = ["HSVProblem", "problem", "run_loop", "run_vectorized", "run_numba", "METRIC_KEYS"]

ANGLE_BOUND = 1.0  # |α|, |β| (rad)
RATE_BOUND = 10.0  # |ω| (rad/s)

# -- US Standard Atmosphere 1976, 0-47 km ------------------------------------------------------
_G0 = 9.80665
_M_AIR = 0.0289644
_R_STAR = 8.31432
_R_EARTH = 6356766.0
_LAYERS = (  # base geopotential altitude (m), base temperature (K), lapse rate (K/m)
    (0.0, 288.15, -0.0065),
    (11000.0, 216.65, 0.0),
    (20000.0, 216.65, 0.001),
    (32000.0, 228.65, 0.0028),
)


def _layer_pressures():
    """Base pressure of each layer from 101 325 Pa at sea level (hydrostatics, ideal gas)."""
    k = _G0 * _M_AIR / _R_STAR
    out = [101325.0]
    for (h0, t0, lapse), (h1, _, _) in zip(_LAYERS[:-1], _LAYERS[1:]):
        if lapse == 0.0:
            out.append(out[-1] * math.exp(-k * (h1 - h0) / t0))
        else:
            out.append(out[-1] * (t0 / (t0 + lapse * (h1 - h0))) ** (k / lapse))
    return tuple(out)


_PB = _layer_pressures()


def density(h):
    """Air density (kg/m³) at geometric altitude ``h`` (m), float64."""
    h = np.asarray(h, np.float64)
    hp = _R_EARTH * h / (_R_EARTH + h)
    k = _G0 * _M_AIR / _R_STAR
    rho = np.empty_like(hp)
    for i in range(len(_LAYERS)):
        h0, t0, lapse = _LAYERS[i]
        top = _LAYERS[i + 1][0] if i + 1 < len(_LAYERS) else np.inf
        inside = (hp >= h0) & (hp < top) if i else hp < top
        temp = t0 + lapse * (hp - h0)
        if lapse == 0.0:
            p = _PB[i] * np.exp(-k * (hp - h0) / t0)
        else:
            p = _PB[i] * (t0 / temp) ** (k / lapse)
        rho = np.where(inside, p * _M_AIR / (_R_STAR * temp), rho)
    return rho


# -- the problem ---------------------------------------------------------------------------------
@dataclasses.dataclass
class HSVProblem(BatchProblem):
    """Host arrays of one batch (sample axis last): per-sample plant constants ``p``, shared model
    constants ``m``, gains ``g`` and reference ``r`` (trailing axis 1), ``x0`` (6, N), ``dt``,
    ``n_steps``, ``kc``. ``p`` and ``m`` hold the derived constants (q S/(m V), B̄, ...) computed
    in float64 before any cast."""


def _vehicle(v: dict) -> dict:
    """The constants of one vehicle (arrays with a trailing sample axis): eqs. (2)-(5)."""
    q = 0.5 * density(v["altitude"]) * v["V"] * v["V"]
    inv_i = np.stack([1.0 / v["Ix"], 1.0 / v["Iy"], 1.0 / v["Iz"]])
    bbar = q * v["S"] * v["L"] * inv_i
    return {
        "kq": q * v["S"] / (v["m"] * v["V"]),  # A12's factor q S/(m V)
        "tt": np.tan(v["theta"]),
        "gc": v["g"] * np.cos(v["theta"]) / v["V"],  # g cos θ / V
        "fi": np.stack(
            [
                (v["Iy"] - v["Iz"]) / v["Ix"],
                (v["Iz"] - v["Ix"]) / v["Iy"],
                (v["Ix"] - v["Iy"]) / v["Iz"],
            ]
        ),
        "bbar": bbar,
        "B": bbar[:, None] * v["CM3"],
        **{k: v[k] for k in ("CF0", "CF1", "CM0", "CM1", "CM2")},
    }


def problem(batch) -> HSVProblem:
    """Host arrays of a batched ``hsv-case*`` Scenario with the ``fannc`` controller."""
    if batch.controller.name != "fannc":
        raise ValueError(f"the hsv reference implements fannc, got {batch.controller.name!r}")
    if batch.integrator != "rk4":
        raise ValueError(f"the hsv reference integrates by RK4, got {batch.integrator!r}")
    if batch.sensor_noise is not None:
        raise ValueError("the hsv reference has no sensor noise")
    for name, tree in (("params", batch.params), ("model", batch.model)):
        if tree.uncertainty != "relative" or tree.limit_deflection:
            raise ValueError(f"the hsv reference reads {name} relative, without deflection limits")
    sw = batch.gains.switching
    if sw.kind != "sign" or sw.discretization != "explicit":
        raise ValueError("the hsv reference implements the predictor's explicit sign switching")
    p = batched(batch.params)
    plant = _vehicle(p)
    plant.update({k: p[k] for k in ("dA11", "dA12", "dB", "df")})
    for d in ("d1", "d2"):
        plant.update({f"{d}_{s}": p[f"{d}_{s}"] for s in ("amp", "freq", "phase")})
    model = _vehicle(shared(first(batch.model)))
    model["Binv"] = np.moveaxis(np.linalg.inv(np.moveaxis(model["B"], -1, 0)), 0, -1)
    g = shared(first(batch.gains))
    g.pop("eps", None)  # the sign switching has no width
    return HSVProblem(
        p=plant,
        m=model,
        g=g,
        r=shared(first(batch.ref_params)),
        x0=np.moveaxis(np.asarray(batch.x0, np.float64), 0, -1),
        dt=float(batch.dt),
        n_steps=batch.n_steps,
        kc=batch.steps_per_control,
    )


# -- NumPy functions (leading axes the equations', optional trailing sample axis) -----------------
def _mv(m, v):
    return np.sum(m * v[None], axis=1)


def _mtv(m, v):
    return np.sum(m * v[:, None], axis=0)


def _outer(a, b):
    return a[:, None] * b[None, :]


def _trig(eta):
    sa, ca = np.sin(eta[0]), np.cos(eta[0])
    sb, cb = np.sin(eta[1]), np.cos(eta[1])
    sg, cg = np.sin(eta[2]), np.cos(eta[2])
    return sa, ca, sb, cb, sb / cb, sg, cg


def _a11(tr):
    sa, ca, _, cb, tb, _, _ = tr
    z, one = np.zeros_like(sa), np.ones_like(sa)
    return np.stack(
        [
            np.stack([-tb * ca, -tb * sa, one]),
            np.stack([sa, -ca, z]),
            np.stack([ca / cb, sa / cb, z]),
        ]
    )


def _a11_inv(tr):
    sa, ca, sb, cb, _, _, _ = tr
    z, one = np.zeros_like(sa), np.ones_like(sa)
    return np.stack(
        [np.stack([z, sa, ca * cb]), np.stack([z, -ca, sa * cb]), np.stack([one, z, sb])]
    )


def _aero_force(eta, tr, v):
    """A12 (CF0 + CF1 η): the first column of A12 is zero, so C_D never acts."""
    _, _, _, cb, tb, sg, cg = tr
    cf = v["CF0"] + _mv(v["CF1"], eta)
    return v["kq"] * np.stack(
        [-cf[1] / cb, cf[2], (tb + v["tt"] * sg) * cf[1] + v["tt"] * cg * cf[2]]
    )


def _gravity(tr, v):
    _, _, _, cb, tb, sg, cg = tr
    return v["gc"] * np.stack([cg / cb, sg, -tb * cg])


def _omega_drift(eta, omega, v):
    """f(ω) + B̄ (CM0 + CM1 η + CM2 ω)."""
    f = v["fi"] * np.stack([omega[1] * omega[2], omega[0] * omega[2], omega[0] * omega[1]])
    return f + v["bbar"] * (v["CM0"] + _mv(v["CM1"], eta) + _mv(v["CM2"], omega))


def _dynamics(t, x, u, p):
    eta, omega = x[:3], x[3:]
    tr = _trig(eta)
    d1 = p["d1_amp"] * np.sin(p["d1_freq"] * t + p["d1_phase"])
    d2 = p["d2_amp"] * np.sin(p["d2_freq"] * t + p["d2_phase"])
    eta_dot = (
        _mv(_a11(tr), omega + p["dA11"] * omega)
        + (1.0 + p["dA12"]) * _aero_force(eta, tr, p)
        + _gravity(tr, p)
        + d1
    )
    omega_dot = _omega_drift(eta, omega, p) + p["df"] + _mv(p["B"], u + p["dB"] * u) + d2
    return np.concatenate([eta_dot, omega_dot])


def _rk4(t, x, u, p, dt):
    h = 0.5 * dt
    k1 = _dynamics(t, x, u, p)
    k2 = _dynamics(t + h, x + h * k1, u, p)
    k3 = _dynamics(t + h, x + h * k2, u, p)
    k4 = _dynamics(t + dt, x + dt * k3, u, p)
    return x + (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)


def _reference(t, r):
    w = r["omega"]
    return _mv(r["sin_amp"], np.sin(w * t)) + _mv(r["cos_amp"], np.cos(w * t))


def _rbf(z, centres, widths):
    d = z[None] - centres
    return np.exp(-np.sum(d * d, axis=1) / (widths * widths))


def _smooth_unit(e, eps):
    return e / np.sqrt(np.sum(e * e, axis=0) + eps * eps)


def _state0(x0, g, dtype):
    """Every estimate and the predictor at zero (paper B section 4)."""
    tail = x0.shape[1:]
    ne, no = g["widths_eta"].shape[0], g["widths_omega"].shape[0]
    z = {"theta_eta": (ne, 3), "theta_omega": (no, 3), "w_a": (3, 3), "w_b": (3, 3)}
    z.update({k: (3,) for k in ("wf", "wfd", "eta_sigma", "varsigma")})
    z.update({k: () for k in ("xi_eta", "xi_omega", "vartheta")})
    return {k: np.zeros(shape + tail, dtype) for k, shape in z.items()}


def _virtual(y, st, pos, m, g):
    """Predictor rates (eq. (13)), e_η, Φη, φη and ω_c, ω_v (eqs. (15)-(19))."""
    eta = y[:3]
    e_s = st["eta_sigma"] - pos
    n = np.sqrt(np.sum(e_s * e_s, axis=0))
    nz = n > 0
    inv = np.where(nz, 1.0 / np.where(nz, n, 1.0), 0.0)
    unit = e_s * inv  # e/‖e‖, 0 at e = 0
    d_sigma = -g["k11"] * np.sqrt(n) * unit - g["k12"] * e_s + st["varsigma"]
    d_varsigma = -g["k21"] * unit - g["k22"] * e_s
    e_eta = eta - (g["Tp"] * st["varsigma"] + pos)
    ff = g["Tp"] * d_varsigma + st["varsigma"]
    phi = _rbf(eta / g["scale_eta"], g["centres_eta"], g["widths_eta"])
    ue = _smooth_unit(e_eta, g["eps_xi_eta"])
    tr = _trig(eta)
    known = _aero_force(eta, tr, m) + _gravity(tr, m)
    est = _mtv(st["theta_eta"], phi) + st["xi_eta"] * ue
    omega_c = _mv(_a11_inv(tr), -g["k1"] * e_eta - known - est + ff)
    omega_v = omega_c - _mv(st["w_a"], omega_c)
    return (d_sigma, d_varsigma), e_eta, phi, ue, omega_c, omega_v, tr


def _init(y0, pos0, m, g, dtype):
    st = _state0(y0, g, dtype)
    st["wf"] = _virtual(y0, st, pos0, m, g)[5].astype(dtype)
    return st


def _control(y, st, pos, m, g, dtc):
    """δ of eqs. (35)-(37) from the state at the sample, and the state advanced over ``dtc``."""
    eta, omega = y[:3], y[3:]
    rates, e_eta, phi_eta, ue, omega_c, omega_v, tr = _virtual(y, st, pos, m, g)
    wn, zeta = g["filter_wn"], g["filter_zeta"]
    wfd = st["wfd"] + dtc * (wn * wn * (omega_v - st["wf"]) - 2.0 * zeta * wn * st["wfd"])
    wf = st["wf"] + dtc * wfd
    e_om = omega - omega_v
    scale = np.concatenate([g["scale_eta"], g["scale_omega"]])
    phi_om = _rbf(y / scale, g["centres_omega"], g["widths_omega"])
    uo = _smooth_unit(e_om, g["eps_xi_omega"])
    v = (
        -g["k2"] * e_om
        - g["c"] * st["vartheta"] * e_om
        - _omega_drift(eta, omega, m)
        - _mtv(st["theta_omega"], phi_om)
        - st["xi_omega"] * uo
        + wfd
    )
    delta_c = _mv(m["Binv"], v)
    delta = delta_c - _mv(st["w_b"], delta_c)

    def law(name, drive):
        return st[name] + dtc * g[f"gamma_{name}"] * (drive - g[f"sigma_{name}"] * st[name])

    new = {
        "theta_eta": law("theta_eta", _outer(phi_eta, e_eta)),
        "w_a": law("w_a", _outer(_mtv(_a11(tr), e_eta), omega_c)),
        "xi_eta": law("xi_eta", np.sum(e_eta * ue, axis=0)),
        "theta_omega": law("theta_omega", _outer(phi_om, e_om)),
        "w_b": law("w_b", _outer(_mtv(m["B"], e_om), delta_c)),
        "xi_omega": law("xi_omega", np.sum(e_om * uo, axis=0)),
        "vartheta": law("vartheta", g["c"] * np.sum(e_om * e_om, axis=0)),
        "wf": wf,
        "wfd": wfd,
        "eta_sigma": st["eta_sigma"] + dtc * rates[0],
        "varsigma": st["varsigma"] + dtc * rates[1],
    }
    return delta, new


def _ok(x):
    return (
        np.all(np.isfinite(x), axis=0)
        & np.all(np.abs(x[:2]) < ANGLE_BOUND, axis=0)
        & (np.abs(x[2]) < np.pi)
        & np.all(np.abs(x[3:]) < RATE_BOUND, axis=0)
    )


def _loop_one(prob: HSVProblem) -> dict:
    p, m, g, r, dt = prob.p, prob.m, prob.g, prob.r, prob.dt
    x = prob.x0.copy()
    st = _init(x, _reference(0.0, r), m, g, prob.dtype)
    u = np.zeros(3, prob.dtype)
    acc = {k: np.zeros(3, prob.dtype) for k in METRIC_KEYS}
    fail = -1
    for k in range(prob.n_steps):
        t = k * dt
        pos = _reference(t, r)
        if k % prob.kc == 0:
            u, st = _control(x, st, pos, m, g, prob.kc * dt)
        acc = accumulate(acc, x[:3] - pos, t, dt)
        x_new = _rk4(t, x, u, p, dt)
        if not _ok(x_new):
            fail = k
            break
        x = x_new
    return {**acc, "fail_step": fail}


def run_loop(prob: HSVProblem) -> dict:
    """Per-sample Python/NumPy loop: metrics (N, 3) and ``fail_step`` (N,)."""
    return stack_samples([_loop_one(prob.sample(i)) for i in range(prob.n)])


def run_vectorized(prob: HSVProblem) -> dict:
    """NumPy vectorised across the samples."""
    p, m, g, r, dt = prob.p, prob.m, prob.g, prob.r, prob.dt
    n, F = prob.n, prob.dtype.type
    x = prob.x0.copy()
    st = _init(x, _reference(F(0.0), r), m, g, prob.dtype)
    u = np.zeros((3, n), prob.dtype)
    acc = {k: np.zeros((3, n), prob.dtype) for k in METRIC_KEYS}
    fail = np.full(n, -1)
    dt, dtc = F(dt), F(prob.kc * dt)
    for k in range(prob.n_steps):
        t = F(k) * dt
        alive = fail < 0
        pos = _reference(t, r)
        if k % prob.kc == 0:
            u_new, st_new = _control(x, st, pos, m, g, dtc)
            u = np.where(alive, u_new, u)
            st = {k2: np.where(alive, st_new[k2], st[k2]) for k2 in st}
        new = accumulate(acc, x[:3] - pos, t, dt)
        acc = {k2: np.where(alive, new[k2], acc[k2]) for k2 in acc}
        x_new = _rk4(t, x, u, p, dt)
        ok = _ok(x_new)
        fail = np.where(alive & ~ok, k, fail)
        x = np.where(alive & ok, x_new, x)
    return {**{k: v.T for k, v in acc.items()}, "fail_step": fail}


# -- Numba --------------------------------------------------------------------------------------
_VEHICLE = (("kq", 1), ("tt", 1), ("gc", 1), ("fi", 3), ("bbar", 3), ("B", 9), ("CF0", 3))
_VEHICLE += (("CF1", 9), ("CM0", 3), ("CM1", 9), ("CM2", 9))
_PLANT = _VEHICLE + (("dA11", 3), ("dA12", 3), ("dB", 3), ("df", 3))
_PLANT += tuple((f"{d}_{s}", 3) for d in ("d1", "d2") for s in ("amp", "freq", "phase"))
_SCALARS = ("k1", "k2", "c", "Tp", "k11", "k12", "k21", "k22", "eps_xi_eta", "eps_xi_omega")
_SCALARS += ("filter_wn", "filter_zeta")
_LAWS = ("theta_eta", "w_a", "xi_eta", "theta_omega", "w_b", "xi_omega", "vartheta")


def _layout(ne: int, no: int):
    """({name: offset}, size) of the per-sample and the shared vectors of the kernel."""

    def offsets(items):
        out, o = {}, 0
        for name, size in items:
            out[name] = o
            o += size
        return out, o

    per = offsets(_PLANT + (("x0", 6),))
    sh = offsets(
        tuple((f"m_{k}", n) for k, n in _VEHICLE)
        + (("m_Binv", 9),)
        + tuple((k, 1) for k in _SCALARS)
        + tuple((f"{a}_{law}", 1) for law in _LAWS for a in ("gamma", "sigma"))
        + (("centres_eta", 3 * ne), ("widths_eta", ne), ("centres_omega", 6 * no))
        + (("widths_omega", no), ("scale_eta", 3), ("scale_omega", 3))
        + (("sin_amp", 6), ("cos_amp", 6), ("omega", 2))
    )
    return per, sh


def _pack(prob: HSVProblem):
    ne, no = prob.g["widths_eta"].shape[0], prob.g["widths_omega"].shape[0]
    n = prob.n

    def flat(v, size, n_cols):
        return np.reshape(v, (size, n_cols))  # leading axes row-major, samples last

    per = np.concatenate([flat(prob.p[k], size, n) for k, size in _PLANT] + [prob.x0], axis=0)
    parts = [flat(prob.m[k], size, 1) for k, size in _VEHICLE] + [flat(prob.m["Binv"], 9, 1)]
    parts += [flat(prob.g[k], 1, 1) for k in _SCALARS]
    parts += [flat(prob.g[f"{a}_{law}"], 1, 1) for law in _LAWS for a in ("gamma", "sigma")]
    for k, size in (("centres_eta", 3 * ne), ("widths_eta", ne), ("centres_omega", 6 * no)):
        parts.append(flat(prob.g[k], size, 1))
    for k, size in (("widths_omega", no), ("scale_eta", 3), ("scale_omega", 3)):
        parts.append(flat(prob.g[k], size, 1))
    parts += [flat(prob.r[k], size, 1) for k, size in (("sin_amp", 6), ("cos_amp", 6))]
    parts.append(flat(prob.r["omega"], 2, 1))
    sh = np.concatenate(parts, axis=0)[:, 0]
    return np.ascontiguousarray(per.T, prob.dtype), sh.astype(prob.dtype), ne, no


@functools.cache
def _numba_kernel(dtype: str = "float64", ne: int = 9, no: int = 9):
    import numba as nb
    from numba import prange

    fm = {"nsz", "arcp", "contract", "afn", "reassoc"}
    F = np.dtype(dtype).type  # every literal typed: a Python float would promote float32 to 64
    njit = functools.partial(nb.njit, fastmath=fm, cache=False, error_model="numpy")
    (P, _), (S, _) = _layout(ne, no)
    KQ, TT, GC, FI, BB, BM, CF0, CF1 = (
        P[k] for k in ("kq", "tt", "gc", "fi", "bbar", "B", "CF0", "CF1")
    )
    CM0, CM1, CM2, KA, K12, KB, DF = (
        P[k] for k in ("CM0", "CM1", "CM2", "dA11", "dA12", "dB", "df")
    )
    D1A, D1F, D1P = P["d1_amp"], P["d1_freq"], P["d1_phase"]
    D2A, D2F, D2P = P["d2_amp"], P["d2_freq"], P["d2_phase"]
    X0 = P["x0"]
    so = _state_offsets(ne, no)
    S_TE, S_TO, S_WA, S_WB, S_WF, S_WFD = (so[k] for k in ("TE", "TO", "WA", "WB", "WF", "WFD"))
    S_ES, S_VS, S_XIE, S_XIO, S_VT, N_ST = (so[k] for k in ("ES", "VS", "XIE", "XIO", "VT", "N"))
    MBI = S["m_Binv"]
    G_K1 = S["k1"]
    G_K2 = S["k2"]
    G_C = S["c"]
    G_TP = S["Tp"]
    G_K11 = S["k11"]
    G_K12 = S["k12"]
    G_K21 = S["k21"]
    G_K22 = S["k22"]
    G_EPS_XI_ETA = S["eps_xi_eta"]
    G_EPS_XI_OMEGA = S["eps_xi_omega"]
    G_FILTER_WN = S["filter_wn"]
    G_FILTER_ZETA = S["filter_zeta"]
    GA_THETA_ETA, SG_THETA_ETA = S["gamma_theta_eta"], S["sigma_theta_eta"]
    GA_W_A, SG_W_A = S["gamma_w_a"], S["sigma_w_a"]
    GA_XI_ETA, SG_XI_ETA = S["gamma_xi_eta"], S["sigma_xi_eta"]
    GA_THETA_OMEGA, SG_THETA_OMEGA = S["gamma_theta_omega"], S["sigma_theta_omega"]
    GA_W_B, SG_W_B = S["gamma_w_b"], S["sigma_w_b"]
    GA_XI_OMEGA, SG_XI_OMEGA = S["gamma_xi_omega"], S["sigma_xi_omega"]
    GA_VARTHETA, SG_VARTHETA = S["gamma_vartheta"], S["sigma_vartheta"]
    CE, WE, CO, WO = S["centres_eta"], S["widths_eta"], S["centres_omega"], S["widths_omega"]
    SE, SO, RS, RC, RW = S["scale_eta"], S["scale_omega"], S["sin_amp"], S["cos_amp"], S["omega"]
    ang_b, rate_b, pi = F(ANGLE_BOUND), F(RATE_BOUND), F(np.pi)
    one, zero, half = F(1.0), F(0.0), F(0.5)
    mKQ, mTT, mGC, mFI, mBB, mB = (S[f"m_{k}"] for k in ("kq", "tt", "gc", "fi", "bbar", "B"))
    mCF0, mCF1, mCM0, mCM1, mCM2 = (S[f"m_{k}"] for k in ("CF0", "CF1", "CM0", "CM1", "CM2"))

    @njit
    def force(A, kq_o, tt_o, cf0_o, cf1_o, x, sb_cb, tb, sg, cg, out):
        """A12 (CF0 + CF1 η) of vehicle A (offsets into A) at η = x[:3]; sb_cb = 1/cos β."""
        cl = A[cf0_o + 1] + A[cf1_o + 3] * x[0] + A[cf1_o + 4] * x[1] + A[cf1_o + 5] * x[2]
        cz = A[cf0_o + 2] + A[cf1_o + 6] * x[0] + A[cf1_o + 7] * x[1] + A[cf1_o + 8] * x[2]
        kq, tt = A[kq_o], A[tt_o]
        out[0] = kq * (-cl * sb_cb)
        out[1] = kq * cz
        out[2] = kq * ((tb + tt * sg) * cl + tt * cg * cz)

    @njit
    def drift(A, fi_o, bb_o, cm0_o, cm1_o, cm2_o, x, out):
        """f(ω) + B̄ (CM0 + CM1 η + CM2 ω) of vehicle A at x."""
        wx, wy, wz = x[3], x[4], x[5]
        out[0] = A[fi_o] * wy * wz
        out[1] = A[fi_o + 1] * wx * wz
        out[2] = A[fi_o + 2] * wx * wy
        for i in range(3):
            cm = A[cm0_o + i]
            for j in range(3):
                cm += A[cm1_o + 3 * i + j] * x[j] + A[cm2_o + 3 * i + j] * x[3 + j]
            out[i] += A[bb_o + i] * cm

    @njit
    def deriv(t, x, u, Pv, fa, fo, out):
        sa, ca = np.sin(x[0]), np.cos(x[0])
        sb, cb = np.sin(x[1]), np.cos(x[1])
        sg, cg = np.sin(x[2]), np.cos(x[2])
        secb = one / cb
        tb = sb * secb
        force(Pv, KQ, TT, CF0, CF1, x, secb, tb, sg, cg, fa)
        w0 = x[3] * (one + Pv[KA])
        w1 = x[4] * (one + Pv[KA + 1])
        w2 = x[5] * (one + Pv[KA + 2])
        gc = Pv[GC]
        out[0] = -tb * ca * w0 - tb * sa * w1 + w2 + (one + Pv[K12]) * fa[0] + gc * cg * secb
        out[1] = sa * w0 - ca * w1 + (one + Pv[K12 + 1]) * fa[1] + gc * sg
        out[2] = secb * (ca * w0 + sa * w1) + (one + Pv[K12 + 2]) * fa[2] - gc * tb * cg
        for i in range(3):
            out[i] += Pv[D1A + i] * np.sin(Pv[D1F + i] * t + Pv[D1P + i])
        drift(Pv, FI, BB, CM0, CM1, CM2, x, fo)
        for i in range(3):
            acc = fo[i] + Pv[DF + i] + Pv[D2A + i] * np.sin(Pv[D2F + i] * t + Pv[D2P + i])
            for j in range(3):
                acc += Pv[BM + 3 * i + j] * (u[j] * (one + Pv[KB + j]))
            out[3 + i] = acc

    @njit
    def virtual(x, st, pos, sh, fa, ws):
        """Predictor rates → ws[0:6], e_η → ws[6:9], ω_c → ws[9:12], ω_v → ws[12:15],
        φη(e_η) → ws[15:18]; Φη → st-independent buffer ws[18:18+ne]; A11 → ws[18+ne:27+ne]."""
        es0, es1, es2 = st[S_ES] - pos[0], st[S_ES + 1] - pos[1], st[S_ES + 2] - pos[2]
        nrm = np.sqrt(es0 * es0 + es1 * es1 + es2 * es2)
        inv = one / nrm if nrm > zero else zero
        sq = np.sqrt(nrm)
        k11, k12, k21, k22 = sh[G_K11], sh[G_K12], sh[G_K21], sh[G_K22]
        tp = sh[G_TP]
        es = (es0, es1, es2)
        for i in range(3):
            vs = st[S_VS + i]
            ws[i] = -k11 * sq * (es[i] * inv) - k12 * es[i] + vs
            ws[3 + i] = -k21 * (es[i] * inv) - k22 * es[i]
        sa, ca = np.sin(x[0]), np.cos(x[0])
        sb, cb = np.sin(x[1]), np.cos(x[1])
        sg, cg = np.sin(x[2]), np.cos(x[2])
        secb = one / cb
        tb = sb * secb
        ee = zero
        for i in range(3):
            ws[6 + i] = x[i] - (tp * st[S_VS + i] + pos[i])
            ee += ws[6 + i] * ws[6 + i]
        eps = sh[G_EPS_XI_ETA]
        den = one / np.sqrt(ee + eps * eps)
        for i in range(3):
            ws[15 + i] = ws[6 + i] * den
        for r in range(ne):
            d2 = zero
            for j in range(3):
                d = x[j] / sh[SE + j] - sh[CE + 3 * r + j]
                d2 += d * d
            w = sh[WE + r]
            ws[18 + r] = np.exp(-d2 / (w * w))
        force(sh, mKQ, mTT, mCF0, mCF1, x, secb, tb, sg, cg, fa)
        gc = sh[mGC]
        fa[0] += gc * cg * secb
        fa[1] += gc * sg
        fa[2] -= gc * tb * cg
        k1, xi = sh[G_K1], st[S_XIE]
        rhs = np.empty(3, F)
        for i in range(3):
            est = xi * ws[15 + i]
            for r in range(ne):
                est += st[S_TE + 3 * r + i] * ws[18 + r]
            ff = tp * ws[3 + i] + st[S_VS + i]
            rhs[i] = -k1 * ws[6 + i] - fa[i] - est + ff
        ws[9] = sa * rhs[1] + ca * cb * rhs[2]
        ws[10] = -ca * rhs[1] + sa * cb * rhs[2]
        ws[11] = rhs[0] + sb * rhs[2]
        for i in range(3):
            ws[12 + i] = ws[9 + i]
            for j in range(3):
                ws[12 + i] -= st[S_WA + 3 * i + j] * ws[9 + j]
        A = 18 + ne
        ws[A], ws[A + 1], ws[A + 2] = -tb * ca, -tb * sa, one
        ws[A + 3], ws[A + 4], ws[A + 5] = sa, -ca, zero
        ws[A + 6], ws[A + 7], ws[A + 8] = secb * ca, secb * sa, zero

    @njit
    def control(x, st, pos, sh, dtc, fa, fo, ws, u):
        """δ → u from st, then st advanced over dtc (in place)."""
        virtual(x, st, pos, sh, fa, ws)
        wn, zeta = sh[G_FILTER_WN], sh[G_FILTER_ZETA]
        wfd = np.empty(3, F)
        eom = np.empty(3, F)
        for i in range(3):
            wfd[i] = st[S_WFD + i] + dtc * (
                wn * wn * (ws[12 + i] - st[S_WF + i]) - F(2.0) * zeta * wn * st[S_WFD + i]
            )
            eom[i] = x[3 + i] - ws[12 + i]
        phio = np.empty(no, F)
        for r in range(no):
            d2 = zero
            for j in range(3):
                d = x[j] / sh[SE + j] - sh[CO + 6 * r + j]
                d2 += d * d
                d = x[3 + j] / sh[SO + j] - sh[CO + 6 * r + 3 + j]
                d2 += d * d
            w = sh[WO + r]
            phio[r] = np.exp(-d2 / (w * w))
        eps = sh[G_EPS_XI_OMEGA]
        ee = eom[0] * eom[0] + eom[1] * eom[1] + eom[2] * eom[2]
        den = one / np.sqrt(ee + eps * eps)
        drift(sh, mFI, mBB, mCM0, mCM1, mCM2, x, fo)
        k2, c = sh[G_K2], sh[G_C]
        v = np.empty(3, F)
        for i in range(3):
            est = st[S_XIO] * (eom[i] * den)
            for r in range(no):
                est += st[S_TO + 3 * r + i] * phio[r]
            v[i] = -k2 * eom[i] - c * st[S_VT] * eom[i] - fo[i] - est + wfd[i]
        dc = np.empty(3, F)
        for i in range(3):
            dc[i] = sh[MBI + 3 * i] * v[0] + sh[MBI + 3 * i + 1] * v[1] + sh[MBI + 3 * i + 2] * v[2]
        for i in range(3):
            u[i] = dc[i]
            for j in range(3):
                u[i] -= st[S_WB + 3 * i + j] * dc[j]
        # adaptive laws (explicit Euler from the values at the sample)
        g, s = GA_THETA_ETA, SG_THETA_ETA
        for r in range(ne):
            for i in range(3):
                o = S_TE + 3 * r + i
                st[o] += dtc * sh[g] * (ws[18 + r] * ws[6 + i] - sh[s] * st[o])
        A = 18 + ne
        g, s = GA_W_A, SG_W_A
        for i in range(3):
            ate = ws[A + i] * ws[6] + ws[A + 3 + i] * ws[7] + ws[A + 6 + i] * ws[8]
            for j in range(3):
                o = S_WA + 3 * i + j
                st[o] += dtc * sh[g] * (ate * ws[9 + j] - sh[s] * st[o])
        eu = ws[6] * ws[15] + ws[7] * ws[16] + ws[8] * ws[17]
        st[S_XIE] += dtc * sh[GA_XI_ETA] * (eu - sh[SG_XI_ETA] * st[S_XIE])
        g, s = GA_THETA_OMEGA, SG_THETA_OMEGA
        for r in range(no):
            for i in range(3):
                o = S_TO + 3 * r + i
                st[o] += dtc * sh[g] * (phio[r] * eom[i] - sh[s] * st[o])
        g, s = GA_W_B, SG_W_B
        for i in range(3):
            bte = sh[mB + i] * eom[0] + sh[mB + 3 + i] * eom[1] + sh[mB + 6 + i] * eom[2]
            for j in range(3):
                o = S_WB + 3 * i + j
                st[o] += dtc * sh[g] * (bte * dc[j] - sh[s] * st[o])
        st[S_XIO] += dtc * sh[GA_XI_OMEGA] * (ee * den - sh[SG_XI_OMEGA] * st[S_XIO])
        st[S_VT] += dtc * sh[GA_VARTHETA] * (c * ee - sh[SG_VARTHETA] * st[S_VT])
        for i in range(3):
            st[S_WF + i] += dtc * wfd[i]
            st[S_WFD + i] = wfd[i]
            st[S_ES + i] += dtc * ws[i]
            st[S_VS + i] += dtc * ws[3 + i]

    @njit
    def reference(t, sh, pos):
        s0, s1 = np.sin(sh[RW] * t), np.sin(sh[RW + 1] * t)
        c0, c1 = np.cos(sh[RW] * t), np.cos(sh[RW + 1] * t)
        for i in range(3):
            pos[i] = sh[RS + 2 * i] * s0 + sh[RS + 2 * i + 1] * s1
            pos[i] += sh[RC + 2 * i] * c0 + sh[RC + 2 * i + 1] * c1

    @njit
    def sample(Pv, sh, n_steps, dt, kc, res, fail):
        x = Pv[X0 : X0 + 6].copy()
        xs, xn = np.empty(6, F), np.empty(6, F)
        k1, k2, k3, k4 = np.empty(6, F), np.empty(6, F), np.empty(6, F), np.empty(6, F)
        fa, fo = np.empty(3, F), np.empty(3, F)
        ws = np.empty(27 + ne, F)
        st = np.zeros(N_ST, F)
        pos = np.empty(3, F)
        u = np.zeros(3, F)
        dtc = F(kc) * dt
        reference(zero, sh, pos)
        virtual(x, st, pos, sh, fa, ws)
        for i in range(3):
            st[S_WF + i] = ws[12 + i]
        fail[0] = -1
        for k in range(n_steps):
            t = F(k) * dt
            reference(t, sh, pos)
            if k % kc == 0:
                control(x, st, pos, sh, dtc, fa, fo, ws, u)
            for i in range(3):
                e = x[i] - pos[i]
                ae = abs(e)
                res[0, i] += ae * dt
                res[1, i] += e * e * dt
                res[2, i] += t * (ae * dt)
                res[3, i] += t * (e * e * dt)
                res[4, i] = max(res[4, i], ae)
            h = half * dt
            deriv(t, x, u, Pv, fa, fo, k1)
            for i in range(6):
                xs[i] = x[i] + h * k1[i]
            deriv(t + h, xs, u, Pv, fa, fo, k2)
            for i in range(6):
                xs[i] = x[i] + h * k2[i]
            deriv(t + h, xs, u, Pv, fa, fo, k3)
            for i in range(6):
                xs[i] = x[i] + dt * k3[i]
            deriv(t + dt, xs, u, Pv, fa, fo, k4)
            ok = True
            for i in range(6):
                xn[i] = x[i] + (dt / F(6.0)) * (k1[i] + F(2.0) * (k2[i] + k3[i]) + k4[i])
                if not np.isfinite(xn[i]):
                    ok = False
            if abs(xn[0]) >= ang_b or abs(xn[1]) >= ang_b or abs(xn[2]) >= pi:
                ok = False
            for i in range(3, 6):
                if abs(xn[i]) >= rate_b:
                    ok = False
            if not ok:
                fail[0] = k
                return
            for i in range(6):
                x[i] = xn[i]

    @nb.njit(parallel=True, fastmath=fm, cache=False)
    def run(per, sh, n_steps, dt, kc, res, fail):
        for i in prange(per.shape[0]):
            sample(per[i], sh, n_steps, dt, kc, res[i], fail[i : i + 1])

    return run


# The controller state vector of the kernel: Θ̂η, Θ̂ω (nodes × 3, row-major), Ŵ_A, Ŵ_B, ω_f,
# ω̇_f, η_σ, ς, ξ̂η, ξ̂ω, ϑ̂.
def _state_offsets(ne: int, no: int):
    o = {"TE": 0, "TO": 3 * ne}
    o["WA"] = o["TO"] + 3 * no
    o["WB"] = o["WA"] + 9
    o["WF"] = o["WB"] + 9
    o["WFD"] = o["WF"] + 3
    o["ES"] = o["WFD"] + 3
    o["VS"] = o["ES"] + 3
    o["XIE"] = o["VS"] + 3
    o["XIO"] = o["XIE"] + 1
    o["VT"] = o["XIO"] + 1
    o["N"] = o["VT"] + 1
    return o


def run_numba(prob: HSVProblem) -> dict:
    """Numba ``prange`` over samples in ``prob``'s precision, float64 or float32 (raises
    ImportError without numba)."""
    per, sh, ne, no = _pack(prob)
    run = _numba_kernel(prob.dtype.name, ne, no)
    res = np.zeros((prob.n, 5, 3), prob.dtype)
    fail = np.zeros(prob.n, dtype=np.int64)
    run(per, sh, prob.n_steps, prob.dtype.type(prob.dt), prob.kc, res, fail)
    return {**{k: res[:, i] for i, k in enumerate(METRIC_KEYS)}, "fail_step": fail}
