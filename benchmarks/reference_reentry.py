"""The RLV reentry closed loop written three ways outside jaxsmc (paper C, guidance + TV-HOSM).

Same equations as ``rlv-case1`` with the ``tvhosm`` cascade in jaxsmc, written here from the
paper's equations (as ``jaxsmc.systems.reentry.plant``, ``jaxsmc.systems.reentry.guidance``,
``jaxsmc.controllers.compose``, ``jaxsmc.systems.reentry.attitude``,
``jaxsmc.controllers.tvhosm`` and ``jaxsmc.controllers.differentiator`` state them), not by
calling them. English units (ft, slug, s, lbf), angles in rad; state x = (h, θ lon, φ lat, V, γ,
χ, α, β, σ, p, q, r), input M (ft·lbf).

- plant, eqs. (1)-(6): Vinh's point mass over a spherical Earth rotating at Ω (r = RE + h,
  g = μ/r², ρ = ρ0 e^{−k h}, L, D = ½ρV² S (C_L0 + C_Lα α, C_D0 + C_Dα α + C_Dα2 α²)):
  ḣ = V sγ, θ̇ = V cγ sχ/(r cφ), φ̇ = V cγ cχ/r, V̇ = −D/m − g sγ + Ω²r cφ (sγ cφ − cγ sφ cχ),
  γ̇ = L cσ/(mV) + (V/r − g/V) cγ + 2Ω cφ sχ + Ω²r cφ (cγ cφ + sγ sφ cχ)/V,
  χ̇ = L sσ/(mV cγ) + (V/r) cγ sχ tφ − 2Ω (tγ cφ cχ − sφ) + Ω²r sφ cφ sχ/(V cγ);
  attitude kinematics, eqs. (10)-(12) with the translational and Earth-rate coupling
  (Λ = θ̇ + Ω; ω_V = (−χ̇ sγ − φ̇ sχ cγ + Λ(cφ cχ cγ + sφ sγ), γ̇ − φ̇ cχ − Λ cφ sχ,
  χ̇ cγ − φ̇ sχ sγ + Λ(cφ cχ sγ − sφ cγ)); a2 = ω_V2 cσ + ω_V3 sσ, a3 = −ω_V2 sσ + ω_V3 cσ;
  α̇ = q − tβ (p cα + r sα) − a2/cβ, β̇ = p sα − r cα + a3, σ̇ = (p cα + r sα)/cβ + a2 tβ − ω_V1);
  rotation, eqs. (7)-(9) with the full tensor: ω̇ = J_t⁻¹(M + ΔD(t) − ω × J_t ω), J_t = J + ΔJ
  (the sample's ΔI), ΔD = amp · [1 + sin(πt/125) + sin(πt/250)] (eq. (47), the sample's amp);
- guidance (eq. (18), TV-LQR trajectory regulation): the nominal x*, u* = (α*, σ*) and gain
  K (2 × 6) interpolated linearly on the table's grid at t; Δu = k_scale K (x_t − x*),
  Δα, Δσ clipped to ±max_dα, ±max_dσ, α = clip(α* + Δα, α_min, α_max), σ = σ* + Δσ;
  command Θn = (α, 0, σ), every ``kg`` = 200 control samples (0.1 s) from the first; in between
  the inner reference ramps linearly (``hold="linear"``): (1 − w) Θn_prev + w Θn, w =
  (phase + 1)/kg, Θn_prev = Θn at the first update;
- TV-HOSM attitude law, case 1 (r = 2; eqs. (36)-(46)) on the control-oriented model: Z = Θ −
  Θn, Ż = R(α, β) ω − Θ̇n, Ξ = a − Θ̈n with a = Ṙ ω + R J⁻¹(−ω × J ω) (J = the nominal inertia,
  Ṙ along Θ̇ = R ω; the translational and Earth-rate terms neglected), B = R J⁻¹; the
  polynomial p(t) = Z(0) φ0(τ) + Ż(0) tf φ1(τ), τ = t/tf, φ0 = 1 − 3τ² + 2τ³,
  φ1 = τ − 2τ² + τ³ (the coefficients of eq. (39) for r = 2, a00 = −3, a10 = 2, a01 = −2,
  a11 = 1, RE-DERIVED here in closed form, not read from jaxsmc), p = 0 for t ≥ tf, captured at
  the first sample (s(0) = 0); s = c0 (Z − p) + c1 (Ż − ṗ), u_s = p̈ − c0 (Ż − ṗ)/c1 −
  G sat(s/ε), M = B⁻¹(u_s − Ξ) = J R⁻¹ (u_s − Ξ) with R⁻¹ in closed form;
- Θ̇n, Θ̈n from Levant's second-order differentiator on the inner reference (λ = 1.1, 1.5, 2,
  L = L_cmd; explicit Euler over the control period with the Livne-Levant Taylor term
  z0 += τ²/2 z2), state (Θn, 0, 0) at the first sample, derivatives read before its update;
- RK4 at dt = 0.5 ms with M held over the step, its increment added to the state by compensated
  (Kahan) summation as the jaxsmc plant does (``Plant.compensated``), the control every step
  (``kc`` = 1, as the scenario; ``problem`` refuses another rate), the rectangle-rule metrics
  IAE, ISE, ITAE, ITSE and the peak |e| on the trajectory error e = (h − h*, V − V*, γ − γ*)(t)
  (the nominal at t), and a sample frozen when it leaves the valid set
  (finite, 0 ≤ h ≤ 4e5 ft, V > 0, |γ| < 90°, |φ| < 85°, |α| < 90°, |β| < 60°,
  |p|, |q|, |r| < 20 rad/s).

Read from the batch as values only: the plant parameters, the nominal inertia, the gains and the
guidance table (nominal trajectory and its TV-LQR gain schedule: offline data). Constants of a
sample (J_t, J_t⁻¹, J⁻¹, the differentiator's λ L^(1/(n−i+1))) are computed once per run, in
float64 before any cast. ``run_loop`` (per-sample Python/NumPy loop), ``run_vectorized`` (NumPy
across the samples, sample axis last) and ``run_numba`` (scalar kernel, ``prange`` over samples,
float64 or float32), as in ``reference_hsv``.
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

__all__ = ["ReentryProblem", "problem", "run_loop", "run_vectorized", "run_numba", "METRIC_KEYS"]

H_MAX = 400000.0  # ft
LAT_BOUND = math.radians(85.0)
ALPHA_BOUND = math.radians(90.0)
BETA_BOUND = math.radians(60.0)
RATE_BOUND = 20.0  # rad/s
LEVANT = (1.1, 1.5, 2.0)  # Levant's λ0, λ1, λ2 (order 2)
GUIDANCE_PERIOD = 0.1  # s (paper C: guidance at 10 Hz)

_PLANT = ("mu", "RE", "Omega", "S", "m", "rho0", "k", "CL0", "CLa", "CD0", "CDa", "CDa2")


@dataclasses.dataclass
class ReentryProblem(BatchProblem):
    """Host arrays of one batch (sample axis last): per-sample plant ``p`` (Table 1 constants,
    J_t, J_t⁻¹, ΔD amplitudes), shared nominal ``m`` (J, J⁻¹), gains ``g`` (guidance and
    TV-HOSM, per channel), the guidance table ``r`` (t0, step, x (n, 6), u (n, 2), K (n, 2, 6)),
    ``x0`` (12, N), ``dt``, ``n_steps``, ``kc`` and ``kg`` (control samples per guidance
    update)."""

    kg: int = 200


def _inv(a):
    """Inverse of a stack of 3×3 matrices with the sample axis last."""
    return np.moveaxis(np.linalg.inv(np.moveaxis(a, -1, 0)), 0, -1)


def problem(batch) -> ReentryProblem:
    """Host arrays of a batched ``rlv-case1`` Scenario with the ``tvhosm`` cascade."""
    if batch.controller.name != "tvhosm":
        raise ValueError(f"the reentry reference implements tvhosm, got {batch.controller.name!r}")
    if batch.integrator != "rk4":
        raise ValueError(f"the reentry reference integrates by RK4, got {batch.integrator!r}")
    if batch.sensor_noise is not None:
        raise ValueError("the reentry reference has no sensor noise")
    inner = batch.gains.inner
    if inner.r != 2:
        raise ValueError("the reentry reference implements TV-HOSM case 1 (r = 2)")
    sw = inner.switching
    if sw.kind != "sat" or sw.discretization != "explicit":
        raise ValueError("the reentry reference implements the explicit sat switching")
    pb = batched(batch.params)
    plant = {k: pb[k] for k in _PLANT}
    jt = pb["inertia"] + pb["dI"]
    plant.update(Jt=jt, Jti=_inv(jt), dist_amp=pb["dist_amp"])
    mj = shared(first(batch.model))["inertia"]
    model = {"J": mj, "Ji": _inv(mj)}
    g0 = shared(first(batch.gains))
    g = {k: g0[k] for k in ("k_scale", "max_dalpha", "max_dsigma", "alpha_min", "alpha_max")}
    three = lambda v: np.broadcast_to(v[..., 0], (3,))[:, None].copy()  # noqa: E731
    g.update(c0=g0["c"][:, 0], c1=g0["c"][:, 1])
    for k in ("G", "tf", "eps"):
        g[k] = three(g0[k])
    lc = three(g0["L_cmd"])
    g.update(lev2=LEVANT[2] * lc ** (1.0 / 3.0), lev1=LEVANT[1] * lc**0.5, lev0=LEVANT[0] * lc)
    kc = batch.steps_per_control
    if kc != 1:
        raise ValueError("the reentry reference runs the attitude law every step (kc = 1)")
    # jaxsmc's cascade counts the guidance period in control samples (200 at 0.5 ms)
    kg = int(round(GUIDANCE_PERIOD / batch.dt))
    return ReentryProblem(
        p=plant,
        m=model,
        g=g,
        r=shared(first(batch.ref_params)),
        x0=np.moveaxis(np.asarray(batch.x0, np.float64), 0, -1),
        dt=float(batch.dt),
        n_steps=batch.n_steps,
        kc=kc,
        kg=kg,
    )


# -- NumPy functions (leading axes the equations', optional trailing sample axis) -----------------
def _mv(m, v):
    return np.sum(m * v[None], axis=1)


def _cross(a, b):
    return np.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _translational(x, p):
    """ẋt of eqs. (1)-(6) at the 12-state x (α = x[6], σ = x[8])."""
    h, lat, V, gam, chi, alpha, sigma = x[0], x[2], x[3], x[4], x[5], x[6], x[8]
    r = p["RE"] + h
    g = (p["mu"] / r) / r
    qs = 0.5 * (p["rho0"] * np.exp(-p["k"] * h)) * V * V * p["S"]
    lift = qs * (p["CL0"] + p["CLa"] * alpha)
    drag = qs * (p["CD0"] + (p["CDa"] + p["CDa2"] * alpha) * alpha)
    sg, cg = np.sin(gam), np.cos(gam)
    sc, cc = np.sin(chi), np.cos(chi)
    sp, cp = np.sin(lat), np.cos(lat)
    ss, cs = np.sin(sigma), np.cos(sigma)
    w = p["Omega"]
    w2r = w * w * r
    m = p["m"]
    return np.stack(
        [
            V * sg,
            V * cg * sc / (r * cp),
            V * cg * cc / r,
            -drag / m - g * sg + w2r * cp * (sg * cp - cg * sp * cc),
            lift * cs / (m * V)
            + (V / r - g / V) * cg
            + 2.0 * w * cp * sc
            + w2r * cp * (cg * cp + sg * sp * cc) / V,
            lift * ss / (m * V * cg)
            + (V / r) * cg * sc * (sp / cp)
            - 2.0 * w * ((sg / cg) * cp * cc - sp)
            + w2r * sp * cp * sc / (V * cg),
        ]
    )


def _attitude_rate(x, dxt, omega_earth):
    """Θ̇ of eqs. (10)-(12) with the translational and Earth-rate terms."""
    lat, gam, chi, alpha, beta, sigma = x[2], x[4], x[5], x[6], x[7], x[8]
    P, Q, R = x[9], x[10], x[11]
    sa, ca = np.sin(alpha), np.cos(alpha)
    sb, cb = np.sin(beta), np.cos(beta)
    tb = sb / cb
    pr = P * ca + R * sa
    sg, cg = np.sin(gam), np.cos(gam)
    sc, cc = np.sin(chi), np.cos(chi)
    sp, cp = np.sin(lat), np.cos(lat)
    ss, cs = np.sin(sigma), np.cos(sigma)
    lam = dxt[1] + omega_earth
    lat_dot, gam_dot, chi_dot = dxt[2], dxt[4], dxt[5]
    w1 = -chi_dot * sg - lat_dot * sc * cg + lam * (cp * cc * cg + sp * sg)
    w2 = gam_dot - lat_dot * cc - lam * cp * sc
    w3 = chi_dot * cg - lat_dot * sc * sg + lam * (cp * cc * sg - sp * cg)
    a2 = w2 * cs + w3 * ss
    a3 = -w2 * ss + w3 * cs
    return np.stack([Q - tb * pr - a2 / cb, P * sa - R * ca + a3, pr / cb + a2 * tb - w1])


def _disturbance(t, p):
    """ΔD(t) of eq. (47)."""
    return p["dist_amp"] * (1.0 + np.sin(math.pi * t / 125.0) + np.sin(math.pi * t / 250.0))


def _dynamics(t, x, u, p):
    dxt = _translational(x, p)
    dth = _attitude_rate(x, dxt, p["Omega"])
    om = x[9:12]
    rhs = u + _disturbance(t, p) - _cross(om, _mv(p["Jt"], om))
    return np.concatenate([dxt, dth, _mv(p["Jti"], rhs)])


def _rk4(t, x, c, u, p, dt):
    """One RK4 step, its increment added by compensated summation: (x_new, c_new)."""
    h = 0.5 * dt
    k1 = _dynamics(t, x, u, p)
    k2 = _dynamics(t + h, x + h * k1, u, p)
    k3 = _dynamics(t + h, x + h * k2, u, p)
    k4 = _dynamics(t + dt, x + dt * k3, u, p)
    y = (dt / 6.0) * (k1 + 2.0 * (k2 + k3) + k4) - c
    s = x + y
    return s, (s - x) - y


def _table(t, r):
    """The nominal (x*, u*) and gain K at t: linear interpolation, clamped to the grid."""
    n = r["x"].shape[0]
    s = (t - r["t0"].reshape(())) / r["step"].reshape(())
    i = int(np.clip(np.floor(s), 0, n - 2))
    w = np.clip(s - s.dtype.type(i), 0.0, 1.0)

    def lerp(a):
        return a[i] + w * (a[i + 1] - a[i])

    return lerp(r["x"]), lerp(r["u"]), lerp(r["K"])


def _guidance(x, ref, g):
    """Θn = (α, 0, σ) of the trajectory regulation u = u* + K Δx (clipped)."""
    xn, un, K = ref
    du = g["k_scale"] * np.sum(K * (x[:6] - xn)[None], axis=1)
    da = np.clip(du[0], -g["max_dalpha"], g["max_dalpha"])
    ds = np.clip(du[1], -g["max_dsigma"], g["max_dsigma"])
    alpha = np.clip(un[0] + da, g["alpha_min"], g["alpha_max"])
    return np.stack([alpha, np.zeros_like(alpha), un[1] + ds])


def _kinematics(x):
    """(R ω, sα, cα, sβ, cβ, tβ, p cα + r sα)."""
    sa, ca = np.sin(x[6]), np.cos(x[6])
    sb, cb = np.sin(x[7]), np.cos(x[7])
    tb = sb / cb
    P, Q, R = x[9], x[10], x[11]
    pr = P * ca + R * sa
    return np.stack([Q - tb * pr, P * sa - R * ca, pr / cb]), (sa, ca, sb, cb, tb, pr)


def _affine_drift(x, rw, trig, m):
    """a = Ṙ ω + R J⁻¹(−ω × J ω) of the control-oriented model (Θ̇ = R ω, eq. (46))."""
    sa, ca, sb, cb, tb, pr = trig
    om = x[9:12]
    wd = _mv(m["Ji"], -_cross(om, _mv(m["J"], om)))
    qr = -om[0] * sa + om[2] * ca  # ∂(p cα + r sα)/∂α
    ad, bd = rw[0], rw[1]
    return np.stack(
        [
            -tb * qr * ad - pr / (cb * cb) * bd + (-ca * tb * wd[0] + wd[1] - sa * tb * wd[2]),
            pr * ad + (sa * wd[0] - ca * wd[2]),
            qr / cb * ad + pr * sb / (cb * cb) * bd + (ca * wd[0] + sa * wd[2]) / cb,
        ]
    )


def _poly(xi0, t, g):
    """p, ṗ, p̈ (r = 2) at t since the capture; 0 from tf on."""
    tf = g["tf"]
    tau = np.clip(t / tf, 0.0, 1.0)
    z0, z1 = xi0[0], xi0[1] * tf
    t2, t3 = tau * tau, tau * tau * tau
    p0 = z0 * (1.0 - 3.0 * t2 + 2.0 * t3) + z1 * (tau - 2.0 * t2 + t3)
    p1 = (z0 * (-6.0 * tau + 6.0 * t2) + z1 * (1.0 - 4.0 * tau + 3.0 * t2)) / tf
    p2 = (z0 * (-6.0 + 12.0 * tau) + z1 * (-4.0 + 6.0 * tau)) / (tf * tf)
    on = t < tf
    return np.where(on, p0, 0.0), np.where(on, p1, 0.0), np.where(on, p2, 0.0)


def _sig(s, p):
    return np.abs(s) ** p * np.sign(s)


def _attitude(x, held, st, t, m, g, dtc, first_sample):
    """M (eq. (32) with (46)) and the differentiator's state after its update. ``st``:
    ``z`` (Θn, Θ̇n, Θ̈n; 3 channels each), ``xi0`` (Z(0), Ż(0)) and ``t0``, captured at the
    first sample."""
    rw, trig = _kinematics(x)
    sa, ca, sb, cb, _, _ = trig
    if first_sample:
        z = np.stack([held, np.zeros_like(held), np.zeros_like(held)])
        st = {"z": z, "xi0": np.stack([x[6:9] - held, rw]), "t0": t}
    else:
        z = st["z"]
    zz, zd = x[6:9] - held, rw - z[1]
    xi = _affine_drift(x, rw, trig, m) - z[2]
    p0, p1, p2 = _poly(st["xi0"], t - st["t0"], g)
    c0, c1 = g["c0"], g["c1"]
    s = c0 * (zz - p0) + c1 * (zd - p1)
    u_s = p2 - c0 * (zd - p1) / c1 - g["G"] * np.clip(s / g["eps"], -1.0, 1.0)
    v = u_s - xi
    w = np.stack([sa * v[1] + ca * cb * v[2], v[0] + sb * v[2], -ca * v[1] + sa * cb * v[2]])
    moment = _mv(m["J"], w)  # J R⁻¹ (u_s − Ξ)
    # Levant's differentiator of order 2 on the held command
    v0 = -g["lev2"] * _sig(z[0] - held, 2.0 / 3.0) + z[1]
    v1 = -g["lev1"] * np.sqrt(np.abs(z[1] - v0)) * np.sign(z[1] - v0) + z[2]
    v2 = -g["lev0"] * np.sign(z[2] - v1)
    znew = np.stack([z[0] + dtc * v0 + (dtc * dtc / 2.0) * z[2], z[1] + dtc * v1, z[2] + dtc * v2])
    return moment, {"z": znew, "xi0": st["xi0"], "t0": st["t0"]}


def _cascade(j, x, ref, cs, m, g, kg, t, dtc):
    """The guidance (every kg samples) and the linear ramp of its command, then the attitude law.
    ``cs``: ``cmd``, ``prev`` (the guidance commands) and the attitude state."""
    phase = j % kg
    if phase == 0:
        new = _guidance(x, ref, g)
        prev = new if j == 0 else cs["cmd"]
        cmd = new
    else:
        cmd, prev = cs["cmd"], cs["prev"]
    w = x.dtype.type(phase + 1) / x.dtype.type(kg)
    held = (1.0 - w) * prev + w * cmd
    att = {k: cs[k] for k in ("z", "xi0", "t0")} if j else None
    moment, att = _attitude(x, held, att, t, m, g, dtc, j == 0)
    return moment, {"cmd": cmd, "prev": prev, **att}


def _error(x, ref):
    xn = ref[0]
    return np.stack([x[0] - xn[0], x[3] - xn[3], x[4] - xn[4]])


def _ok(x):
    return (
        np.all(np.isfinite(x), axis=0)
        & (x[0] >= 0.0)
        & (x[0] <= H_MAX)
        & (x[3] > 0.0)
        & (np.abs(x[4]) < 0.5 * math.pi)
        & (np.abs(x[2]) < LAT_BOUND)
        & (np.abs(x[6]) < ALPHA_BOUND)
        & (np.abs(x[7]) < BETA_BOUND)
        & np.all(np.abs(x[9:12]) < RATE_BOUND, axis=0)
    )


def _loop_one(prob: ReentryProblem) -> dict:
    p, m, g, r = prob.p, prob.m, prob.g, prob.r
    F = prob.dtype.type
    dt, dtc = F(prob.dt), F(prob.kc * prob.dt)
    x = prob.x0.copy()
    c = np.zeros_like(x)
    u = np.zeros(3, prob.dtype)
    cs = None
    acc = {k: np.zeros(3, prob.dtype) for k in METRIC_KEYS}
    fail = -1
    for k in range(prob.n_steps):
        t = F(k) * dt
        ref = _table(t, r)
        if k % prob.kc == 0:
            u, cs = _cascade(k // prob.kc, x, ref, cs, m, g, prob.kg, t, dtc)
        acc = accumulate(acc, _error(x, ref), t, dt)
        x_new, c = _rk4(t, x, c, u, p, dt)
        if not _ok(x_new):
            fail = k
            break
        x = x_new
    return {**acc, "fail_step": fail}


def run_loop(prob: ReentryProblem) -> dict:
    """Per-sample Python/NumPy loop: metrics (N, 3) and ``fail_step`` (N,)."""
    return stack_samples([_loop_one(prob.sample(i)) for i in range(prob.n)])


def run_vectorized(prob: ReentryProblem) -> dict:
    """NumPy vectorised across the samples."""
    p, m, g, r = prob.p, prob.m, prob.g, prob.r
    n, F = prob.n, prob.dtype.type
    dt, dtc = F(prob.dt), F(prob.kc * prob.dt)
    x = prob.x0.copy()
    c = np.zeros_like(x)
    u = np.zeros((3, n), prob.dtype)
    cs = None
    acc = {k: np.zeros((3, n), prob.dtype) for k in METRIC_KEYS}
    fail = np.full(n, -1)
    for k in range(prob.n_steps):
        t = F(k) * dt
        alive = fail < 0
        ref = _table(t, r)
        if k % prob.kc == 0:
            u_new, cs_new = _cascade(k // prob.kc, x, ref, cs, m, g, prob.kg, t, dtc)
            u = np.where(alive, u_new, u)
            cs = cs_new if cs is None else {c: np.where(alive, cs_new[c], cs[c]) for c in cs}
        new = accumulate(acc, _error(x, ref), t, dt)
        acc = {k2: np.where(alive, new[k2], acc[k2]) for k2 in acc}
        x_new, c_new = _rk4(t, x, c, u, p, dt)
        ok = _ok(x_new)
        fail = np.where(alive & ~ok, k, fail)
        x = np.where(alive & ok, x_new, x)
        c = np.where(alive & ok, c_new, c)
    return {**{k: v.T for k, v in acc.items()}, "fail_step": fail}


# -- Numba --------------------------------------------------------------------------------------
def _layout(n_table: int):
    """Offsets into the per-sample vector and the shared vector."""
    per = [(k, 1) for k in _PLANT] + [("Jt", 9), ("Jti", 9), ("dist_amp", 3), ("x0", 12)]
    sh = [("J", 9), ("Ji", 9)]
    sh += [(k, 1) for k in ("k_scale", "max_dalpha", "max_dsigma", "alpha_min", "alpha_max")]
    sh += [(k, 3) for k in ("c0", "c1", "G", "tf", "eps", "lev2", "lev1", "lev0")]
    sh += [("t0", 1), ("step", 1), ("x", 6 * n_table), ("u", 2 * n_table), ("K", 12 * n_table)]

    def offsets(items):
        out, o = {}, 0
        for k, size in items:
            out[k] = o
            o += size
        return out, o

    return offsets(per), offsets(sh), per, sh


def _pack(prob: ReentryProblem):
    nt = prob.r["x"].shape[0]
    per_items, sh_items = _layout(nt)[2:]
    n = prob.n
    per = np.concatenate(
        [np.reshape(prob.p[k], (size, n)) for k, size in per_items[:-1]] + [prob.x0], axis=0
    )
    src = {**prob.m, **prob.g, **prob.r}
    sh = np.concatenate([np.reshape(src[k], (size,)) for k, size in sh_items])
    return np.ascontiguousarray(per.T, prob.dtype), sh.astype(prob.dtype), nt


@functools.cache
def _numba_kernel(dtype: str = "float64", n_table: int = 1546):
    import numba as nb
    from numba import prange

    fm = {"nsz", "arcp", "contract", "afn", "reassoc"}
    F = np.dtype(dtype).type  # every literal typed: a Python float would promote float32 to 64
    njit = functools.partial(nb.njit, fastmath=fm, cache=False, error_model="numpy")
    (P, _), (S, _), _, _ = _layout(n_table)

    @nb.njit(fastmath=False, cache=False)
    def kahan(x, c, d):
        # Compensated x + d: no fast-math here, whose reassociation would fold it to x + d.
        y = d - c
        s = x + y
        return s, (s - x) - y

    MU, RE, OM, AR, MS, RHO, KA = (P[k] for k in ("mu", "RE", "Omega", "S", "m", "rho0", "k"))
    CL0, CLA, CD0, CDA, CDA2 = (P[k] for k in ("CL0", "CLa", "CD0", "CDa", "CDa2"))
    JT, JTI, DA, X0 = P["Jt"], P["Jti"], P["dist_amp"], P["x0"]
    SJ, SJI = S["J"], S["Ji"]
    KS, MDA, MDS, AMIN, AMAX = (
        S[k] for k in ("k_scale", "max_dalpha", "max_dsigma", "alpha_min", "alpha_max")
    )
    C0, C1, GG, TF, EPS = (S[k] for k in ("c0", "c1", "G", "tf", "eps"))
    LV2, LV1, LV0 = S["lev2"], S["lev1"], S["lev0"]
    T0, STEP, TX, TU, TK = S["t0"], S["step"], S["x"], S["u"], S["K"]
    zero, one, two, half = F(0.0), F(1.0), F(2.0), F(0.5)
    three, four, six, twelve = F(3.0), F(4.0), F(6.0), F(12.0)
    w125, w250, two3 = F(math.pi / 125.0), F(math.pi / 250.0), F(2.0 / 3.0)
    hmax, latb, alb, beb = F(H_MAX), F(LAT_BOUND), F(ALPHA_BOUND), F(BETA_BOUND)
    rateb, gamb = F(RATE_BOUND), F(0.5 * math.pi)

    @njit
    def deriv(t, x, u, Pv, out):
        h, lat, V, gam, chi = x[0], x[2], x[3], x[4], x[5]
        al, be, sig = x[6], x[7], x[8]
        r = Pv[RE] + h
        g = (Pv[MU] / r) / r
        qs = half * (Pv[RHO] * np.exp(-Pv[KA] * h)) * V * V * Pv[AR]
        lift = qs * (Pv[CL0] + Pv[CLA] * al)
        drag = qs * (Pv[CD0] + (Pv[CDA] + Pv[CDA2] * al) * al)
        sg, cg = np.sin(gam), np.cos(gam)
        sc, cc = np.sin(chi), np.cos(chi)
        sp, cp = np.sin(lat), np.cos(lat)
        ss, cs = np.sin(sig), np.cos(sig)
        w = Pv[OM]
        w2r = w * w * r
        m = Pv[MS]
        out[0] = V * sg
        out[1] = V * cg * sc / (r * cp)
        out[2] = V * cg * cc / r
        out[3] = -drag / m - g * sg + w2r * cp * (sg * cp - cg * sp * cc)
        out[4] = (
            lift * cs / (m * V)
            + (V / r - g / V) * cg
            + two * w * cp * sc
            + w2r * cp * (cg * cp + sg * sp * cc) / V
        )
        out[5] = (
            lift * ss / (m * V * cg)
            + (V / r) * cg * sc * (sp / cp)
            - two * w * ((sg / cg) * cp * cc - sp)
            + w2r * sp * cp * sc / (V * cg)
        )
        # attitude kinematics with the translational and Earth-rate terms
        sa, ca = np.sin(al), np.cos(al)
        sb, cb = np.sin(be), np.cos(be)
        tb = sb / cb
        pp, qq, rr = x[9], x[10], x[11]
        pr = pp * ca + rr * sa
        lam = out[1] + w
        w1 = -out[5] * sg - out[2] * sc * cg + lam * (cp * cc * cg + sp * sg)
        w2 = out[4] - out[2] * cc - lam * cp * sc
        w3 = out[5] * cg - out[2] * sc * sg + lam * (cp * cc * sg - sp * cg)
        a2 = w2 * cs + w3 * ss
        a3 = -w2 * ss + w3 * cs
        out[6] = qq - tb * pr - a2 / cb
        out[7] = pp * sa - rr * ca + a3
        out[8] = pr / cb + a2 * tb - w1
        # rotation with the true inertia and ΔD
        j0 = Pv[JT] * pp + Pv[JT + 1] * qq + Pv[JT + 2] * rr
        j1 = Pv[JT + 3] * pp + Pv[JT + 4] * qq + Pv[JT + 5] * rr
        j2 = Pv[JT + 6] * pp + Pv[JT + 7] * qq + Pv[JT + 8] * rr
        dw = one + np.sin(w125 * t) + np.sin(w250 * t)
        r0 = u[0] + Pv[DA] * dw - (qq * j2 - rr * j1)
        r1 = u[1] + Pv[DA + 1] * dw - (rr * j0 - pp * j2)
        r2 = u[2] + Pv[DA + 2] * dw - (pp * j1 - qq * j0)
        for i in range(3):
            out[9 + i] = Pv[JTI + 3 * i] * r0 + Pv[JTI + 3 * i + 1] * r1 + Pv[JTI + 3 * i + 2] * r2

    @njit
    def table(t, sh, ref):
        """ref[0:6] = x*, ref[6:8] = u*, ref[8:20] = K (row-major) at t."""
        s = (t - sh[T0]) / sh[STEP]
        fi = np.floor(s)
        i = 0 if fi < zero else (n_table - 2 if fi > F(n_table - 2) else int(fi))
        w = s - F(i)
        w = zero if w < zero else (one if w > one else w)
        for j in range(6):
            a, b = sh[TX + 6 * i + j], sh[TX + 6 * (i + 1) + j]
            ref[j] = a + w * (b - a)
        for j in range(2):
            a, b = sh[TU + 2 * i + j], sh[TU + 2 * (i + 1) + j]
            ref[6 + j] = a + w * (b - a)
        for j in range(12):
            a, b = sh[TK + 12 * i + j], sh[TK + 12 * (i + 1) + j]
            ref[8 + j] = a + w * (b - a)

    @njit
    def guidance(x, ref, sh, cmd):
        du0, du1 = zero, zero
        for j in range(6):
            dx = x[j] - ref[j]
            du0 += ref[8 + j] * dx
            du1 += ref[14 + j] * dx
        du0 *= sh[KS]
        du1 *= sh[KS]
        mda, mds = sh[MDA], sh[MDS]
        da = -mda if du0 < -mda else (mda if du0 > mda else du0)
        ds = -mds if du1 < -mds else (mds if du1 > mds else du1)
        a = ref[6] + da
        a = sh[AMIN] if a < sh[AMIN] else (sh[AMAX] if a > sh[AMAX] else a)
        cmd[0], cmd[1], cmd[2] = a, zero, ref[7] + ds

    @njit
    def sgn(v):
        return one if v > zero else (-one if v < zero else zero)

    @njit
    def attitude(x, held, z, xi0, t, sh, dtc, u):
        """u = M; z (Θn, Θ̇n, Θ̈n per channel, 3 each) advanced in place."""
        sa, ca = np.sin(x[6]), np.cos(x[6])
        sb, cb = np.sin(x[7]), np.cos(x[7])
        tb = sb / cb
        pp, qq, rr = x[9], x[10], x[11]
        pr = pp * ca + rr * sa
        qr = -pp * sa + rr * ca
        rw0, rw1, rw2 = qq - tb * pr, pp * sa - rr * ca, pr / cb
        # nominal ω̇ = J⁻¹(−ω × J ω)
        j0 = sh[SJ] * pp + sh[SJ + 1] * qq + sh[SJ + 2] * rr
        j1 = sh[SJ + 3] * pp + sh[SJ + 4] * qq + sh[SJ + 5] * rr
        j2 = sh[SJ + 6] * pp + sh[SJ + 7] * qq + sh[SJ + 8] * rr
        c0_, c1_, c2_ = -(qq * j2 - rr * j1), -(rr * j0 - pp * j2), -(pp * j1 - qq * j0)
        wd0 = sh[SJI] * c0_ + sh[SJI + 1] * c1_ + sh[SJI + 2] * c2_
        wd1 = sh[SJI + 3] * c0_ + sh[SJI + 4] * c1_ + sh[SJI + 5] * c2_
        wd2 = sh[SJI + 6] * c0_ + sh[SJI + 7] * c1_ + sh[SJI + 8] * c2_
        icb2 = one / (cb * cb)
        a0 = -tb * qr * rw0 - pr * icb2 * rw1 + (-ca * tb * wd0 + wd1 - sa * tb * wd2)
        a1 = pr * rw0 + (sa * wd0 - ca * wd2)
        a2 = qr / cb * rw0 + pr * sb * icb2 * rw1 + (ca * wd0 + sa * wd2) / cb
        rw = (rw0, rw1, rw2)
        aa = (a0, a1, a2)
        v = np.empty(3, F)
        for i in range(3):
            tf = sh[TF + i]
            tt = t - xi0[6]
            tau = tt / tf
            tau = zero if tau < zero else (one if tau > one else tau)
            z0, z1 = xi0[2 * i], xi0[2 * i + 1] * tf
            t2 = tau * tau
            t3 = t2 * tau
            if tt < tf:
                p0 = z0 * (one - three * t2 + two * t3) + z1 * (tau - two * t2 + t3)
                p1 = (z0 * (six * t2 - six * tau) + z1 * (one - four * tau + three * t2)) / tf
                p2 = (z0 * (twelve * tau - six) + z1 * (six * tau - four)) / (tf * tf)
            else:
                p0 = p1 = p2 = zero
            e0 = x[6 + i] - held[i]
            e1 = rw[i] - z[3 * i + 1]
            xi = aa[i] - z[3 * i + 2]
            c0, c1 = sh[C0 + i], sh[C1 + i]
            s = c0 * (e0 - p0) + c1 * (e1 - p1)
            sat = s / sh[EPS + i]
            sat = -one if sat < -one else (one if sat > one else sat)
            v[i] = p2 - c0 * (e1 - p1) / c1 - sh[GG + i] * sat - xi
        w0 = sa * v[1] + ca * cb * v[2]
        w1 = v[0] + sb * v[2]
        w2 = -ca * v[1] + sa * cb * v[2]
        for i in range(3):
            u[i] = sh[SJ + 3 * i] * w0 + sh[SJ + 3 * i + 1] * w1 + sh[SJ + 3 * i + 2] * w2
        # Levant's differentiator of order 2 on the held command
        for i in range(3):
            d = z[3 * i] - held[i]
            v0 = -sh[LV2 + i] * (abs(d) ** two3) * sgn(d) + z[3 * i + 1]
            d = z[3 * i + 1] - v0
            v1 = -sh[LV1 + i] * np.sqrt(abs(d)) * sgn(d) + z[3 * i + 2]
            v2 = -sh[LV0 + i] * sgn(z[3 * i + 2] - v1)
            z[3 * i] = z[3 * i] + dtc * v0 + (dtc * dtc / two) * z[3 * i + 2]
            z[3 * i + 1] = z[3 * i + 1] + dtc * v1
            z[3 * i + 2] = z[3 * i + 2] + dtc * v2

    @njit
    def ok_state(x):
        for i in range(12):
            if not np.isfinite(x[i]):
                return False
        if x[0] < zero or x[0] > hmax or x[3] <= zero or abs(x[4]) >= gamb:
            return False
        if abs(x[2]) >= latb or abs(x[6]) >= alb or abs(x[7]) >= beb:
            return False
        for i in range(9, 12):
            if abs(x[i]) >= rateb:
                return False
        return True

    @njit
    def sample(Pv, sh, n_steps, dt, kc, kg, res, fail):
        x = Pv[X0 : X0 + 12].copy()
        xs, xn, c, cn = np.empty(12, F), np.empty(12, F), np.zeros(12, F), np.empty(12, F)
        k1, k2, k3, k4 = np.empty(12, F), np.empty(12, F), np.empty(12, F), np.empty(12, F)
        ref = np.empty(20, F)
        cmd, prev, held, new = np.empty(3, F), np.empty(3, F), np.empty(3, F), np.empty(3, F)
        z = np.zeros(9, F)
        xi0 = np.zeros(7, F)  # Z(0), Ż(0) per channel, then the capture time
        u = np.zeros(3, F)
        dtc = F(kc) * dt
        fkg = F(kg)
        fail[0] = -1
        for k in range(n_steps):
            t = F(k) * dt
            table(t, sh, ref)
            if k % kc == 0:
                j = k // kc
                phase = j % kg
                if phase == 0:
                    guidance(x, ref, sh, new)
                    for i in range(3):
                        prev[i] = new[i] if j == 0 else cmd[i]
                        cmd[i] = new[i]
                w = F(phase + 1) / fkg
                for i in range(3):
                    held[i] = (one - w) * prev[i] + w * cmd[i]
                if j == 0:  # capture: Z(0), Ż(0) = R ω; differentiator at (Θn, 0, 0)
                    sa, ca = np.sin(x[6]), np.cos(x[6])
                    sb, cb = np.sin(x[7]), np.cos(x[7])
                    pr = x[9] * ca + x[11] * sa
                    rw = (x[10] - sb / cb * pr, x[9] * sa - x[11] * ca, pr / cb)
                    for i in range(3):
                        z[3 * i], z[3 * i + 1], z[3 * i + 2] = held[i], zero, zero
                        xi0[2 * i], xi0[2 * i + 1] = x[6 + i] - held[i], rw[i]
                    xi0[6] = t
                attitude(x, held, z, xi0, t, sh, dtc, u)
            for i in range(3):
                e = x[(0, 3, 4)[i]] - ref[(0, 3, 4)[i]]
                ae = abs(e)
                res[0, i] += ae * dt
                res[1, i] += e * e * dt
                res[2, i] += t * (ae * dt)
                res[3, i] += t * (e * e * dt)
                res[4, i] = max(res[4, i], ae)
            h = half * dt
            deriv(t, x, u, Pv, k1)
            for i in range(12):
                xs[i] = x[i] + h * k1[i]
            deriv(t + h, xs, u, Pv, k2)
            for i in range(12):
                xs[i] = x[i] + h * k2[i]
            deriv(t + h, xs, u, Pv, k3)
            for i in range(12):
                xs[i] = x[i] + dt * k3[i]
            deriv(t + dt, xs, u, Pv, k4)
            for i in range(12):
                xn[i], cn[i] = kahan(
                    x[i], c[i], (dt / six) * (k1[i] + two * (k2[i] + k3[i]) + k4[i])
                )
            if not ok_state(xn):
                fail[0] = k
                return
            for i in range(12):
                x[i], c[i] = xn[i], cn[i]

    @nb.njit(parallel=True, fastmath=fm, cache=False)
    def run(per, sh, n_steps, dt, kc, kg, res, fail):
        for i in prange(per.shape[0]):
            sample(per[i], sh, n_steps, dt, kc, kg, res[i], fail[i : i + 1])

    return run


def run_numba(prob: ReentryProblem) -> dict:
    """Numba ``prange`` over samples in ``prob``'s precision, float64 or float32 (raises
    ImportError without numba)."""
    per, sh, nt = _pack(prob)
    run = _numba_kernel(prob.dtype.name, nt)
    res = np.zeros((prob.n, 5, 3), prob.dtype)
    fail = np.zeros(prob.n, dtype=np.int64)
    run(per, sh, prob.n_steps, prob.dtype.type(prob.dt), prob.kc, prob.kg, res, fail)
    return {**{k: res[:, i] for i, k in enumerate(METRIC_KEYS)}, "fail_step": fail}
