"""TV-HOSM of paper C: the coefficients of eq. (39), the polynomial of eqs. (37)-(38), and the
closed loop on chains of integrators with a matched disturbance, through jaxsmc's rollout."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmc.controllers import tvhosm as tv
from jaxsmc.controllers.error_system import OutputChain
from jaxsmc.controllers.switching import Switching
from jaxsmc.pytree import pytree_dataclass
from jaxsmc.sim.rollout import simulate
from jaxsmc.sim.scenario import Scenario
from jaxsmc.sim.system import Plant

PAPER_R2 = {(0, 0): -3.0, (1, 0): 2.0, (0, 1): -2.0, (1, 1): 1.0}
PAPER_R3 = {
    (0, 0): -10.0,
    (1, 0): 15.0,
    (2, 0): -6.0,
    (0, 1): -6.0,
    (1, 1): 8.0,
    (2, 1): -3.0,
    (0, 2): -1.5,
    (1, 2): 1.5,
    (2, 2): -0.5,
}


@pytest.mark.parametrize("r, paper", [(2, PAPER_R2), (3, PAPER_R3)])
def test_coefficients_match_paper(r, paper):
    a = tv.coefficients(r)
    assert a.shape == (r, r)
    for (j, k), v in paper.items():
        assert a[j, k] == v, (j, k, a[j, k], v)


@pytest.mark.parametrize("bad", [0, -1, 2.5, 2.0, "2", True, None])
def test_coefficients_refuse_bad_order(bad):
    with pytest.raises(ValueError, match="relative degree"):
        tv.coefficients(bad)


@pytest.mark.parametrize("r", [1, 2, 3, 4, 5])
def test_polynomial_matches_initial_errors_and_vanishes(r):
    rng = np.random.default_rng(10 + r)
    with jax.enable_x64(True):
        for tf in (0.5, 2.0, 10.0):
            xi0 = rng.uniform(-2.0, 2.0, size=(4, r))
            pd0 = np.asarray(tv.polynomial(xi0, 0.0, tf))
            assert pd0.shape == (4, r + 1)
            np.testing.assert_allclose(pd0[:, :r], xi0, rtol=1e-12, atol=1e-12)
            # vanishes with its first r−1 derivatives at tf: just before tf, p^(m)(tf − δ) is
            # the Taylor term p^(r)(tf⁻) (−δ)^(r−m)/(r−m)! up to O(δ^(r−m+1)) (relative:
            # O(δ/tf) = 1e-5 times a coefficient below 100) and rounding
            delta = 1e-5 * tf
            left = np.asarray(tv.polynomial(xi0, tf - delta, tf))
            pr = left[:, r]
            for m_ in range(r):
                taylor = pr * (-delta) ** (r - m_) / np.prod(np.arange(1, r - m_ + 1))
                rounding = 1e-11 * (np.abs(xi0) * tf ** (np.arange(r) - m_)).sum(axis=1) * 4**r
                err = np.abs(left[:, m_] - taylor)
                assert np.all(err <= 1e-3 * np.abs(taylor) + rounding), (m_, err, taylor)
            for t in (tf, tf * 1.5, tf + 100.0):
                assert np.all(np.asarray(tv.polynomial(xi0, t, tf)) == 0.0)
            # eq. (37) evaluated directly at an interior time
            t = 0.37 * tf
            a = tv.coefficients(r)
            direct = [
                sum(xi0[:, k] * t**k / np.prod(np.arange(1, k + 1)) for k in range(r))
                + sum(
                    sum(a[j, q] / tf ** (j - q + r) * xi0[:, q] for q in range(r)) * t ** (j + r)
                    for j in range(r)
                )
            ]
            np.testing.assert_allclose(
                np.asarray(tv.polynomial(xi0, t, tf))[:, 0], direct[0], rtol=1e-10, atol=1e-12
            )


@pytest.mark.parametrize("r", [1, 2, 3, 4, 5])
def test_polynomial_derivatives_are_derivatives(r):
    """Entry m+1 is d/dt of entry m (jax.grad), up to m = r, and p^(r) matches central finite
    differences of p^(r−1); also the gradient in tf is finite and matches finite differences."""
    rng = np.random.default_rng(100 + r)
    with jax.enable_x64(True):
        tf = 1.7
        xi0 = jnp.asarray(rng.uniform(-1.0, 1.0, size=(r,)))
        ts = jnp.array([0.1, 0.8, 1.6])

        h = 1e-5

        @jax.jit
        def checks(ts):
            def poly(t, q):
                return tv.polynomial(xi0, t, q)

            pd = jax.vmap(poly, (0, None))(ts, tf)
            dt_, dtf = jax.vmap(jax.jacfwd(poly, argnums=(0, 1)), (0, None))(ts, tf)
            fd = (jax.vmap(poly, (0, None))(ts + h, tf) - jax.vmap(poly, (0, None))(ts - h, tf)) / (
                2 * h
            )
            fdtf = (
                jax.vmap(poly, (0, None))(ts, tf + h) - jax.vmap(poly, (0, None))(ts, tf - h)
            ) / (2 * h)
            # beyond tf: value and gradients in tf and in ξ(0) exactly 0
            late = jax.grad(lambda q, x: tv.polynomial(x, 2.5, q).sum(), argnums=(0, 1))(tf, xi0)
            return pd, dt_, dtf, fd, fdtf, late

        pd, dpd, dtf, fd, fdtf, (gz, gx) = jax.tree_util.tree_map(np.asarray, checks(ts))
        np.testing.assert_allclose(dpd[:, :r], pd[:, 1:], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(fd[:, r - 1], pd[:, r], rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(dtf, fdtf, rtol=1e-6, atol=1e-8)
        assert np.all(np.isfinite(dtf))
        assert float(gz) == 0.0
        assert np.all(gx == 0.0)


def test_surface_starts_at_zero_and_law_terms():
    """s(0) = 0 for any ξ(0) (eq. (36) with Assumption 3); u_s of eq. (40) makes the nominal
    ṡ = −C_M G switch(s) (checked on ṡ = C_M (u_s − P_f) + P_I at a point off the surface)."""
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        g = tv.default_gains("case2", tf=5.0)
        xi0 = jnp.asarray(rng.uniform(-1, 1, (3, 3)))
        st = tv.init_state(xi0, 0.0)
        _, s0, _ = tv.evaluate(g, st, 0.0, xi0)
        assert np.all(np.abs(np.asarray(s0)) < 1e-14)
        xi = xi0 + 0.003 * jnp.asarray(rng.standard_normal((3, 3)))

        @jax.jit
        def along(g, st, xi):
            u_s, s, pd = tv.evaluate(g, st, 1.3, xi)
            # ṡ along ξ̇_k = ξ_(k+1), ξ̇_(r−1) = u_s, by differentiating s(t, ξ(t)) directly
            xidot = jnp.concatenate([xi[:, 1:], u_s[:, None]], axis=1)
            sdot = jax.jvp(
                lambda tt, x: tv.sliding_variable(g.c, x, tv.polynomial(st.xi0, tt, g.tf)),
                (jnp.asarray(1.3), xi),
                (jnp.asarray(1.0), xidot),
            )[1]
            return s, sdot

        s, sdot = along(g, st, xi)
        expected = -g.c[:, -1] * g.G * jnp.clip(s / 0.01, -1, 1)
        np.testing.assert_allclose(sdot, expected, rtol=1e-9, atol=1e-9)


def test_decoupling_control_inverts_model():
    rng = np.random.default_rng(4)
    b = jnp.asarray(rng.standard_normal((3, 3)) + 3 * np.eye(3))
    a = jnp.asarray(rng.standard_normal(3))
    u_s = jnp.asarray(rng.standard_normal(3))
    u = tv.decoupling_control(u_s, a, b)
    np.testing.assert_allclose(a + b @ u, u_s, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("scale", [1.0, 1e-8, 1e8])
def test_closed_form_3x3_solve_matches_lapack_in_float32(scale):
    """The cofactor solve of a 3×3 B_n (the RLV's B = R J⁻¹ is ~1e-8) against float64 LAPACK:
    error within a few float32 ulp times the condition number, at any scale; 4×4 still solves."""
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(300):
        m = (rng.standard_normal((3, 3)) + 2.0 * np.eye(3)) * scale
        v = rng.standard_normal(3)
        m32, v32 = jnp.asarray(m, jnp.float32), jnp.asarray(v, jnp.float32)
        got = np.asarray(tv.decoupling_control(v32, None, m32), np.float64)
        want = np.linalg.solve(m, v)
        err = np.max(np.abs(got - want)) / np.max(np.abs(want))
        worst = max(worst, err / np.linalg.cond(m))
    assert worst < 8 * np.finfo(np.float32).eps, worst
    m4 = rng.standard_normal((4, 4)) + 4 * np.eye(4)
    u4 = tv.decoupling_control(jnp.ones(4), None, jnp.asarray(m4))
    np.testing.assert_allclose(m4 @ np.asarray(u4), np.ones(4), rtol=1e-5, atol=1e-5)


def test_gains_validate_names_field_and_value():
    tv.default_gains("case1").validate()
    tv.default_gains("case2", tf=10.0).validate()
    g = tv.default_gains("case1")
    with pytest.raises(ValueError, match=r"TVHOSMGains.tf must be > 0, got -1.0"):
        g.replace(tf=jnp.asarray(-1.0)).validate()
    with pytest.raises(ValueError, match=r"TVHOSMGains.G must be > 0"):
        g.replace(G=jnp.asarray(0.0)).validate()
    with pytest.raises(ValueError, match=r"TVHOSMGains.c must have shape \(channels, r=2\)"):
        g.replace(c=jnp.ones((3, 3))).validate()
    with pytest.raises(ValueError, match=r"TVHOSMGains.G must be a number or have shape \(3,\)"):
        g.replace(G=jnp.ones(2)).validate()
    with pytest.raises(
        ValueError, match=r"TVHOSMGains.c\[0\] = \[10.0, 1.0, 1.0, 1.0\] is not Hurwitz"
    ):
        tv.TVHOSMGains(
            c=jnp.tile(jnp.array([10.0, 1.0, 1.0, 1.0]), (3, 1)), G=1.0, tf=1.0, r=4
        ).validate()
    with pytest.raises(ValueError, match="TVHOSMGains.switching.eps"):
        g.replace(switching=Switching(kind="sat", eps=-0.1)).validate()
    with pytest.raises(ValueError, match="unknown TV-HOSM task"):
        tv.default_gains("case3")


# -- closed loop on a chain of integrators ------------------------------------------------------


@pytree_dataclass
class ChainParams:
    """Matched disturbance d_i(t) = amp_i sin(w_i t + phase_i) + bias_i; |d_i| ≤ amp_i + |b_i|."""

    amp: jnp.ndarray
    w: jnp.ndarray
    phase: jnp.ndarray
    bias: jnp.ndarray


@functools.lru_cache
def chain_plant(m, r):
    def dynamics(t, x, u, p):
        xm = x.reshape(m, r)
        d = p.amp * jnp.sin(p.w * t + p.phase) + p.bias
        return jnp.concatenate([xm[:, 1:], (u + d)[:, None]], axis=1).reshape(-1)

    def error(x, ref, p):
        return x.reshape(m, r)[:, 0]

    return Plant(f"chain{r}", dynamics, error)


D_BOUND = 1.0  # |d| ≤ 0.6 + 0.4


# One plant, controller and reference object per (m, r), so every sample reuses one compiled run.
_chain_controller = functools.lru_cache(tv.make_chain)


@functools.lru_cache
def _zero_reference(m, r):
    return lambda t, x, rp: jnp.zeros((m * (r + 1),), x.dtype)


def _run(r, x0, tf, dt, t_final):
    m = 3
    g = tv.default_gains("case1" if r == 2 else "case2", tf=tf)
    ctrl = _chain_controller(m, r)
    params = ChainParams(
        amp=jnp.full((m,), 0.6),
        w=jnp.array([2.0, 3.0, 5.0]),
        phase=jnp.array([0.0, 1.0, 2.0]),
        bias=jnp.array([0.4, -0.4, 0.4]),
    )
    sc = Scenario(
        params=params,
        model=(),
        gains=g,
        ref_params=0.0,
        x0=jnp.asarray(x0),
        name="chain",
        plant=chain_plant(m, r),
        controller=ctrl,
        reference=_zero_reference(m, r),
        t_final=t_final,
        dt=dt,
    )
    return g, simulate(sc, log_every=1)


@pytest.mark.parametrize("r", [2, 3])
def test_chain_converges_at_prescribed_time(r):
    """From random initial states, y follows p(t) (s = 0 from t = 0 within the layer), reaches 0
    at tf within the boundary-layer accuracy, stays there, and is far from 0 at 0.5-0.9 tf."""
    rng = np.random.default_rng(20 + r)
    tf, dt = 2.0, 2e-4
    # Inside the layer ṡ = c_(r−1)(d − G s/ε): |s| ≤ ε D/G; the error e = y − p obeys
    # Σ_k c_k e^(k) = s from e^(k)(0) = 0, so |e| ≤ ε D/(G c_0) (the filter's impulse response
    # is positive for these real-root c). Allow 2× for the sampled (ZOH) loop.
    eps = tv.BOUNDARY_LAYER
    with jax.enable_x64(True):
        for _ in range(3):
            x0 = rng.uniform(-1.0, 1.0, size=3 * r)
            g, tr = _run(r, x0, tf, dt, 3.0)
            c0 = float(g.c[0, 0])
            bound = 2.0 * eps * D_BOUND / (float(g.G) * c0)
            y = tr.x.reshape(len(tr.t), 3, r)[:, :, 0]
            p = tr.signals["p"][:, :, 0]
            s = tr.s
            assert np.abs(s).max() <= 2.0 * eps * D_BOUND / float(g.G), np.abs(s).max()
            assert np.abs(y - p).max() <= bound, (np.abs(y - p).max(), bound)
            after = tr.t >= tf
            assert np.abs(y[after]).max() <= bound, (np.abs(y[after]).max(), bound)
            mid = (tr.t >= 0.5 * tf) & (tr.t <= 0.9 * tf)
            assert np.all(np.abs(y[mid]).max(axis=0) > 100 * bound), np.abs(y[mid]).max(axis=0)


def test_case1_control_jumps_at_tf_by_the_polynomial_curvature():
    """Case 1 (r = 2): at tf, P_f = p̈ drops from p̈(tf⁻) to 0, so u jumps by about −p̈(tf⁻)
    (the paper's "large discontinuity" of the moments at tf); here p̈(tf⁻) = (6 y0 + 2 tf ẏ0)/tf²
    (φ_0''(1) = 6, φ_1''(1) = 2)."""
    with jax.enable_x64(True):
        x0 = np.array([0.8, 0.5, -0.6, 0.2, 0.3, -0.9])
        tf, dt = 2.0, 2e-4
        g, tr = _run(2, x0, tf, dt, 3.0)
        k = int(round(tf / dt))
        assert abs(tr.t[k] - tf) < 1e-12
        jump = tr.u_cmd[k] - tr.u_cmd[k - 1]
        y0, yd0 = x0.reshape(3, 2).T
        pdd = (6 * y0 + 2 * tf * yd0) / tf**2
        np.testing.assert_allclose(jump, -pdd, rtol=0.02, atol=0.02)
        smooth = np.abs(np.diff(tr.u_cmd[k + 10 :], axis=0)).max()
        assert smooth < 0.01 * np.abs(pdd).max()


@functools.lru_cache
def _virtual_setup(m):
    """ÿ = M + d, d a measured oscillator state (d̈ = −w² d): the measured Z̈ = M̃ + d of case 2;
    the controller integrates the virtual control Ũ = dM̃/dt (r = 3) and applies M = M̃."""

    def dynamics(t, x, u, p):
        xm = x.reshape(m, 4)
        return jnp.stack([xm[:, 1], u + xm[:, 2], xm[:, 3], -(p.w**2) * xm[:, 2]], axis=1).reshape(
            -1
        )

    def error(x, ref, p):
        return x.reshape(m, 4)[:, 0]

    def terms(model, t, y, ref, integral):
        ym = y.reshape(m, 4)
        return OutputChain(jnp.stack([ym[:, 0], ym[:, 1], integral + ym[:, 2]], axis=1))

    plant = Plant("virtual-chain", dynamics, error)
    ctrl = tv.make(terms, 3, virtual=True, name="tvhosm-virtual")
    return plant, ctrl, (lambda t, x, rp: jnp.zeros((m,), x.dtype))


def test_virtual_control_converges_at_tf_without_a_jump():
    """Case 2's structure (eqs. (48)-(50)) on ÿ = M + d: y reaches 0 at tf within the layer
    bound ε D'/(G c0) (D' = max|ḋ|, the disturbance of the r = 3 chain), is far from 0 before,
    and the applied M is continuous at tf (the jump of case 1 is gone)."""
    m, tf, dt = 3, 2.0, 2e-4
    plant, ctrl, ref = _virtual_setup(m)
    w, amp = 3.0, 0.3
    rng = np.random.default_rng(5)
    x0 = np.zeros((m, 4))
    x0[:, :2] = rng.uniform(-1, 1, (m, 2))
    x0[:, 2] = amp * np.cos(rng.uniform(0, 2 * np.pi, m))
    x0[:, 3] = -w * np.sqrt(amp**2 - x0[:, 2] ** 2)
    with jax.enable_x64(True):
        g = tv.default_gains("case2", tf=tf)
        sc = Scenario(
            params=ChainParams(amp=amp, w=w, phase=0.0, bias=0.0),
            model=(),
            gains=g,
            ref_params=0.0,
            x0=jnp.asarray(x0.reshape(-1)),
            name="virtual",
            plant=plant,
            controller=ctrl,
            reference=ref,
            t_final=3.0,
            dt=dt,
        )
        tr = simulate(sc, log_every=1)
    y = tr.x.reshape(len(tr.t), m, 4)[:, :, 0]
    bound = 2.0 * tv.BOUNDARY_LAYER * (w * amp) / (float(g.G) * float(g.c[0, 0]))
    after = tr.t >= tf
    assert np.abs(y[after]).max() <= bound, (np.abs(y[after]).max(), bound)
    mid = (tr.t >= 0.5 * tf) & (tr.t <= 0.9 * tf)
    assert np.all(np.abs(y[mid]).max(axis=0) > 100 * bound)
    k = int(round(tf / dt))
    dm = np.abs(np.diff(tr.u_cmd, axis=0))
    assert dm[k - 5 : k + 5].max() < 0.01, dm[k - 5 : k + 5].max()
    np.testing.assert_allclose(tr.signals["integral"][1:], tr.u_cmd[1:], rtol=1e-12, atol=1e-12)
