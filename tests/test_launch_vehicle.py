"""Launch-vehicle plant of paper A: kinematics, rigid-body invariants, error system, reference."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmc.sim.integrators import rk4
from jaxsmc.systems.launch_vehicle import plant as lv

RNG = np.random.default_rng(0)


def _random_states(n, psi_max=1.2):
    att = RNG.uniform([-math.pi, -psi_max, -math.pi], [math.pi, psi_max, math.pi], (n, 3))
    return np.concatenate([att, RNG.normal(0.0, 0.3, (n, 3))], axis=1)


def _quiet(p=None):
    """Plant parameters with no disturbance torque."""
    p = p or lv.LVParams()
    return p.replace(disturbance=p.disturbance.replace(amp=jnp.zeros(3)))


def test_kinematics_componentwise_matches_matrix_and_inverse():
    with jax.enable_x64(True):
        for x in _random_states(20):
            x = jnp.asarray(x)
            z = np.asarray(lv.kinematics_matrix(x[:3]))
            np.testing.assert_allclose(
                lv.euler_rates(x), z @ np.asarray(x[3:]), rtol=1e-13, atol=1e-13
            )
            # det Z = sec ψ (the standard form; the paper's printed −secψ cosφ entry is not).
            assert np.linalg.det(z) == pytest.approx(1.0 / math.cos(float(x[1])), rel=1e-12)
            p = lv.LVParams()
            terms = lv.tracking_terms(p, 0.0, x, lv.reference(0.0, x, lv.ReferenceParams()))
            g = np.stack([np.asarray(terms.g(v)) for v in np.eye(3)], axis=1)
            beta = np.asarray(lv.control_effectiveness(p)) / np.asarray(p.inertia)
            np.testing.assert_allclose(g, z * beta[None, :], rtol=1e-12)
            for v in np.eye(3):
                np.testing.assert_allclose(terms.g_inv(terms.g(v)), v, atol=1e-12)
                np.testing.assert_allclose(terms.g_t(v), g.T @ v, rtol=1e-12, atol=1e-14)


def test_zdot_and_f1_agree_with_the_plant():
    """ẋ2 = d/dt(Z ω) along the plant's own ẋ equals f1 + f2 B δ + Z J⁻¹ D (eqs. (5)-(6))."""
    with jax.enable_x64(True):
        p = lv.LVParams()
        for x in _random_states(10):
            x = jnp.asarray(x)
            t = 3.0
            delta = jnp.asarray(RNG.normal(0.0, 0.01, 3))
            xdot = lv.dynamics(t, x, delta, p)
            _, x2_dot = jax.jvp(lambda xx: lv.euler_rates(xx), (x,), (xdot,))
            ref = lv.reference(t, x, lv.ReferenceParams())
            terms = lv.tracking_terms(p, t, x, ref)
            d = lv.disturbance_torque(t, p.disturbance)
            j, _ = lv.inertia(t, p)
            expected = terms.f1 + terms.g(delta) + lv.euler_rates(jnp.concatenate([x[:3], d / j]))
            np.testing.assert_allclose(x2_dot, expected, rtol=1e-10, atol=1e-14)
            # Ż ω on its own, against jax.jvp of the matrix Z(Ω) along Ω̇:
            _, zdot = jax.jvp(lv.kinematics_matrix, (x[:3],), (lv.euler_rates(x),))
            np.testing.assert_allclose(
                lv._zdot_omega(lv._trig(x), x[3:]), zdot @ x[3:], rtol=1e-11, atol=1e-14
            )


def _rotation(att):
    """Body-to-inertial rotation for Z of eq. (3): Rz(γ) Ry(ψ) Rx(φ)."""
    phi, psi, gam = att
    c, s = np.cos, np.sin
    rx = np.array([[1, 0, 0], [0, c(phi), -s(phi)], [0, s(phi), c(phi)]])
    ry = np.array([[c(psi), 0, s(psi)], [0, 1, 0], [-s(psi), 0, c(psi)]])
    rz = np.array([[c(gam), -s(gam), 0], [s(gam), c(gam), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _integrate(x0, p, dt, n):
    def body(x, k):
        return rk4(lv.dynamics, k * dt, x, jnp.zeros(3), p, dt), None

    return jax.lax.scan(body, x0, jnp.arange(n, dtype=x0.dtype))[0]


@pytest.mark.parametrize("inertia", [(2.9e6, 5.9e7, 5.9e7), (2.9e6, 5.9e7, 3.1e7)])
def test_torque_free_rigid_body_conserves_energy_and_momentum(inertia):
    """Zero control and disturbance: T = ½ωᵀJω and ‖Jω‖ are invariants of eq. (4).

    RK4's global error is O(h⁴): the drift must shrink at least 16-fold when h halves (so it is
    truncation, not a modelling error; here it shrinks ≈ 2⁵-fold, 1.3·10⁻¹⁰ at h = 5 ms). At
    h = 1 ms over 10 s that extrapolates to ~10⁻¹³, so a relative drift bound of 10⁻¹⁰ leaves
    margin for float64 round-off (√n·ε ≈ 10⁻¹⁴) and fails for any torque left in the model.
    """
    with jax.enable_x64(True):
        p = _quiet().replace(inertia=jnp.asarray(inertia))
        j = np.asarray(inertia)
        w0 = np.array([0.5, 0.8, -0.6])
        x0 = jnp.asarray(np.concatenate([[0.1, 0.2, 0.3], w0]))
        energy = lambda w: 0.5 * np.sum(j * w * w)  # noqa: E731
        momentum = lambda w: np.linalg.norm(j * w)  # noqa: E731
        drifts = []
        for dt, n in ((0.02, 500), (0.01, 1000)):
            w = np.asarray(_integrate(x0, p, dt, n))[3:]
            drifts.append(abs(energy(w) / energy(w0) - 1.0))
            assert abs(momentum(w) / momentum(w0) - 1.0) < 1e-4
        if inertia[1] != inertia[2]:  # the axisymmetric body conserves T exactly even under RK4
            assert drifts[0] / drifts[1] > 14.0
        w = np.asarray(_integrate(x0, p, 1e-3, 10_000))[3:]
        assert abs(energy(w) / energy(w0) - 1.0) < 1e-10
        assert abs(momentum(w) / momentum(w0) - 1.0) < 1e-10


def test_inertial_angular_momentum_is_constant():
    """R(Ω) J ω is fixed in inertial space: checks the kinematics Z against the rotation."""
    with jax.enable_x64(True):
        p = _quiet().replace(inertia=jnp.asarray([2.9e6, 5.9e7, 3.1e7]))
        x0 = jnp.asarray([0.2, 0.1, 1.4, 0.05, 0.03, -0.04])
        h0 = _rotation(np.asarray(x0[:3])) @ (np.asarray(p.inertia) * np.asarray(x0[3:]))
        x = np.asarray(_integrate(x0, p, 1e-2, 1000))  # 10 s; |ψ| stays well below 90°
        assert abs(x[1]) < 1.0
        h = _rotation(x[:3]) @ (np.asarray(p.inertia) * x[3:])
        np.testing.assert_allclose(h, h0, rtol=1e-9, atol=1e-9 * np.linalg.norm(h0))


def test_reference_is_the_filter_step_response():
    """x1d solves ẍ + 2wn ẋ + wn²(x − cmd) = 0 from rest at Ω(0); derivatives are consistent."""
    with jax.enable_x64(True):
        rp = lv.ReferenceParams()
        r0 = lv.reference(0.0, None, rp)
        np.testing.assert_allclose(r0.x1d, rp.start, atol=0)
        np.testing.assert_allclose(r0.dx1d, 0.0, atol=0)
        for t in (0.5, 3.0, 17.0, 45.0):
            r, dr = jax.jvp(
                lambda tt: lv.reference(tt, None, rp), (jnp.asarray(t),), (jnp.asarray(1.0),)
            )
            np.testing.assert_allclose(dr.x1d, r.dx1d, rtol=1e-12, atol=1e-16)
            np.testing.assert_allclose(dr.dx1d, r.ddx1d, rtol=1e-12, atol=1e-16)
            residual = r.ddx1d + 0.4 * r.dx1d + 0.04 * (r.x1d - rp.command)
            np.testing.assert_allclose(residual, 0.0, atol=1e-15)
        np.testing.assert_allclose(lv.reference(200.0, None, rp).x1d, rp.command, atol=1e-12)


def test_disturbance_models():
    d = lv.Disturbance()
    for t in (0.0, 0.7, 2.0):
        np.testing.assert_allclose(
            lv.disturbance_torque(t, d),
            0.05 * np.array([np.sin(t), np.cos(2 * t), np.sin(3 * t)]),
            rtol=1e-6,
            atol=1e-8,
        )
    # At max-q with no gust the aerodynamic moment is q S d C_m (≈ 3.4e5 N·m about pitch).
    aero = d.replace(aero=True, amp=jnp.zeros(3), gust_sin=jnp.zeros(3))
    expected = 35e3 * math.pi * 2.5**2 * 5.0 * np.array([0.002, 0.1, 0.1])
    np.testing.assert_allclose(lv.disturbance_torque(55.0, aero), expected, rtol=1e-5)
    # q(t) = q_max (1 − τ²)²: zero at lift-off (half-width 45 s < t_q = 55 s) and after 100 s.
    assert float(jnp.abs(lv.disturbance_torque(0.0, aero)).max()) == 0.0
    assert float(jnp.abs(lv.disturbance_torque(101.0, aero)).max()) == 0.0
    tau = (20.0 - 55.0) / 45.0
    np.testing.assert_allclose(
        lv.disturbance_torque(20.0, aero), expected * (1 - tau**2) ** 2, rtol=1e-5
    )
    # Sloshing: the first mode's free response, e^{−ζwt}(a_s sin wt + a_c cos wt).
    slosh = d.replace(
        slosh=True,
        amp=jnp.zeros(3),
        slosh_sin=jnp.zeros(3),
        slosh_cos=jnp.asarray([0.0, 1e5, -2e5]),
    )
    np.testing.assert_allclose(lv.disturbance_torque(0.0, slosh), [0.0, 1e5, -2e5], rtol=1e-6)
    w = 2 * math.pi * 0.7
    np.testing.assert_allclose(
        lv.disturbance_torque(30.0, slosh)[1],
        1e5 * math.exp(-0.02 * w * 30) * math.cos(w * 30),
        rtol=1e-4,
    )


def test_inertia_decrease_and_floor():
    p = lv.LVParams(inertia_rate=jnp.asarray([0.01, 0.005, 0.005]), inertia_floor=0.6)
    j, jd = lv.inertia(20.0, p)
    np.testing.assert_allclose(j, np.asarray(p.inertia) * [0.8, 0.9, 0.9], rtol=1e-6)
    np.testing.assert_allclose(jd, -np.asarray(p.inertia) * [0.01, 0.005, 0.005], rtol=1e-6)
    j, jd = lv.inertia(60.0, p)
    np.testing.assert_allclose(j, np.asarray(p.inertia) * [0.6, 0.7, 0.7], rtol=1e-6)
    assert float(jd[0]) == 0.0
    # κ J̇ ω acts against J̇ (a shrinking J spins the body up when κ = 1).
    x = jnp.asarray([0.0, 0.0, 1.5, 0.1, 0.0, 0.0])
    w_dot = lv.dynamics(20.0, x, jnp.zeros(3), _quiet(p).replace(jdot_gain=1.0))[3]
    assert float(w_dot) == pytest.approx(0.01 * 0.1 / 0.8, rel=1e-5)


def test_bounds_and_validation():
    p = lv.LVParams()
    assert bool(lv.within_bounds(jnp.asarray([0.0, 1.3, 0.0, 0.1, 0.1, 0.1]), p))
    assert not bool(lv.within_bounds(jnp.asarray([0.0, 1.45, 0.0, 0.0, 0.0, 0.0]), p))
    assert not bool(lv.within_bounds(jnp.asarray([0.0, 0.0, 0.0, 0.0, 1.5, 0.0]), p))
    p.validate()
    with pytest.raises(ValueError, match="LVParams.thrust"):
        p.replace(thrust=-1.0).validate()
    with pytest.raises(ValueError, match="inertia"):
        p.replace(inertia=jnp.asarray([1.0, 2.0])).validate()
    with pytest.raises(ValueError, match="psi_limit"):
        p.replace(psi_limit=2.0).validate()
    with pytest.raises(ValueError, match="q_width"):
        p.replace(disturbance=p.disturbance.replace(q_width=0.0)).validate()
