"""Paper C's 6-DOF reentry plant (jaxsmc/systems/reentry/plant.py) against independent references:
Newton's law in Cartesian Earth-fixed axes, direction-cosine matrices, the paper's scalar
eqs. (7)-(9), Betts' per-degree Shuttle data, SciPy's DOP853, conservation laws and SI factors."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from jaxsmc.sim.integrators import rk4
from jaxsmc.systems.reentry import plant as rv

DEG = math.pi / 180.0


def _rk4_scan(f, x0, u, p, dt, n, t0=0.0):
    """n fixed RK4 steps of f(t, x, u, p) (jaxsmc's integrator), returns the states (n + 1, ...)."""

    def step(carry, k):
        x = carry
        t = t0 + k * dt
        xn = rk4(f, t, x, u, p, dt)
        return xn, xn

    _, xs = jax.lax.scan(step, x0, jnp.arange(n, dtype=x0.dtype))
    return jnp.concatenate([x0[None], xs])


def _random_states(rng, n):
    """Full states spread over the reentry envelope (rad, ft, ft/s, rad/s)."""
    x = np.empty((n, 12))
    x[:, 0] = rng.uniform(80e3, 300e3, n)
    x[:, 1] = rng.uniform(-1.0, 1.0, n)
    x[:, 2] = rng.uniform(-1.0, 1.0, n)
    x[:, 3] = rng.uniform(3e3, 25e3, n)
    x[:, 4] = rng.uniform(-0.3, 0.3, n)
    x[:, 5] = rng.uniform(-3.0, 3.0, n)
    x[:, 6] = rng.uniform(-0.2, 0.7, n)
    x[:, 7] = rng.uniform(-0.4, 0.4, n)
    x[:, 8] = rng.uniform(-1.5, 1.5, n)
    x[:, 9:] = rng.uniform(-0.5, 0.5, (n, 3))
    return x


# -- independent frame algebra -------------------------------------------------------------------
def _r1(a):
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def _r2(a):
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def _r3(a):
    c, s = jnp.cos(a), jnp.sin(a)
    return jnp.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _c_ned_ecef(lon, lat):
    sl, cl, sp, cp = jnp.sin(lon), jnp.cos(lon), jnp.sin(lat), jnp.cos(lat)
    return jnp.array([[-sp * cl, -sp * sl, cp], [-sl, cl, 0.0], [-cp * cl, -cp * sl, -sp]])


def _cartesian(xt, p):
    """(r, v) in Earth-fixed axes from (h, lon, lat, V, γ, χ), V relative to the Earth."""
    h, lon, lat, V, gam, chi = xt
    r = p.RE + h
    pos = r * jnp.array([jnp.cos(lat) * jnp.cos(lon), jnp.cos(lat) * jnp.sin(lon), jnp.sin(lat)])
    v_ned = V * jnp.array([jnp.cos(gam) * jnp.cos(chi), jnp.cos(gam) * jnp.sin(chi), -jnp.sin(gam)])
    return pos, _c_ned_ecef(lon, lat).T @ v_ned


def _newton_acceleration(xt, alpha, sigma, p):
    """Earth-fixed acceleration: gravity + lift + drag − Coriolis − centripetal, with lift along
    −z of the wind frame W = R1(σ) R2(γ) R3(χ) NED and drag along −V (Table 1's data,
    recomputed)."""
    h, lon, lat, V, gam, chi = xt
    pos, vel = _cartesian(xt, p)
    rho = p.rho0 * jnp.exp(-p.k * h)
    qs = 0.5 * rho * V**2 * p.S
    lift = qs * (p.CL0 + p.CLa * alpha)
    drag = qs * (p.CD0 + p.CDa * alpha + p.CDa2 * alpha**2)
    c_we = _r1(sigma) @ _r2(gam) @ _r3(chi) @ _c_ned_ecef(lon, lat)  # ECEF -> wind
    lift_dir = c_we.T @ jnp.array([0.0, 0.0, -1.0])
    drag_dir = -vel / jnp.linalg.norm(vel)
    w = jnp.array([0.0, 0.0, p.Omega])
    r = jnp.linalg.norm(pos)
    return (
        -p.mu * pos / r**3
        + (lift * lift_dir + drag * drag_dir) / p.m
        - 2.0 * jnp.cross(w, vel)
        - jnp.cross(w, jnp.cross(w, pos))
    )


def test_translational_matches_newton_in_earth_fixed_axes():
    """Eqs. (1)-(6) (Vinh) = Newton's law over a rotating Earth, mapped to Cartesian axes: the
    time derivative of (r, v)(xt) along ẋt equals (v, a). Also with a 30× Earth rate, so the
    Coriolis and centripetal terms are well above rounding."""
    rng = np.random.default_rng(1)
    with jax.enable_x64(True):
        xs = _random_states(rng, 16)

        def check(x, p):
            xt = x[:6]
            dxt = rv.translational(xt, x[6], x[8], p)
            (pos, vel), (dpos, dvel) = jax.jvp(lambda y: _cartesian(y, p), (xt,), (dxt,))
            return pos, vel, dpos, dvel, _newton_acceleration(xt, x[6], x[8], p)

        check = jax.jit(jax.vmap(check, in_axes=(0, None)))
        for omega in (rv.OMEGA, 30.0 * rv.OMEGA):
            pos, vel, dpos, dvel, acc = check(jnp.asarray(xs), rv.Params(Omega=omega))
            np.testing.assert_allclose(dpos, vel, rtol=0, atol=1e-9 * 25e3)
            np.testing.assert_allclose(dvel, acc, rtol=0, atol=1e-10 * 40.0)
            assert float(jnp.max(jnp.abs(acc))) > 1.0  # not vacuous


def test_kinematics_match_direction_cosines():
    """Eqs. (10)-(12): with Θ̇ from the model, the body DCM C_BI(x, t) = C_BW C_WV C_VL C_LE C_EI
    (rotation chain R2(α)R3(−β) · R1(σ) · R2(γ)R3(χ) · NED(θ, φ) · R3(Ωt)) rotates at exactly the
    state's (p, q, r): −Ċ Cᵀ = [ω×]."""
    rng = np.random.default_rng(2)
    with jax.enable_x64(True):
        xs = _random_states(rng, 16)
        p = rv.Params(Omega=30.0 * rv.OMEGA)

        def dcm(x, t):
            lon, lat, gam, chi, al, be, si = x[1], x[2], x[4], x[5], x[6], x[7], x[8]
            c = _r2(al) @ _r3(-be) @ _r1(si) @ _r2(gam) @ _r3(chi) @ _c_ned_ecef(lon, lat)
            return c @ _r3(p.Omega * t)

        def omega_of(x):
            xdot = rv.dynamics(0.3, x, jnp.zeros(3), p)
            c, cdot = jax.jvp(dcm, (x, 0.3), (xdot, 1.0))
            s = -cdot @ c.T
            return jnp.array([s[2, 1], s[0, 2], s[1, 0]]), s + s.T

        w, sym = jax.jit(jax.vmap(omega_of))(jnp.asarray(xs))
        np.testing.assert_allclose(w, xs[:, 9:], rtol=0, atol=1e-12)
        assert float(jnp.max(jnp.abs(sym))) < 1e-12
        # R(α, β) is ∂Θ̇/∂ω
        x = jnp.asarray(xs[0])
        jac = jax.jit(jax.jacfwd(lambda om: rv.attitude_rate(x.at[9:].set(om), p)))(x[9:])
        np.testing.assert_allclose(jac, rv.kinematics_matrix(x[6], x[7]), atol=1e-14)
        np.testing.assert_allclose(jnp.linalg.det(jac), -1.0 / jnp.cos(x[7]), rtol=1e-12)


def test_rotational_matches_paper_eqs_7_to_9_and_uses_true_inertia():
    """ω̇ = J_t⁻¹(M + ΔD − ω × J_t ω) equals the paper's scalar eqs. (7)-(9) for a tensor with Ixz
    (J[0, 2] = −Ixz) at J_t = J + ΔJ; ΔD of eq. (47)."""
    with jax.enable_x64(True):
        ixx, iyy, izz, ixz = 1.9e6, 2.6e7, 2.8e7, 3.0e5
        J = jnp.array([[ixx, 0.0, -ixz], [0.0, iyy, 0.0], [-ixz, 0.0, izz]])
        p = rv.Params().with_inertia(J / 1.1, dI_fraction=0.1)  # truth = J
        om = jnp.array([0.3, -0.2, 0.5])
        M = jnp.array([2e5, -1e6, 4e5])
        t = 37.0
        dD = 1e6 * (1.0 + math.sin(math.pi * t / 125.0) + math.sin(math.pi * t / 250.0))
        Mx, My, Mz = float(M[0]) + dD, float(M[1]) + dD, float(M[2]) + dD
        P, Q, R = 0.3, -0.2, 0.5
        G = ixx * izz - ixz**2
        pd = (
            ((iyy - izz) * izz - ixz**2) / G * Q * R
            + izz * Mx / G
            + ixz * Mz / G
            + (ixx - iyy + izz) * ixz / G * P * Q
        )
        qd = My / iyy + ixz / iyy * (R**2 - P**2) + (izz - ixx) / iyy * P * R
        rd = (
            ((ixx - iyy) * ixx + ixz**2) / G * P * Q
            + ixz * Mx / G
            + ixx * Mz / G
            + (iyy - ixx - izz) * ixz / G * Q * R
        )
        got = rv.rotational(t, om, M, p)
        np.testing.assert_allclose(got, [pd, qd, rd], rtol=1e-12)
        np.testing.assert_allclose(rv.disturbance(t, p), [dD] * 3, rtol=1e-14)
        np.testing.assert_allclose(rv.true_inertia(p), J, rtol=1e-14)


def test_dynamics_rk4_matches_solve_ivp_dop853():
    """The 12-state model (moments and ΔD on): jaxsmc's RK4 at dt = 5 ms against SciPy DOP853
    (rtol 1e-12) calling the same JAX function in float64, 20 s from the paper's initial state;
    the float32 RK4 rollout stays within 1e-4 relative of it. And 600 s of translational motion
    at fixed (α, σ), RK4 at dt = 0.5 s against DOP853."""
    with jax.enable_x64(True):
        p = rv.Params(dist_amp=jnp.array([3e3, 3e4, 1e4]))
        x0 = jnp.asarray(rv.X0).at[9:].set(jnp.array([0.01, -0.005, 0.02]))
        M = jnp.array([-2e4, 5e4, -1e4])
        f = jax.jit(lambda t, x: rv.dynamics(t, x, M, p))
        sol = solve_ivp(
            lambda t, x: np.asarray(f(t, jnp.asarray(x))),
            (0.0, 20.0),
            np.asarray(x0),
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
        )
        assert sol.success
        ref = sol.y[:, -1]
        xs = jax.jit(lambda x: _rk4_scan(rv.dynamics, x, M, p, 0.005, 4000))(x0)
        scale = np.maximum(np.abs(ref), np.array([1e3, 1e-3, 1e-3, 1e2] + [1e-3] * 8))
        err64 = np.max(np.abs(np.asarray(xs[-1]) - ref) / scale)
        assert err64 < 1e-9, err64
        assert np.abs(ref[6:9] - np.asarray(x0[6:9])).max() > 0.05  # the attitude moved

        # translational, 600 s
        al, si = 0.3, -0.8
        g = jax.jit(lambda t, x: rv.translational(x, al, si, p))
        sol_t = solve_ivp(
            lambda t, x: np.asarray(g(t, jnp.asarray(x))),
            (0.0, 600.0),
            rv.X0[:6],
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
        )
        ft = lambda t, x, u, pp: rv.translational(x, al, si, pp)
        xts = jax.jit(lambda x: _rk4_scan(ft, x, None, p, 0.5, 1200))(jnp.asarray(rv.X0[:6]))
        ref_t = sol_t.y[:, -1]
        err_t = np.max(np.abs(np.asarray(xts[-1]) - ref_t) / np.maximum(np.abs(ref_t), 1e-3))
        assert err_t < 1e-8, err_t
        assert ref_t[0] < 0.9 * rv.X0[0] and abs(ref_t[2]) > 1e-3  # descended and turned
    # float32 rollout of the full model against the float64 reference
    p32 = rv.Params(dist_amp=jnp.array([3e3, 3e4, 1e4]))
    x32 = jnp.asarray(np.asarray(x0), jnp.float32)
    xs32 = jax.jit(lambda x: _rk4_scan(rv.dynamics, x, M.astype(jnp.float32), p32, 0.005, 4000))(
        x32
    )
    assert xs32.dtype == jnp.float32
    err32 = np.max(np.abs(np.asarray(xs32[-1], dtype=float) - ref) / scale)
    assert err32 < 1e-4, err32


def _energy_momentum(xt, p):
    pos, vel = _cartesian(xt, p)
    e = 0.5 * jnp.dot(vel, vel) - p.mu / jnp.linalg.norm(pos)
    return e, jnp.cross(pos, vel)


def test_vacuum_nonrotating_conserves_energy_and_angular_momentum():
    """ρ0 = 0, Ω = 0: V²/2 − μ/r and r × v are conserved along an inclined elliptic orbit (RK4,
    dt = 1 s, 3000 s, float64)."""
    with jax.enable_x64(True):
        p = rv.Params(rho0=0.0, Omega=0.0)
        xt0 = jnp.array([300e3, 0.2, 0.1, 26500.0, 2.0 * DEG, 40.0 * DEG])
        f = lambda t, x, u, pp: rv.translational(x, 0.3, 0.5, pp)
        xs = jax.jit(lambda x: _rk4_scan(f, x, None, p, 1.0, 3000))(xt0)
        e, hvec = jax.jit(jax.vmap(lambda x: _energy_momentum(x, p)))(xs)
        assert float(jnp.min(xs[:, 0])) > 100e3  # stayed in orbit
        assert float(jnp.ptp(xs[:, 0])) > 1e5  # and the orbit is eccentric
        assert float(jnp.max(jnp.abs(e / e[0] - 1.0))) < 1e-10
        dh = jnp.max(jnp.linalg.norm(hvec - hvec[:1], axis=1)) / jnp.linalg.norm(hvec[0])
        assert float(dh) < 1e-10


def test_torque_free_rigid_body_conserves_energy_and_momentum():
    """M = 0, ΔD = 0: ½ωᵀJ_tω and |J_t ω| are conserved (tensor with products of inertia, RK4,
    dt = 10 ms, 40 s)."""
    with jax.enable_x64(True):
        J = jnp.array([[2.0e6, 4.0e4, -3.0e5], [4.0e4, 2.6e7, 1.0e5], [-3.0e5, 1.0e5, 2.8e7]])
        p = rv.Params(dist_amp=jnp.zeros(3)).with_inertia(J)
        f = lambda t, w, u, pp: rv.rotational(t, w, u, pp)
        ws = jax.jit(lambda w: _rk4_scan(f, w, jnp.zeros(3), p, 0.01, 4000))(
            jnp.array([0.4, -0.3, 0.6])
        )
        Jt = rv.true_inertia(p)
        ke = 0.5 * jnp.einsum("ti,ij,tj->t", ws, Jt, ws)
        hm = jnp.linalg.norm(ws @ Jt.T, axis=1)
        assert float(jnp.max(jnp.abs(ke / ke[0] - 1.0))) < 1e-10
        assert float(jnp.max(jnp.abs(hm / hm[0] - 1.0))) < 1e-10
        assert float(jnp.max(jnp.abs(ws[:, 1] - ws[0, 1]))) > 0.01  # it does tumble


def test_circular_orbits_stay_circular():
    """Ω = 0, ρ0 = 0: at V = √(μ/r), γ = 0 an inclined orbit keeps h, V, γ and closes after one
    period. Ω ≠ 0: an eastward equatorial orbit at V = √(μ/r) − Ω r (relative) is an equilibrium of
    h, V, γ, χ."""
    with jax.enable_x64(True):
        p = rv.Params(rho0=0.0, Omega=0.0)
        h0 = 400000.0
        r = p.RE + h0
        vc = math.sqrt(p.mu / r)
        period = 2.0 * math.pi * r / vc
        n = 2000
        xt0 = jnp.array([h0, 0.0, 0.0, vc, 0.0, 30.0 * DEG])
        f = lambda t, x, u, pp: rv.translational(x, 0.2, 0.0, pp)
        xs = jax.jit(lambda x: _rk4_scan(f, x, None, p, period / n, n))(xt0)
        assert float(jnp.max(jnp.abs(xs[:, 0] - h0))) < 1e-3  # ft
        assert float(jnp.max(jnp.abs(xs[:, 3] / vc - 1.0))) < 1e-10
        assert float(jnp.max(jnp.abs(xs[:, 4]))) < 1e-10
        assert float(jnp.max(jnp.abs(xs[:, 2]))) > 59.0 * DEG  # inclination 60°
        end = xs[-1]
        lon = float(jnp.mod(end[1] + math.pi, 2.0 * math.pi) - math.pi)
        assert abs(lon) < 1e-9 and abs(float(end[2])) < 1e-9
        assert abs(float(end[5]) - 30.0 * DEG) < 1e-8

        pr = rv.Params(rho0=0.0)
        xe = jnp.array([h0, 0.3, 0.0, vc - pr.Omega * r, 0.0, 90.0 * DEG])
        d = rv.translational(xe, 0.2, 0.0, pr)
        np.testing.assert_allclose(np.asarray(d)[[0, 2, 3, 4, 5]], 0.0, atol=1e-12)
        np.testing.assert_allclose(float(d[1]), vc / r - pr.Omega, rtol=1e-12)


def test_attitude_affine_matches_finite_differences_of_full_dynamics():
    """Θ̈ = a + B M of the nominal model equals the second time difference of Θ along the full
    12-state model (RK4 substeps, ΔJ = 0, ΔD = 0), for several moments; the coupling terms matter
    (the control-oriented model differs)."""
    with jax.enable_x64(True):
        p = rv.Params(dI=jnp.zeros((3, 3)), dist_amp=jnp.zeros(3)).with_inertia(
            rv.INERTIA_GUESS, 0.0
        )
        x0 = jnp.asarray(rv.X0).at[9:].set(jnp.array([0.02, -0.01, 0.03]))
        a, B = jax.jit(rv.attitude_affine)(x0, p)
        a0, B0 = rv.attitude_affine(x0, p, coupling=False)
        np.testing.assert_allclose(B, B0, rtol=1e-14)
        assert float(jnp.max(jnp.abs(a - a0))) > 1e-5
        rng = np.random.default_rng(3)
        Ms = np.concatenate([np.zeros((1, 3)), rng.uniform(-2e6, 2e6, (3, 3))])
        sub = 10

        @jax.jit
        def second_difference(M, delta):
            ends = jax.vmap(lambda d: _rk4_scan(rv.dynamics, x0, M, p, d / sub, sub)[-1])(
                jnp.stack([delta, -delta])
            )
            return (ends[0, 6:9] - 2.0 * x0[6:9] + ends[1, 6:9]) / delta**2

        for M in Ms:
            M = jnp.asarray(M)
            # Richardson: the O(δ²) truncation of the central difference cancels
            d1, d2 = second_difference(M, 4e-3), second_difference(M, 2e-3)
            fd = np.asarray((4.0 * d2 - d1) / 3.0)
            model = np.asarray(a + B @ M)
            scale = np.abs(model).max()
            np.testing.assert_allclose(fd, model, rtol=0, atol=1e-7 * scale + 1e-11)


def test_heating_polynomial_is_betts_in_degrees_and_path_outputs():
    """Table 1's h0..h3, C (α in rad) reproduce Betts' per-degree Shuttle heating
    q = (c0 + c1 α̂ + c2 α̂² + c3 α̂³) · 17700 √ρ (1e-4 V)^3.07 (α̂ in deg) within Table 1's
    rounding, and C_L, C_D Betts' per-degree aerodynamics; reading α in degrees would be off by
    orders of magnitude. q, n by their definitions."""
    with jax.enable_x64(True):
        p = rv.Params()
        al_deg = np.linspace(0.0, 45.0, 10)
        al = al_deg * DEG
        h, V = 200e3, 20e3
        rho = 0.002378 * math.exp(-h / 23800.0)
        betts_qa = 1.0672181 - 0.19213774e-1 * al_deg + 0.21286289e-3 * al_deg**2
        betts_qa = betts_qa - 0.10117249e-5 * al_deg**3
        betts = betts_qa * 17700.0 * math.sqrt(rho) * (1e-4 * V) ** 3.07
        got = np.asarray(rv.heating_rate(h, V, jnp.asarray(al), p))
        np.testing.assert_allclose(got, betts, rtol=2e-3)
        wrong = np.asarray(rv.heating_rate(h, V, jnp.asarray(al_deg), p))
        assert np.max(np.abs(wrong / betts)) > 100.0
        cl, cd = rv.aero_coefficients(jnp.asarray(al), p)
        np.testing.assert_allclose(cl, -0.20704 + 0.029244 * al_deg, atol=2e-3)
        betts_cd = 0.07854 - 0.61592e-2 * al_deg + 0.621408e-3 * al_deg**2
        np.testing.assert_allclose(cd, betts_cd, rtol=2e-3)
        x = jnp.asarray(rv.X0)
        out = rv.path(x, p)
        rho0 = 0.002378 * math.exp(-4.20168e-5 * 260e3)
        q = 0.5 * rho0 * 24061.0**2
        np.testing.assert_allclose(out["dynamic_pressure"], q, rtol=1e-12)
        clx, cdx = -0.207 + 1.676 * x[6], 0.0785 - 0.3529 * x[6] + 2.04 * x[6] ** 2
        n = q * 2690.0 * math.hypot(clx, cdx) / (6309.0 * 32.174049)
        np.testing.assert_allclose(out["load_factor"], n, rtol=1e-12)
        assert set(out) == set(rv.PATH_NAMES) == set(rv.PATH_LIMITS)


def test_si_conversions():
    ft, slug, btu, psf, ftlbf = 0.3048, 14.593903, 11.356538e3, 47.880259, 1.3558179
    assert rv.to_si("h", 1.0) == (pytest.approx(ft, rel=1e-15), "m")
    assert rv.to_si("V", 2.0)[0] == pytest.approx(2 * ft, rel=1e-15)
    assert rv.to_si("mass", 1.0) == (pytest.approx(slug, rel=1e-7), "kg")
    # NIST SP 811: 1 Btu_IT/(ft² s) = 1.135 653e4 W/m²; the brief's 11.356538 kW/m² agrees to 1e-6
    assert rv.to_si("heating_rate", 1.0) == (pytest.approx(btu, rel=2e-6), "W/m^2")
    assert rv.to_si("heating_rate", 1.0)[0] == pytest.approx(1.135653e4, rel=1e-6)
    assert rv.to_si("dynamic_pressure", 1.0) == (pytest.approx(psf, rel=1e-8), "Pa")
    for m in rv.INPUT_NAMES:
        assert rv.to_si(m, 1.0) == (pytest.approx(ftlbf, rel=1e-7), "N*m")
    assert rv.to_si("inertia", 1.0)[0] == pytest.approx(slug * ft**2, rel=1e-7)
    assert rv.to_si("density", 1.0)[0] == pytest.approx(slug / ft**3, rel=1e-7)
    assert rv.to_si("load_factor", 2.5) == (2.5, "1")
    xs = np.tile(rv.X0, (4, 1))
    si, units = rv.to_si(rv.STATE_NAMES, xs)
    assert si.shape == (4, 12) and units[0] == "m" and units[6] == "rad"
    np.testing.assert_allclose(si[:, 0], 260000.0 * ft)
    np.testing.assert_allclose(si[:, 6:9], xs[:, 6:9])  # angles stay rad
    sj = jax.jit(lambda v: rv.to_si(rv.STATE_NAMES, v)[0])(jnp.asarray(xs, jnp.float32))
    np.testing.assert_allclose(sj, si, rtol=1e-6)
    assert set(rv.STATE_NAMES + rv.INPUT_NAMES + rv.PATH_NAMES) <= set(rv.UNITS)
    with pytest.raises(ValueError, match="unknown quantity 'altitude'"):
        rv.to_si("altitude", 1.0)
    with pytest.raises(ValueError, match="length 12"):
        rv.to_si(rv.STATE_NAMES, np.zeros(3))


@pytest.mark.parametrize(
    "change, match",
    [
        ({"m": -1.0}, r"Params\.m must be > 0, got -1\.0"),
        ({"S": 0.0}, r"Params\.S must be > 0"),
        ({"k": -4e-5}, r"Params\.k must be > 0"),
        ({"rho0": -0.1}, r"Params\.rho0 must be >= 0"),
        ({"mu": float("nan")}, r"Params\.mu must be finite"),
        ({"inertia": np.array([[1.0, 2.0, 0], [0, 1.0, 0], [0, 0, 1.0]])}, r"inertia must be sym"),
        ({"inertia": np.diag([1.0, -1.0, 1.0])}, r"Params\.inertia must be positive definite"),
        ({"inertia": np.eye(2)}, r"Params\.inertia must have shape \(3, 3\)"),
        ({"dI": -np.diag([3e6, 0.0, 0.0])}, r"true inertia\) must be positive definite"),
        ({"heat_poly": np.zeros(3)}, r"Params\.heat_poly must have shape \(4,\)"),
        ({"dist_amp": np.zeros(2)}, r"Params\.dist_amp must have shape \(3,\)"),
    ],
)
def test_validate_names_the_field(change, match):
    with pytest.raises(ValueError, match=match):
        rv.Params(**change).validate()


def test_defaults_float32_bounds_and_inertia_flag():
    p = rv.Params().validate()
    assert not rv.physical_inertia(p.inertia)  # eq. (47) as printed violates Iyy <= Ixx + Izz
    assert rv.physical_inertia(np.asarray(rv.INERTIA_GUESS))
    np.testing.assert_allclose(rv.X0[[6, 7, 8]], np.array([12.60, -11.46, -57.29]) * DEG)
    assert rv.TAEM_SPEED == 2500.0 and rv.TAEM_ALTITUDE == 80000.0
    x32 = jnp.asarray(rv.X0, jnp.float32)
    u = jnp.array([1e5, -2e5, 3e4], jnp.float32)
    f = jax.jit(jax.vmap(rv.dynamics, in_axes=(None, 0, None, None)))
    d32 = f(1.0, jnp.stack([x32, x32]), u, p)
    assert d32.dtype == jnp.float32 and bool(jnp.all(jnp.isfinite(d32)))
    a32, B32 = jax.jit(rv.attitude_affine)(x32, p)
    with jax.enable_x64(True):
        p64 = rv.Params()
        d64 = rv.dynamics(1.0, jnp.asarray(rv.X0), jnp.asarray(u, jnp.float64), p64)
        a64, B64 = rv.attitude_affine(jnp.asarray(rv.X0), p64)
        d64, a64, B64 = (np.asarray(v) for v in (d64, a64, B64))
    np.testing.assert_allclose(d32[0], d64, rtol=2e-5, atol=1e-9)
    np.testing.assert_allclose(a32, a64, rtol=1e-3, atol=1e-3 * np.abs(a64).max())
    np.testing.assert_allclose(B32, B64, rtol=1e-5, atol=1e-6 * np.abs(B64).max())
    assert bool(rv.within_bounds(x32, p))
    for i, v in ((0, -1.0), (0, 5e5), (3, -1.0), (4, 1.6), (7, 1.2), (9, 50.0), (2, jnp.nan)):
        assert not bool(rv.within_bounds(x32.at[i].set(v), p)), (i, v)
