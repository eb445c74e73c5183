"""Paper A's four launch-vehicle controllers: laws, adaptation, safety at s = 0, closed loop."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import jaxsmc as js
from jaxsmc.controllers import fuzzy
from jaxsmc.controllers.adaptive_sta import AdaptiveSTAState, fuzzy_input
from jaxsmc.controllers.super_twisting import STAState
from jaxsmc.systems.launch_vehicle import plant as lv
from jaxsmc.systems.launch_vehicle import scenarios as lvs

NAMES = ("adaptive-sta", "sta", "smc", "smc-bl")


def _quiet(p):
    return p.replace(disturbance=p.disturbance.replace(amp=jnp.zeros(3)))


def _state_near_reference(t, rng):
    ref = lv.reference(t, None, lv.ReferenceParams())
    x = jnp.concatenate([ref.x1d + rng.normal(0, 0.01, 3), rng.normal(0, 0.02, 3)])
    return x, ref


def _some_state(name, rng):
    """A controller state away from its initial values (so every term of the law is exercised)."""
    v = lambda scale: jnp.asarray(rng.normal(0, scale, 3))  # noqa: E731
    if name == "adaptive-sta":
        return AdaptiveSTAState(
            nu=v(0.05), p_hat=jnp.abs(v(0.5)), theta_hat=v(0.01), d_hat=v(0.02), x2_dot=v(0.01)
        )
    if name == "sta":
        return STAState(nu=v(0.05))
    return ()


@pytest.mark.parametrize("name", NAMES)
def test_law_gives_the_designed_sliding_dynamics(name):
    """On the nominal plant, ṡ = c ė1 + ė2 (from the plant's own ẋ) is the designed reaching law."""
    rng = np.random.default_rng(3)
    with jax.enable_x64(True):
        sc = lvs.multi_fault().replace(controller=name).astype(jnp.float64)
        model, g, ctrl = sc.model, sc.gains, sc.controller
        plant = _quiet(model)
        for t in (0.7, 12.0, 30.0):
            x, ref = _state_near_reference(t, rng)
            state = _some_state(name, rng)
            delta, _ = ctrl.step(g, model, state, t, x, ref, 1e-3)
            xdot = lv.dynamics(t, x, delta, plant)
            x2, x2_dot = jax.jvp(lv.euler_rates, (x,), (xdot,))
            s = g.c * (x[:3] - ref.x1d) + x2 - ref.dx1d
            s_dot = g.c * (x2 - ref.dx1d) + x2_dot - ref.ddx1d
            np.testing.assert_allclose(ctrl.surface(g, model, state, t, x, ref), s, rtol=1e-12)
            sig = np.sign(s) * np.sqrt(np.abs(s))
            if name == "smc":
                expected = -g.k * np.sign(s)
            elif name == "smc-bl":
                expected = -g.k * np.clip(s / g.switching.eps, -1, 1)
            elif name == "sta":
                expected = -g.lam * sig + state.nu
            else:
                terms = lv.tracking_terms(model, t, x, ref)
                lam_in = fuzzy_input(terms, state.x2_dot) / g.scale
                d2 = np.sum((np.asarray(lam_in)[None] - np.asarray(g.centres)) ** 2, axis=1)
                memb = np.exp(-d2 / np.asarray(g.widths) ** 2)
                ss = np.sum((memb / memb.sum()) ** 2)
                expected = (
                    -g.lam * sig
                    + state.nu
                    - 0.5 * s * state.p_hat * ss
                    - 0.5 * s
                    - state.d_hat
                    - terms.g(state.theta_hat)
                )
            np.testing.assert_allclose(s_dot, expected, rtol=1e-8, atol=1e-12)


def test_adaptive_laws_advance_as_eqs_18_to_20():
    rng = np.random.default_rng(4)
    with jax.enable_x64(True):
        sc = lvs.multi_fault().astype(jnp.float64)
        g, model, ctrl, dt = sc.gains, sc.model, sc.controller, 1e-3
        t = 10.0
        x, ref = _state_near_reference(t, rng)
        state = _some_state("adaptive-sta", rng)
        delta, new = ctrl.step(g, model, state, t, x, ref, dt)
        terms = lv.tracking_terms(model, t, x, ref)
        s = np.asarray(terms.e1 + terms.e2)
        # G = f2 B = Z J⁻¹ B built as a matrix, independently of the component-wise code.
        G = (
            np.asarray(lv.kinematics_matrix(x[:3]))
            * np.asarray(lv.control_effectiveness(model) / model.inertia)[None, :]
        )
        np.testing.assert_allclose(new.theta_hat - state.theta_hat, dt * G.T @ s, rtol=1e-10)
        np.testing.assert_allclose(new.d_hat - state.d_hat, dt * s, rtol=1e-12)
        np.testing.assert_allclose(new.nu - state.nu, -dt * g.alpha * np.sign(s), rtol=1e-12)
        basis = fuzzy.basis(fuzzy_input(terms, state.x2_dot) / g.scale, g.centres, g.widths)
        np.testing.assert_allclose(
            new.p_hat - state.p_hat, dt * s * s * np.sum(basis**2), rtol=1e-10
        )
        # The next Λ uses the model's prediction ẋ2 = f1 + f2 B δ.
        np.testing.assert_allclose(
            new.x2_dot, terms.f1 + G @ np.asarray(delta), rtol=1e-10, atol=1e-14
        )


def test_fuzzy_basis_is_normalised_and_safe_far_from_the_rules():
    centres, widths = fuzzy.diagonal_rules(18, m=9)
    lam = jnp.linspace(-1.0, 1.0, 18)
    s = fuzzy.basis(lam, centres, widths)
    assert s.shape == (9,) and float(jnp.sum(s)) == pytest.approx(1.0, abs=1e-6)
    with jax.enable_x64(True):
        d2 = np.sum((np.asarray(lam, np.float64)[None] - np.asarray(centres, np.float64)) ** 2, 1)
        naive = np.exp(-d2 / 4.0) / np.exp(-d2 / 4.0).sum()
    np.testing.assert_allclose(s, naive, rtol=1e-5)
    far = jnp.full((18,), 60.0, jnp.float32)  # every membership underflows in float32
    assert float(jnp.max(jnp.exp(-jnp.sum((far[None] - centres) ** 2, 1) / 4.0))) == 0.0
    s_far = fuzzy.basis(far, centres, widths)
    assert np.all(np.isfinite(s_far)) and float(s_far[-1]) == pytest.approx(1.0)
    grad = jax.grad(lambda v: jnp.sum(fuzzy.basis(v, centres, widths) ** 2))(far)
    assert np.all(np.isfinite(grad))


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_gradients_are_finite_at_s_zero(name):
    """At t = 0 the vehicle sits on the reference (s = 0 exactly): |s|^½, sign, sat stay safe."""
    sc = lvs.multi_fault().replace(controller=name)
    ctrl, model = sc.controller, sc.model
    x0 = sc.x0
    ref0 = lv.reference(0.0, x0, sc.ref_params)
    half = x0.at[3].set(1e-3)  # s = 0 on yaw and pitch only

    def loss(gains, x):
        state = ctrl.init(gains, model, 0.0, x, ref0)
        u, new = ctrl.step(gains, model, state, 0.0, x, ref0, 1e-3)
        return jnp.sum(u**2) + sum(jnp.sum(leaf**2) for leaf in jax.tree_util.tree_leaves(new))

    for x in (x0, half):
        assert np.all(np.asarray(ctrl.surface(sc.gains, model, None, 0.0, x, ref0))[1:] == 0.0)
        grads = jax.grad(loss)(sc.gains, x)
        for leaf in jax.tree_util.tree_leaves(grads):
            assert np.all(np.isfinite(leaf))
        gx = jax.grad(loss, argnums=1)(sc.gains, x)
        assert np.all(np.isfinite(gx))


def _numpy_dynamics(t, x, u, p):
    """Eqs. (2)-(4) written again in NumPy, as a slow reference independent of the JAX plant."""
    phi, psi = x[0], x[1]
    z = np.array(
        [
            [1, np.tan(psi) * np.sin(phi), np.tan(psi) * np.cos(phi)],
            [0, np.cos(phi), -np.sin(phi)],
            [0, np.sin(phi) / np.cos(psi), np.cos(phi) / np.cos(psi)],
        ]
    )
    j = np.asarray(p.inertia)
    b = -float(p.thrust) * np.array(
        [
            4 * float(p.R) + 2 * float(p.r),
            3 * (float(p.x_r) - float(p.x_z)),
            3 * (float(p.x_r) - float(p.x_z)),
        ]
    )
    d = 0.05 * np.array([np.sin(t), np.cos(2 * t), np.sin(3 * t)])
    w = x[3:]
    return np.concatenate([z @ w, (-np.cross(w, j * w) + b * u + d) / j])


def test_faulted_closed_loop_agrees_with_solve_ivp():
    """adaptive-sta through bias, lock-in-place and loss faults: the rollout (RK4, 1 ms, ZOH) and
    DOP853 at rtol 1e-12 on each held-input interval give the same trajectory."""
    with jax.enable_x64(True):  # the faults built in float64 too: onsets exact, not float32's
        faults = lv.FaultSchedule.of(
            lv.bias("core1", deg=-1.0, onset=0.05),
            lv.stuck("booster4", onset=0.1),
            lv.loss("booster2", efficiency=0.5, onset=0.15),
        )
        sc = lvs.multi_fault().replace(t_final=0.25)
        sc = sc.replace(params=sc.params.replace(faults=faults)).astype(jnp.float64)
        tr = js.simulate(sc, log_every=1)
        p, ctrl, dt = sc.params, sc.controller, sc.dt
        step = jax.jit(ctrl.step)
        actuate = jax.jit(lv.actuate)
        x = np.asarray(sc.x0)
        ref = lv.reference(0.0, x, sc.ref_params)
        cstate = ctrl.init(sc.gains, sc.model, 0.0, jnp.asarray(x), ref)
        astate = lv.actuator_init(p, sc.x0)
        xs = [x]
        for k in range(sc.n_steps):
            t = k * dt
            ref = lv.reference(t, x, sc.ref_params)
            u_cmd, cstate = step(sc.gains, sc.model, cstate, t, jnp.asarray(x), ref, dt)
            u, astate = actuate(t, u_cmd, astate, p)
            u = np.asarray(u)
            sol = solve_ivp(
                lambda tt, xx, u=u: _numpy_dynamics(tt, xx, u, p),
                (t, t + dt),
                x,
                method="DOP853",
                rtol=1e-12,
                atol=1e-15,
            )
            x = sol.y[:, -1]
            xs.append(x)
    xs = np.asarray(xs)
    assert not tr.failed
    # The faults matter here: the errors they cause exceed the tolerance by orders of magnitude.
    assert np.abs(tr.e).max() > 1e-7
    # Observed 3e-13 (RK4 local error h⁵ x⁽⁵⁾ per 1 ms step, amplified by the loop): 30x margin.
    np.testing.assert_allclose(tr.x, xs, rtol=0, atol=1e-11)


@pytest.mark.parametrize("name", NAMES)
def test_paper_scenario_first_fault_is_absorbed(name):
    """§3.1 up to 22 s: no divergence and sub-milliradian errors through the 20 s faults."""
    sc = js.scenarios.override(lvs.multi_fault(), "t_final", 22.0).replace(controller=name)
    tr = js.simulate(sc, log_every=10)
    assert not tr.failed
    after = (tr.t >= 20.0) & (tr.t <= 22.0)
    peak = np.abs(tr.e[after]).max(axis=0)
    assert np.all(peak < 1e-3), peak
    assert bool(sc.success({"peak": np.abs(tr.e).max(axis=0)}))


def test_gains_validate():
    for _, ctrl in lvs.CONTROLLERS:
        ctrl.default_gains(lvs.TASK).validate()
    assert tuple(n for n, _ in lvs.CONTROLLERS) == NAMES
    g = dict(lvs.CONTROLLERS)["adaptive-sta"].default_gains(lvs.TASK)
    assert g.centres.shape == (9, 18) and g.widths.shape == (9,)
    with pytest.raises(ValueError, match="lam"):
        g.replace(lam=jnp.asarray([88.0, -1.0, 88.0])).validate()
    with pytest.raises(ValueError, match="centres"):
        g.replace(centres=jnp.zeros((9, 5))).validate()
    bl = dict(lvs.CONTROLLERS)["smc-bl"].default_gains(lvs.TASK)
    with pytest.raises(ValueError, match=r"switching\.eps"):
        bl.replace(switching=bl.switching.replace(eps=jnp.zeros(3))).validate()
    with pytest.raises(ValueError, match="task"):
        dict(lvs.CONTROLLERS)["sta"].default_gains("hypersonic")
