"""Paper D plant: b-coefficients from physical parameters, the equations of motion, scenarios."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.systems.flexible_arm import plant as fa
from jaxsmc.systems.flexible_arm import scenarios as scn

# Quanser config_2dslf.m, written out from its published formulas (independent of the module).
_IN = 0.0254
_ME = 2.068427e11
QUANSER = dict(
    J11=100**2 * 6.28e-6 + 0.00073616,
    J12=0.18028257 - 1.578 * 0.079**2,
    B11=4.0,
    Ks1=_ME * (3.0 * _IN) * (0.050 * _IN) ** 3 / (4 * 0.202),
    Ktg1=0.75 * 0.119 * 100,
    J21=50**2 * 1.03e-6 + 0.00044455,
    J22=0.157 * (44.5e-3**2 + 22.4e-3**2) / 12 + 0.157 * 0.202**2,
    B21=1.5,
    B22=0.085608,
    B22h=0.085608,  # a reciprocal damper
    Ks2=_ME * (1.5 * _IN) * (0.035 * _IN) ** 3 / (4 * 0.20185),
    Ktg2=0.75 * 0.0232 * 50,
)


def _b(p):
    return np.asarray(fa.b_coefficients(p), dtype=np.float64)


def test_default_physical_parameters_reproduce_paper_b():
    with jax.enable_x64(True):
        b = _b(fa.Params())
    np.testing.assert_allclose(b, fa.PAPER_B, rtol=1e-9, atol=0)


def test_paper_b_are_quanser_values_except_b9():
    """The paper's b's are Quanser's rounded, but b9 = 28.51 is not B22/J21 = 28.35 (0.56 %)."""
    with jax.enable_x64(True):
        b = _b(fa.Params(**QUANSER))
        p = fa.Params()
    rel = b / np.asarray(fa.PAPER_B) - 1
    assert np.all(np.abs(np.delete(rel, 8)) < 2e-4), rel
    assert rel[8] == pytest.approx(-0.00557, abs=5e-5)
    for name, value in QUANSER.items():
        tol = 6e-3 if name == "B22h" else 2e-4
        assert float(getattr(p, name)) == pytest.approx(value, rel=tol), name


def test_physical_from_b_round_trip_and_stage_scale_invariance():
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        for _ in range(5):
            b = np.asarray(fa.PAPER_B) * rng.uniform(0.5, 1.5, 10)
            b[3] = b[1] * rng.uniform(1.1, 2.0)  # b4 > b2 and b8 > b5: positive link inertias
            b[7] = b[4] * rng.uniform(1.1, 2.0)
            J11, J21 = rng.uniform(0.01, 0.1, 2)
            p = fa.Params.from_b(b, J11=J11, J21=J21)
            p.validate()
            np.testing.assert_allclose(_b(p), b, rtol=1e-12)
            assert float(p.J11) == J11 and float(p.J21) == J21
        # Scaling every parameter of stage 1 by one factor leaves its b's unchanged.
        p = fa.Params()
        s = 3.7
        q = p.replace(**{k: getattr(p, k) * s for k in ("J11", "J12", "B11", "Ks1", "Ktg1")})
        np.testing.assert_allclose(_b(q), _b(p), rtol=1e-12)


def test_dynamics_is_the_linear_model_plus_matched_disturbance():
    p = fa.Params()
    A, B = fa.linear_model(p)
    rng = np.random.default_rng(1)
    for t in (0.0, 0.37, 2.5):
        x = jnp.asarray(rng.normal(size=8) * 0.1, jnp.float32)
        u = jnp.asarray(rng.normal(size=2), jnp.float32)
        expect = A @ x + B @ (u + fa.disturbance(t, p))
        np.testing.assert_allclose(fa.dynamics(t, x, u, p), expect, rtol=1e-5, atol=1e-3)
    d = fa.disturbance(0.25, p)
    np.testing.assert_allclose(d, 0.05 * np.sin(np.array([2 * np.pi, 3 * np.pi]) * 0.25), atol=1e-7)


def test_dynamics_solve_the_euler_lagrange_equations():
    """Eqs. (5)-(6), solved for the accelerations with a reciprocal damper (B22h = B22)."""
    with jax.enable_x64(True):
        p = fa.Params(**QUANSER, dist_amp=jnp.zeros(2))
        rng = np.random.default_rng(2)
        for _ in range(4):
            x = rng.normal(size=8)
            u = rng.normal(size=2)
            th1d, a1 = x[2], x[1]
            th2d, a2, a2d = x[6], x[5], x[7]
            M1 = np.array([[p.J11 + p.J12, p.J12], [p.J12, p.J12]])
            f1 = np.array([p.Ktg1 * u[0] - p.B11 * th1d, -p.Ks1 * a1])  # B12 = 0
            M2 = np.array([[p.J21 + p.J22, p.J22], [p.J22, p.J22]])
            f2 = np.array([p.Ktg2 * u[1] - p.B21 * th2d, -p.Ks2 * a2 - p.B22 * a2d])
            acc1, acc2 = np.linalg.solve(M1, f1), np.linalg.solve(M2, f2)
            xd = np.asarray(fa.dynamics(0.0, jnp.asarray(x), jnp.asarray(u), p))
            np.testing.assert_allclose(xd[[2, 3, 6, 7]], np.r_[acc1, acc2], rtol=1e-10)
            np.testing.assert_allclose(xd[[0, 1, 4, 5]], x[[2, 3, 6, 7]], rtol=0)


def test_energy_dissipates_without_input():
    """With a reciprocal damper the stored energy decreases at −B11 θ̇11² − B21 θ̇21² − B22 θ̇22²."""
    with jax.enable_x64(True):
        p = fa.Params(**QUANSER, dist_amp=jnp.zeros(2))

        def energy(x):
            return 0.5 * (
                p.J11 * x[2] ** 2
                + p.J12 * (x[2] + x[3]) ** 2
                + p.Ks1 * x[1] ** 2
                + p.J21 * x[6] ** 2
                + p.J22 * (x[6] + x[7]) ** 2
                + p.Ks2 * x[5] ** 2
            )

        rng = np.random.default_rng(3)
        for _ in range(4):
            x = jnp.asarray(rng.normal(size=8))
            dE = jnp.dot(jax.grad(energy)(x), fa.dynamics(0.0, x, jnp.zeros(2), p))
            expect = -(p.B11 * x[2] ** 2 + p.B21 * x[6] ** 2 + p.B22 * x[7] ** 2)
            assert float(dE) == pytest.approx(float(expect), rel=1e-9)
        # The paper's b9 (B22h ≠ B22) keeps the open loop stable: only the two rigid-body
        # integrators sit on the imaginary axis.
        ev = np.linalg.eigvals(np.asarray(fa.linear_model(fa.Params())[0]))
        assert np.sum(np.abs(ev) < 1e-9) == 2
        assert np.all(ev.real[np.abs(ev) > 1e-9] < -1.0)


@pytest.mark.parametrize(
    "field,value",
    [
        ("J12", -0.1),
        ("Ks2", 0.0),
        ("B11", -1.0),
        ("Ktg1", float("nan")),
        ("B22", -1e-3),
        ("dist_amp", jnp.array([-0.1, 0.0])),
        ("dist_freq", jnp.zeros(3)),
    ],
)
def test_params_validate_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"Params.{field}"):
        fa.Params().replace(**{field: value}).validate()
    fa.Params().validate()


def test_reference_error_command_and_bounds():
    rp = fa.RefParams(amp=jnp.array([0.2, 0.3]), omega=jnp.array([np.pi, 2.0]))
    with jax.enable_x64(True):
        rp64 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), rp)
        for t in (0.0, 0.3, 1.7):
            ref = fa.reference(t, None, rp64)
            vel = jax.jacfwd(lambda s: fa.reference(s, None, rp64).pos)(jnp.float64(t))
            acc = jax.jacfwd(lambda s: fa.reference(s, None, rp64).vel)(jnp.float64(t))
            np.testing.assert_allclose(ref.vel, vel, rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(ref.acc, acc, rtol=1e-12, atol=1e-12)
    x = jnp.arange(8.0) / 10
    ref = fa.reference(0.5, x, rp)
    e = fa.error(x, ref, fa.Params())
    np.testing.assert_allclose(e, [0.0 - 0.2, 0.1, 0.4 - 0.3 * np.sin(1.0), 0.5], rtol=1e-6)
    np.testing.assert_allclose(fa.command(x, ref, None) + e, x[jnp.array([0, 1, 4, 5])], rtol=1e-6)
    assert fa.PLANT.error_names == ("theta11", "theta12", "theta21", "theta22")
    assert len(fa.PLANT.state_names) == 8
    assert bool(fa.within_bounds(x, None))
    assert not bool(fa.within_bounds(x.at[5].set(2.0), None))
    assert not bool(fa.within_bounds(x.at[0].set(-7.0), None))


def test_scenarios_registered_as_in_the_paper():
    assert {"flexarm-regulation", "flexarm-tracking"} <= set(js.scenarios.names())
    reg = js.scenarios.get("flexarm-regulation").validate()
    trk = js.scenarios.get("flexarm-tracking").validate()
    np.testing.assert_allclose(reg.x0, [0.15, 0.1, 0, 0, 0.2, 0.15, 0, 0])
    np.testing.assert_allclose(trk.x0, np.zeros(8))
    for sc in (reg, trk):
        assert sc.dt == 1e-3 and sc.t_final == 10.0 and sc.controller.name == "asosmc"
        assert [n for n, _ in sc.controllers] == ["smc", "sosmc", "asmc", "asosmc", "mpc"]
        assert "2°" in sc.success_text
    assert float(trk.gains.k11) == 200.0 and float(reg.gains.k11) == 100.0
    m = {"mae": jnp.array([[0.03, 0.5, 0.03, 0.5], [0.01, 0.0, 0.04, 0.0]])}
    np.testing.assert_array_equal(reg.success(m), [True, False])


def test_sampler_disperses_the_physical_parameters_only():
    sc = js.scenarios.get("flexarm-regulation")
    sample = js.scenarios.sampler("flexarm-regulation")
    draws = jax.jit(jax.vmap(lambda k: sample(k, sc)))(jax.random.split(jax.random.key(0), 256))
    p0 = sc.params
    for name in scn.DISPERSED:
        ratio = np.asarray(getattr(draws.params, name)) / float(getattr(p0, name))
        assert ratio.min() >= 0.8 - 1e-6 and ratio.max() <= 1.2 + 1e-6, name
        assert ratio.std() > 0.08, name  # U(0.8, 1.2) has std 0.115
    factor_b22 = np.asarray(draws.params.B22) / float(p0.B22)
    factor_b22h = np.asarray(draws.params.B22h) / float(p0.B22h)
    np.testing.assert_allclose(factor_b22h, factor_b22, rtol=1e-5)
    f = np.stack([np.asarray(getattr(draws.params, n)) for n in scn.DISPERSED])
    assert np.abs(np.corrcoef(f)[np.triu_indices(len(scn.DISPERSED), 1)]).max() < 0.3  # independent
    amp = np.asarray(draws.params.dist_amp)
    assert amp.min() >= 0 and amp.max() <= scn.DIST_AMP_MAX and amp.max() > 0.09
    ph = np.asarray(draws.params.dist_phase)
    assert ph.min() >= 0 and ph.max() <= 2 * np.pi
    np.testing.assert_allclose(np.asarray(draws.params.Ktg1), float(p0.Ktg1), rtol=1e-7)
    # The controller's model is never sampled; a key gives one draw.
    np.testing.assert_allclose(np.asarray(draws.model.J12), float(sc.model.J12), rtol=1e-7)
    a, b = sample(jax.random.key(7), sc), sample(jax.random.key(7), sc)
    assert float(a.params.Ks1) == float(b.params.Ks1)
