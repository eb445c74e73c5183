"""Paper C offline trajectory design: maximum-cross-range reentry by direct collocation (CasADi).

    python studies/rlv_trajectory.py [--smoke] [--out DIR] [--nodes N] [--benchmark betts]
                                     [--write-package-data]

Two problems, one transcription:

- ``--benchmark betts``: J. T. Betts's maximum-cross-range Space Shuttle reentry (Practical Methods
  for Optimal Control and Estimation Using Nonlinear Programming, 2nd ed., SIAM 2010, sec. 6.1):
  non-rotating Earth, entry h = 260 000 ft, V = 25 600 ft/s, γ = −1°, ψ = 90°, TAEM h = 80 000 ft,
  V = 2 500 ft/s, γ = −5°, no heating limit, maximise the final latitude. Writes
  DIR/results.json with ``final_latitude_deg`` and ``final_time_s`` beside Betts's values.
  ``--benchmark betts-heating`` adds Betts's heating limit q ≤ 70 BTU/ft²/s.
- default (paper C, sec. 3.1): the paper's entry state (h = 260 000 ft, V = 24 061 ft/s,
  γ = −1.064°, χ = 0, latitude = longitude = 0) over the rotating Earth, the same TAEM box, path
  constraints Q̇ ≤ 200 BTU/ft²/s, q ≤ 280 lbf/ft², n ≤ 2.5, maximum cross-range. Also solves the
  Betts benchmark (a node-convergence sweep at full size). ``--write-package-data`` ships the paper
  solution as ``jaxsmc/systems/reentry/data/rlv_nominal.json`` (read by
  ``jaxsmc.systems.reentry.trajectory``).

Transcription: Hermite–Simpson (separated form) on a uniform mesh of ``--nodes`` mesh points in
normalised time τ = t/t_f ∈ [0, 1] with the free final time t_f as a decision variable; states and
controls are decision variables at the mesh points and the interval midpoints (the control is
quadratic on each interval). Scaling: h in 10⁵ ft, V in 10⁴ ft/s, angles in rad, t_f in 10³ s; the
path constraints are divided by their limits. IPOPT (MUMPS), exact Hessian, tolerance 1e-8. Initial
guess: linear interpolation of h, V, γ between the entry and TAEM values, the other states at their
entry values, α = 17°, σ = −45° (Betts's initial guess family), t_f = 2000 s.

CasADi is an optional dependency (``pip install jaxsmc[trajectory]``); the package core never
imports it.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))

ROOT = Path(__file__).resolve().parents[1]
PACKAGE_DATA = ROOT / "jaxsmc" / "systems" / "reentry" / "data" / "rlv_nominal.json"
DEG = math.pi / 180.0
G0 = 32.174  # ft/s², standard gravity (load factor n = √(L²+D²)/(m g0); Betts's w/g0)

#: Betts's published optimum (book sec. 6.1; the same numbers are quoted as the "literature values"
#: J* = 5.9587608e-1 rad, t_F* = 2.0085881e3 s for the unconstrained case and J* = 5.3451536e-1 rad,
#: t_F* = 2.1986660e3 s with q ≤ 70 BTU/ft²/s in the TrajectoLab examples,
#: github.com/ChenDavidTimothy/TrajectoLab_radau, examples/shuttle*.py).
BETTS_PUBLISHED = {
    "betts": {"final_latitude_deg": 0.59587608 / DEG, "final_time_s": 2008.5881},
    "betts-heating": {"final_latitude_deg": 0.53451536 / DEG, "final_time_s": 2198.6660},
}


@dataclass(frozen=True)
class Problem:
    """One reentry problem: vehicle data (English units), boundary conditions, limits, objective."""

    name: str
    # vehicle and planet
    mu: float = 1.4076539e16  # ft³/s²
    re: float = 20_902_900.0  # ft
    omega: float = 7.2722e-5  # rad/s
    s_ref: float = 2690.0  # ft²
    mass: float = 6309.0  # slug
    rho0: float = 0.002378  # slug/ft³
    hr: float = 1.0 / 4.20168e-5  # ft (k = 1/hr)
    # aerodynamics, α in rad
    cl: tuple = (-0.207, 1.676)
    cd: tuple = (0.0785, -0.3529, 2.04)
    # heating Q̇ = (h0 + h1 α + h2 α² + h3 α³) C ρ^N V^M, α in rad (the paper's Table 1 values)
    heat: tuple = (1.067, -1.101, 0.6988, -0.1903)
    heat_c: float = 9.289e-9
    heat_n: float = 0.5
    heat_m: float = 3.07
    # boundary conditions: x = (h ft, θ lon rad, φ lat rad, V ft/s, γ rad, χ rad from north)
    x0: tuple = (260_000.0, 0.0, 0.0, 24_061.0, -1.064 * DEG, 0.0)
    xf: tuple = (80_000.0, 2_500.0, -5.0 * DEG)  # (h, V, γ) at the TAEM interface
    # path limits (None: not imposed)
    qdot_max: float | None = 200.0  # BTU/ft²/s
    qbar_max: float | None = 280.0  # lbf/ft²
    n_max: float | None = 2.5  # g0
    # controls
    alpha_bounds: tuple = (-90.0 * DEG, 90.0 * DEG)
    sigma_bounds: tuple = (-89.0 * DEG, 1.0 * DEG)
    # objective: "latitude" (Betts) or "crossrange" (great-circle distance left of the entry plane)
    objective: str = "crossrange"
    guess: dict = field(default_factory=lambda: {"alpha": 17.0 * DEG, "sigma": -45.0 * DEG})


#: Betts's data, exactly as in his book (coefficients in degrees converted to rad here, m = w/g0).
BETTS = Problem(
    name="betts",
    omega=0.0,
    mass=203_000.0 / G0,
    hr=23_800.0,
    cl=(-0.20704, 0.029244 / DEG),
    cd=(0.07854, -0.61592e-2 / DEG, 0.621408e-3 / DEG**2),
    heat=(1.0672181, -0.19213774e-1 / DEG, 0.21286289e-3 / DEG**2, -0.10117249e-5 / DEG**3),
    heat_c=17_700.0 * 1e-4**3.07,
    x0=(260_000.0, 0.0, 0.0, 25_600.0, -1.0 * DEG, 90.0 * DEG),
    qdot_max=None,
    qbar_max=None,
    n_max=None,
    objective="latitude",
)
BETTS_HEATING = replace(BETTS, name="betts-heating", qdot_max=70.0)
PAPER = Problem(name="paper")
#: Betts's problem with paper C's rounded Table 1 data (m = 6309 slug, CL0 = −0.207, ...): how much
#: the rounding alone moves the optimum.
BETTS_TABLE1 = replace(
    PAPER,
    name="betts-table1",
    omega=0.0,
    x0=BETTS.x0,
    qdot_max=None,
    qbar_max=None,
    n_max=None,
    objective="latitude",
)
PROBLEMS = {
    "betts": BETTS,
    "betts-heating": BETTS_HEATING,
    "betts-table1": BETTS_TABLE1,
    "paper": PAPER,
}


def unit_check() -> dict:
    """Table 1's coefficients (α in rad) against Betts's (α̂ = 180 α/π in degrees): the largest
    difference of C_L, C_D and the heating polynomial over α ∈ [0°, 45°], relative to their
    largest magnitude there. Betts writes
    q_a = c0 + c1 α̂ + c2 α̂² + c3 α̂³ with α̂ in DEGREES; Table 1's h_i = c_i (180/π)^i, so with
    Table 1's h_i, α must be in rad (reading α in degrees would give q_a ≈ −1.1e4 at 40°)."""
    a = np.linspace(0.0, 45.0, 91) * DEG

    def coef(p):
        cl = p.cl[0] + p.cl[1] * a
        cd = p.cd[0] + p.cd[1] * a + p.cd[2] * a**2
        qa = sum(c * a**i for i, c in enumerate(p.heat)) * p.heat_c
        return cl, cd, qa

    out = {}
    for name, x, y in zip(("CL", "CD", "heating"), coef(PAPER), coef(BETTS), strict=True):
        out[f"{name}_max_rel_diff"] = float(np.max(np.abs(x - y)) / np.max(np.abs(y)))
    out["heating_poly_if_alpha_in_deg_at_40deg"] = float(
        sum(c * 40.0**i for i, c in enumerate(PAPER.heat))
    )
    out["mass_table1_vs_betts_w_over_g0"] = [PAPER.mass, BETTS.mass]
    return out


STATE_NAMES = ("h", "theta", "phi", "V", "gamma", "chi")
STATE_UNITS = ("ft", "rad (longitude)", "rad (latitude)", "ft/s", "rad", "rad (from north)")
SCALE = np.array([1e5, 1.0, 1.0, 1e4, 1.0, 1.0])
TF_SCALE = 1e3


def _ca():
    try:
        import casadi as ca
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise SystemExit(
            "studies/rlv_trajectory.py needs CasADi: pip install 'jaxsmc[trajectory]' "
            "(or pip install casadi)"
        ) from exc
    return ca


# --------------------------------------------------------------------------------------------------
# model (symbolic; the same expressions evaluate numbers through casadi.Function)


def aero(x, u, p: Problem, np_=None):
    """Density, dynamic pressure, lift, drag, heating rate and load factor; eqs. (13)-(15), (17)."""
    m = np_ if np_ is not None else _ca()
    h, v = x[0], x[3]
    alpha = u[0]
    rho = p.rho0 * m.exp(-h / p.hr)
    qbar = 0.5 * rho * v**2
    c_l = p.cl[0] + p.cl[1] * alpha
    c_d = p.cd[0] + p.cd[1] * alpha + p.cd[2] * alpha**2
    lift = qbar * p.s_ref * c_l
    drag = qbar * p.s_ref * c_d
    poly = p.heat[0] + p.heat[1] * alpha + p.heat[2] * alpha**2 + p.heat[3] * alpha**3
    qdot = poly * p.heat_c * rho**p.heat_n * v**p.heat_m
    nload = m.sqrt(lift**2 + drag**2) / (p.mass * G0)
    return {"rho": rho, "qbar": qbar, "lift": lift, "drag": drag, "qdot": qdot, "n": nload}


def dynamics(x, u, p: Problem, np_=None):
    """Translational equations of motion over a rotating spherical Earth (Vinh; paper C eqs. 1-6).

    x = (h, θ longitude, φ latitude, V, γ, χ heading from north, clockwise), u = (α, σ), β = 0.
    A positive bank σ turns right (χ increases). With Ω = 0 these are Betts's eqs. (6.1)-(6.6).
    """
    m = np_ if np_ is not None else _ca()
    h, _, lat, v, gam, chi = (x[i] for i in range(6))
    sigma = u[1]
    a = aero(x, u, p, np_)
    r = p.re + h
    g = p.mu / r**2
    w = p.omega
    cg, sg = m.cos(gam), m.sin(gam)
    cl_, sl = m.cos(lat), m.sin(lat)
    cc, sc = m.cos(chi), m.sin(chi)
    dh = v * sg
    dlon = v * cg * sc / (r * cl_)
    dlat = v * cg * cc / r
    dv = -a["drag"] / p.mass - g * sg + w**2 * r * cl_ * (sg * cl_ - cg * sl * cc)
    dgam = (
        a["lift"] * m.cos(sigma) / (p.mass * v)
        + (v / r - g / v) * cg
        + 2.0 * w * cl_ * sc
        + w**2 * r * cl_ * (cg * cl_ + sg * sl * cc) / v
    )
    dchi = (
        a["lift"] * m.sin(sigma) / (p.mass * v * cg)
        + v / r * cg * sc * sl / cl_
        - 2.0 * w * (m.tan(gam) * cl_ * cc - sl)
        + w**2 * r * sl * cl_ * sc / (v * cg)
    )
    return [dh, dlon, dlat, dv, dgam, dchi]


def crossrange(x, np_=None):
    """Great-circle distance (rad) to the left of the entry plane, for an entry at (0, 0) heading
    north: the entry plane is the meridian θ = 0, sin c = −cos φ sin θ."""
    m = np_ if np_ is not None else _ca()
    return m.asin(-m.cos(x[2]) * m.sin(x[1]))


def functions(p: Problem):
    """casadi.Functions of the model: f(x, u) -> ẋ and path(x, u) -> (Q̇, q, n)."""
    ca = _ca()
    x = ca.SX.sym("x", 6)
    u = ca.SX.sym("u", 2)
    f = ca.Function("f", [x, u], [ca.vertcat(*dynamics(x, u, p))])
    a = aero(x, u, p)
    path = ca.Function("path", [x, u], [ca.vertcat(a["qdot"], a["qbar"], a["n"])])
    return f, path


# --------------------------------------------------------------------------------------------------
# Hermite–Simpson transcription


def solve(p: Problem, nodes: int, verbose: bool = False, warm: dict | None = None) -> dict:
    """Solve problem p on ``nodes`` mesh points (nodes − 1 intervals, 2·nodes − 1 grid points)."""
    ca = _ca()
    n_int = nodes - 1
    m_pts = 2 * n_int + 1
    f, path = functions(p)
    z = ca.MX.sym("z", 6)
    uu = ca.MX.sym("u", 2)
    tf = ca.MX.sym("tf")
    scale = ca.DM(SCALE)
    fz = ca.Function("fz", [z, uu, tf], [tf * TF_SCALE * f(scale * z, uu) / scale])
    opti = ca.Opti()
    Z = opti.variable(6, m_pts)
    U = opti.variable(2, m_pts)
    TF = opti.variable()
    F = fz.map(m_pts)(Z, U, ca.repmat(TF, 1, m_pts))
    hk = 1.0 / n_int
    z0, zm, z1 = Z[:, 0:-1:2], Z[:, 1::2], Z[:, 2::2]
    f0, fm, f1 = F[:, 0:-1:2], F[:, 1::2], F[:, 2::2]
    opti.subject_to(zm == 0.5 * (z0 + z1) + hk / 8.0 * (f0 - f1))
    opti.subject_to(z1 == z0 + hk / 6.0 * (f0 + 4.0 * fm + f1))
    # boundary conditions
    x0 = np.asarray(p.x0) / SCALE
    opti.subject_to(Z[:, 0] == x0)
    opti.subject_to(Z[0, -1] == p.xf[0] / SCALE[0])
    opti.subject_to(Z[3, -1] == p.xf[1] / SCALE[3])
    opti.subject_to(Z[4, -1] == p.xf[2])
    # simple bounds (Betts's)
    opti.subject_to(opti.bounded(0.0, Z[0, :], 3.0))
    opti.subject_to(opti.bounded(-89.0 * DEG, Z[2, :], 89.0 * DEG))
    opti.subject_to(opti.bounded(1e-4, Z[3, :], 3.0))
    opti.subject_to(opti.bounded(-89.0 * DEG, Z[4, :], 89.0 * DEG))
    opti.subject_to(opti.bounded(p.alpha_bounds[0], U[0, :], p.alpha_bounds[1]))
    opti.subject_to(opti.bounded(p.sigma_bounds[0], U[1, :], p.sigma_bounds[1]))
    opti.subject_to(opti.bounded(0.3, TF, 5.0))
    # path constraints, scaled by their limits
    zs = ca.MX.sym("zs", 6)
    pz = ca.Function("pz", [zs, uu], [path(scale * zs, uu)])
    P = pz.map(m_pts)(Z, U)
    for i, lim in enumerate((p.qdot_max, p.qbar_max, p.n_max)):
        if lim is not None:
            opti.subject_to(P[i, :] / lim <= 1.0)
    # objective
    xf_phys = scale * Z[:, -1]
    if p.objective == "latitude":
        obj = xf_phys[2]
    elif p.objective == "crossrange":
        obj = crossrange(xf_phys)
    else:
        raise ValueError(p.objective)
    opti.minimize(-obj)
    # initial guess
    tau = np.linspace(0.0, 1.0, m_pts)
    if warm is None:
        g = np.tile(x0[:, None], (1, m_pts))
        for i, j in ((0, 0), (3, 1), (4, 2)):
            g[i] = x0[i] + (p.xf[j] / SCALE[i] - x0[i]) * tau
        opti.set_initial(Z, g)
        opti.set_initial(U[0, :], p.guess["alpha"])
        opti.set_initial(U[1, :], p.guess["sigma"])
        opti.set_initial(TF, 2.0)
    else:
        tw = np.asarray(warm["tau"])
        opti.set_initial(
            Z, np.stack([np.interp(tau, tw, warm["x"][:, i]) / SCALE[i] for i in range(6)])
        )
        opti.set_initial(U, np.stack([np.interp(tau, tw, warm["u"][:, i]) for i in range(2)]))
        opti.set_initial(TF, warm["tf"] / TF_SCALE)
    opts = {
        "ipopt.tol": 1e-8,
        "ipopt.max_iter": 3000,
        "ipopt.print_level": 5 if verbose else 0,
        "ipopt.mu_strategy": "adaptive",
        "print_time": False,
        "ipopt.sb": "yes",
    }
    opti.solver("ipopt", opts)
    t0 = time.perf_counter()
    try:
        sol = opti.solve()
        ok = True
    except RuntimeError:
        sol = opti.debug
        ok = False
    wall = time.perf_counter() - t0
    stats = opti.stats()
    zv = np.asarray(sol.value(Z)).reshape(6, m_pts)
    uv = np.asarray(sol.value(U)).reshape(2, m_pts)
    tfv = float(sol.value(TF)) * TF_SCALE
    x = (zv * SCALE[:, None]).T
    u = uv.T
    return {
        "problem": p.name,
        "nodes": nodes,
        "grid_points": m_pts,
        "tau": tau,
        "t": tau * tfv,
        "x": x,
        "u": u,
        "tf": tfv,
        "success": ok and bool(stats.get("success", False)),
        "status": str(stats.get("return_status", "unknown")),
        "iterations": int(stats.get("iter_count", -1)),
        "solve_time_s": wall,
    }


def evaluate(p: Problem, sol: dict) -> dict:
    """Final state, path maxima, the defect of an independent integration, at the solution."""
    f, path = functions(p)
    x, u = sol["x"], sol["u"]
    pv = np.asarray(path.map(x.shape[0])(x.T, u.T)).T
    xf = x[-1]
    out = {
        "final_time_s": sol["tf"],
        "final_latitude_deg": xf[2] / DEG,
        "final_longitude_deg": xf[1] / DEG,
        "final_crossrange_deg": float(crossrange(xf, np)) / DEG,
        "final_crossrange_nmi": float(crossrange(xf, np)) * p.re / 6076.12,
        "final_state": {
            "h_ft": xf[0],
            "V_ft_s": xf[3],
            "gamma_deg": xf[4] / DEG,
            "chi_deg": xf[5] / DEG,
        },
        "taem_error": {
            "h_ft": xf[0] - p.xf[0],
            "V_ft_s": xf[3] - p.xf[1],
            "gamma_deg": (xf[4] - p.xf[2]) / DEG,
        },
        "path_max": {
            "qdot_btu_ft2_s": pv[:, 0].max(),
            "qbar_psf": pv[:, 1].max(),
            "n_g": pv[:, 2].max(),
        },
        "path_limits": {"qdot_btu_ft2_s": p.qdot_max, "qbar_psf": p.qbar_max, "n_g": p.n_max},
    }
    return out


def integrate_open_loop(p: Problem, sol: dict) -> dict:
    """Integrate the model (SciPy, RK45, tight tolerances) under the collocated controls, linearly
    interpolated on the grid; an independent check of the transcription."""
    from scipy.integrate import solve_ivp

    f, _ = functions(p)
    t, u = sol["t"], sol["u"]

    def rhs(tt, xx):
        uu = [np.interp(tt, t, u[:, 0]), np.interp(tt, t, u[:, 1])]
        return np.asarray(f(xx, uu)).ravel()

    r = solve_ivp(rhs, (0.0, t[-1]), sol["x"][0], rtol=1e-10, atol=1e-8, method="DOP853")
    xe = r.y[:, -1]
    return {
        "h_ft": xe[0] - sol["x"][-1, 0],
        "V_ft_s": xe[3] - sol["x"][-1, 3],
        "gamma_deg": (xe[4] - sol["x"][-1, 4]) / DEG,
        "latitude_deg": (xe[2] - sol["x"][-1, 2]) / DEG,
        "longitude_deg": (xe[1] - sol["x"][-1, 1]) / DEG,
    }


# --------------------------------------------------------------------------------------------------
# package data


def package_record(p: Problem, sol: dict, ev: dict, command: str) -> dict:
    f, _ = functions(p)
    xdot = np.asarray(f.map(sol["x"].shape[0])(sol["x"].T, sol["u"].T)).T
    return {
        "format": "jaxsmc.rlv_nominal/1",
        "problem": (
            "paper C sec. 3.1: maximum cross-range reentry, rotating spherical Earth, "
            "exponential atmosphere, Table 1 data; entry h=260000 ft, V=24061 ft/s, "
            "gamma=-1.064 deg, chi=0 (north), lat=lon=0; TAEM h=80000 ft, V=2500 ft/s, "
            f"gamma=-5 deg; Qdot<={p.qdot_max:g} BTU/ft2/s, q<={p.qbar_max:g} lbf/ft2, "
            f"n<={p.n_max:g} (the limits 200, 280, 2.5 with a design margin)"
        ),
        "objective": "maximise the great-circle cross-range left of the entry plane, "
        "asin(-cos(phi_f) sin(theta_f))",
        "objective_value_deg": ev["final_crossrange_deg"],
        "method": (
            "Hermite-Simpson direct collocation (separated form, uniform mesh), free final "
            "time, CasADi + IPOPT (MUMPS)"
        ),
        "nodes": sol["nodes"],
        "grid_points": sol["grid_points"],
        "solver_status": sol["status"],
        "solver_success": sol["success"],
        "iterations": sol["iterations"],
        "path_max": ev["path_max"],
        "path_limits": ev["path_limits"],
        "taem_error": ev["taem_error"],
        "generator": command,
        "units": {
            "t": "s",
            **dict(zip(STATE_NAMES, STATE_UNITS, strict=True)),
            "alpha": "rad",
            "sigma": "rad",
        },
        "state_names": list(STATE_NAMES),
        "control_names": ["alpha", "sigma"],
        "conventions": (
            "theta longitude, phi latitude, chi heading from north (clockwise), sigma > 0 turns "
            "right, beta = 0; states and controls at the mesh points and interval midpoints"
        ),
        "t": sol["t"].tolist(),
        "x": sol["x"].tolist(),
        "u": sol["u"].tolist(),
        "xdot": xdot.tolist(),
    }


# --------------------------------------------------------------------------------------------------
# figures and report


def figures(out: Path, sols: dict, evs: dict, problems: dict) -> list[str]:
    from jaxsmc.reporting.plotting import new_figure, save

    files = []
    fig, axes = new_figure(2, 2, width=11, row_height=3.2, sharex=False)
    for k, (name, s) in enumerate(sols.items()):
        x, u, t = s["x"], s["u"], s["t"]
        c = f"C{k}"
        axes[0, 0].plot(x[:, 3] / 1e3, x[:, 0] / 1e3, color=c, label=name)
        axes[0, 1].plot(x[:, 1] / DEG, x[:, 2] / DEG, color=c, label=name)
        axes[1, 0].plot(t, u[:, 0] / DEG, color=c, label=f"{name} α")
        axes[1, 1].plot(t, u[:, 1] / DEG, color=c, label=f"{name} σ")
    axes[0, 0].set_xlabel("V [1000 ft/s]")
    axes[0, 0].set_ylabel("h [1000 ft]")
    axes[0, 1].set_xlabel("longitude θ [deg]")
    axes[0, 1].set_ylabel("latitude φ [deg]")
    axes[1, 0].set_xlabel("t [s]")
    axes[1, 0].set_ylabel("angle of attack α [deg]")
    axes[1, 1].set_xlabel("t [s]")
    axes[1, 1].set_ylabel("bank σ [deg]")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Reentry trajectories: altitude–velocity, ground track, controls")
    files.append(save(fig, out / "rlv_trajectory.png").name)

    fig, axes = new_figure(3, 1, width=9, row_height=2.3)
    labels = ("heating rate Q̇ [BTU/ft²/s]", "dynamic pressure q [lbf/ft²]", "load factor n [g]")
    for k, (name, s) in enumerate(sols.items()):
        _, path = functions(problems[name])
        pv = np.asarray(path.map(s["x"].shape[0])(s["x"].T, s["u"].T)).T
        lims = (problems[name].qdot_max, problems[name].qbar_max, problems[name].n_max)
        for i in range(3):
            axes[i, 0].plot(s["t"], pv[:, i], color=f"C{k}", label=name)
            if lims[i] is not None:
                axes[i, 0].axhline(lims[i], color=f"C{k}", ls="--", lw=1, label=f"{name} limit")
    for i in range(3):
        axes[i, 0].set_ylabel(labels[i])
        axes[i, 0].grid(alpha=0.3)
        axes[i, 0].legend(fontsize=7)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle("Path constraints against their limits (dashed)")
    files.append(save(fig, out / "rlv_path_constraints.png").name)
    return files


def _f(v, nd=4):
    return "—" if v is None else f"{v:.{nd}f}"


def report(out: Path, res: dict, files: list[str], smoke: bool) -> None:
    lines = [f"# Paper C: offline reentry trajectory design{' (smoke run)' if smoke else ''}", ""]
    lines += [
        "Transcription: Hermite–Simpson direct collocation (separated form, uniform mesh, free "
        "final time), CasADi + IPOPT; h in 10⁵ ft, V in 10⁴ ft/s, t_f in 10³ s; "
        "path constraints divided by their limits.",
        "",
    ]
    from _common import md_table

    rows = []
    for name in ("betts", "betts-heating", "betts-table1"):
        for r in res.get("benchmarks", {}).get(name, []):
            pub = BETTS_PUBLISHED[name.replace("-table1", "")]
            rows.append(
                [
                    name,
                    r["nodes"],
                    _f(r["final_latitude_deg"]),
                    _f(pub["final_latitude_deg"]),
                    f"{r['final_latitude_deg'] - pub['final_latitude_deg']:+.4f}",
                    _f(r["final_time_s"], 2),
                    _f(pub["final_time_s"], 2),
                    f"{r['final_time_s'] - pub['final_time_s']:+.2f}",
                    r["status"],
                    r["iterations"],
                    f"{r['solve_time_s']:.1f}",
                ]
            )
    if rows:
        lines += [
            "## Betts's maximum-cross-range shuttle reentry",
            "",
            "Published: J. T. Betts, *Practical Methods for Optimal Control and Estimation Using "
            "Nonlinear Programming*, 2nd ed., SIAM 2010, sec. 6.1 (final latitude 34.1412°, "
            "t_F = 2008.59 s without heating limit; 30.6255°, 2198.67 s with q ≤ 70 BTU/ft²/s).",
            "",
            md_table(
                [
                    "case",
                    "nodes",
                    "lat_f [°]",
                    "Betts",
                    "Δ",
                    "t_f [s]",
                    "Betts",
                    "Δ",
                    "IPOPT",
                    "iter",
                    "solve [s]",
                ],
                rows,
            ),
            "",
        ]
    u = res["unit_check"]
    lines += [
        "Units of the aerodynamic and heating data: Betts writes C_L, C_D and the heating "
        "polynomial q_a = c0 + c1 α̂ + c2 α̂² + c3 α̂³ with α̂ in degrees; Table 1's coefficients "
        "are his times (180/π)^i, i.e. for α in rad. Largest difference over "
        f"α ∈ [0°, 45°]: C_L {u['CL_max_rel_diff']:.1e}, C_D {u['CD_max_rel_diff']:.1e}, "
        f"heating {u['heating_max_rel_diff']:.1e} (relative to the largest value; Table 1's "
        "rounding); Table 1's h_i with α in "
        f"degrees would give q_a = {u['heating_poly_if_alpha_in_deg_at_40deg']:.3g} at 40°. "
        "The benchmark uses Betts's own digits (m = 203 000/32.174 slug); `betts-table1` is the "
        "same problem with Table 1's rounded values.",
        "",
    ]
    if "paper" in res:
        r = res["paper"]
        fs, te = r["final_state"], r["taem_error"]
        lines += [
            "## Paper C problem (rotating Earth, path constraints)",
            "",
            f"{r['nodes']} mesh points ({r['grid_points']} grid points), IPOPT {r['status']} in "
            f"{r['iterations']} iterations, {r['solve_time_s']:.1f} s. Final time "
            f"{r['final_time_s']:.2f} s; cross-range {r['final_crossrange_deg']:.3f}° "
            f"({r['final_crossrange_nmi']:.0f} nmi) left of the entry plane; final latitude "
            f"{r['final_latitude_deg']:.3f}°, longitude {r['final_longitude_deg']:.3f}°.",
            "",
            md_table(
                ["TAEM", "target", "reached", "error"],
                [
                    ["h [ft]", 80000.0, f"{fs['h_ft']:.2f}", f"{te['h_ft']:.2e}"],
                    ["V [ft/s]", 2500.0, f"{fs['V_ft_s']:.3f}", f"{te['V_ft_s']:.2e}"],
                    ["γ [°]", -5.0, f"{fs['gamma_deg']:.4f}", f"{te['gamma_deg']:.2e}"],
                ],
            ),
            "",
            md_table(
                ["path constraint", "max on the grid", "limit"],
                [
                    ["Q̇ [BTU/ft²/s]", f"{r['path_max']['qdot_btu_ft2_s']:.3f}", 200],
                    ["q [lbf/ft²]", f"{r['path_max']['qbar_psf']:.3f}", 280],
                    ["n [g]", f"{r['path_max']['n_g']:.4f}", 2.5],
                ],
            ),
            "",
            "Independent check, SciPy DOP853 (rtol 1e-10) under the collocated α(t), σ(t) "
            "(linear interpolation on the grid), end state minus collocated end state: "
            + ", ".join(f"{k} {v:+.3g}" for k, v in r["open_loop_defect"].items())
            + ".",
            "",
            f"Largest control rates on the grid: α̇ {r['max_alpha_rate_deg_s']:.3f} °/s, "
            f"σ̇ {r['max_sigma_rate_deg_s']:.3f} °/s (no rate limit is imposed, as in Betts).",
            "",
            "Objective: paper C prints J = θ(t_f) and calls it the final latitude of a maximum-"
            "cross-range entry, but its entry heading is χ = 0 (north) and its text calls θ the "
            "longitude. Taken as the geometric analogue of Betts's problem: maximise the great-"
            "circle cross-range to the left of the entry plane (the meridian θ = 0), "
            "asin(−cos φ_f sin θ_f), with Betts's bank range σ ∈ [−89°, 1°] (left turns; the "
            "paper's 6-DOF initial bank is −57°).",
            "",
        ]
    lines += [f"![{f}]({f})" for f in files] + [""]
    (out / "report.md").write_text("\n".join(lines))


# --------------------------------------------------------------------------------------------------


def _summary(p: Problem, sol: dict) -> dict:
    ev = evaluate(p, sol)
    rates = np.abs(np.diff(sol["u"], axis=0) / np.diff(sol["t"])[:, None]).max(axis=0) / DEG
    return {
        "max_alpha_rate_deg_s": rates[0],
        "max_sigma_rate_deg_s": rates[1],
        "nodes": sol["nodes"],
        "grid_points": sol["grid_points"],
        "status": sol["status"],
        "success": sol["success"],
        "iterations": sol["iterations"],
        "solve_time_s": sol["solve_time_s"],
        **ev,
    }


#: The fewest mesh points accepted (--smoke solves on 41; on 2 the paper problem is infeasible).
MIN_NODES = 11


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--smoke", action="store_true", help="small meshes, runs in seconds")
    ap.add_argument(
        "--out",
        default=None,
        help="output folder (default out/rlv_trajectory; out/rlv_trajectory-smoke with --smoke)",
    )
    ap.add_argument("--benchmark", choices=("betts", "betts-heating"), default=None)
    ap.add_argument("--nodes", type=int, default=None, help="mesh points (default by problem)")
    ap.add_argument("--write-package-data", action="store_true", help=f"write {PACKAGE_DATA}")
    ap.add_argument(
        "--margin",
        type=float,
        default=0.0,
        help="design margin of the paper problem: its path limits × (1 − MARGIN) (default 0; "
        "the shipped nominal uses 0.05, so the closed loop has room to deviate)",
    )
    ap.add_argument("--verbose", action="store_true", help="IPOPT iteration log")
    args = ap.parse_args(argv)
    # every option checked before the first solve
    if args.write_package_data and (args.smoke or args.benchmark):
        raise ValueError(
            "--write-package-data writes the shipped nominal: it takes the full paper solve, "
            "not --smoke or --benchmark"
        )
    if args.benchmark is not None and args.margin:
        raise ValueError("--margin applies to the paper problem, not to --benchmark")
    if not 0.0 <= args.margin < 0.5:
        raise ValueError(f"--margin must be in [0, 0.5), got {args.margin}")
    if args.nodes is not None and args.nodes < MIN_NODES:
        raise ValueError(f"--nodes must be at least {MIN_NODES}, got {args.nodes}")
    from _common import out_folder, write_json

    out = out_folder(args.out, "out/rlv_trajectory", args.smoke)

    res: dict = {
        "smoke": args.smoke,
        "method": "hermite-simpson",
        "unit_check": unit_check(),
        "benchmarks": {},
    }
    sols, probs = {}, {}
    if args.benchmark is not None:
        names = [args.benchmark]
        sweep = [args.nodes or (41 if args.smoke else 101)]
    else:
        names = ["betts"] if args.smoke else ["betts", "betts-heating", "betts-table1"]
        sweep = [args.nodes or 41] if args.smoke else [26, 51, 101, 201]
    for name in names:
        p = PROBLEMS[name]
        res["benchmarks"][name] = []
        for nodes in sweep:
            sol = solve(p, nodes, verbose=args.verbose)
            s = _summary(p, sol)
            res["benchmarks"][name].append(s)
            print(
                f"{name:14s} nodes={nodes:4d} lat_f={s['final_latitude_deg']:.4f} deg "
                f"t_f={s['final_time_s']:.2f} s  {s['status']} it={s['iterations']} "
                f"{s['solve_time_s']:.1f} s",
                flush=True,
            )
        if name != "betts-table1":
            sols[name], probs[name] = sol, p
    if args.benchmark is not None:
        s = res["benchmarks"][args.benchmark][-1]
        pub = BETTS_PUBLISHED[args.benchmark]
        res.update(
            {
                "benchmark": args.benchmark,
                "final_latitude_deg": s["final_latitude_deg"],
                "final_time_s": s["final_time_s"],
                "nodes": s["nodes"],
                "solver_status": s["status"],
                "solver_success": s["success"],
                "iterations": s["iterations"],
                "solve_time_s": s["solve_time_s"],
                "betts_published": pub,
                "betts_reference": (
                    "J. T. Betts, Practical Methods for Optimal Control and Estimation Using "
                    "Nonlinear Programming, 2nd ed., SIAM 2010, sec. 6.1"
                ),
            }
        )
    else:
        k = 1.0 - args.margin
        p = replace(PAPER, qdot_max=k * PAPER.qdot_max, qbar_max=k * PAPER.qbar_max,
                    n_max=k * PAPER.n_max)  # fmt: skip
        nodes = args.nodes or (41 if args.smoke else 101)
        sol = solve(p, nodes, verbose=args.verbose)
        s = _summary(p, sol)
        s["open_loop_defect"] = integrate_open_loop(p, sol)
        res["paper"] = s
        sols["paper"], probs["paper"] = sol, p
        print(
            f"paper          nodes={nodes:4d} crossrange={s['final_crossrange_deg']:.4f} deg "
            f"t_f={s['final_time_s']:.2f} s  {s['status']} it={s['iterations']} "
            f"{s['solve_time_s']:.1f} s; path max {s['path_max']}",
            flush=True,
        )
        if args.write_package_data:
            cmd = (
                "python studies/rlv_trajectory.py --write-package-data"
                + (f" --nodes {args.nodes}" if args.nodes else "")
                + (f" --margin {args.margin:g}" if args.margin else "")
            )
            PACKAGE_DATA.parent.mkdir(parents=True, exist_ok=True)
            rec = package_record(p, sol, _summary(p, sol), cmd)
            rec["design_margin"] = args.margin
            PACKAGE_DATA.write_text(json.dumps(rec))
            print(f"wrote {PACKAGE_DATA}")
    files = figures(out, sols, {}, probs)
    write_json(out / "results.json", res)
    report(out, res, files, args.smoke)
    print(f"report: {out / 'report.md'}")


if __name__ == "__main__":
    from _common import command

    command(main)
