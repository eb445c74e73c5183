"""Paper D controllers: sliding-mode algebra, MPC matrices, closed loops, SciPy, gradients."""

from functools import partial
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

import jaxsmc as js
from jaxsmc.controllers.switching import Switching
from jaxsmc.metrics import IntegralErrors, PeakError
from jaxsmc.sim.rollout import rollout
from jaxsmc.systems.flexible_arm import controllers as fc
from jaxsmc.systems.flexible_arm import mpc as fm
from jaxsmc.systems.flexible_arm import plant as fa

NAMES = ("smc", "sosmc", "asmc", "asosmc", "mpc")
TASKS = ("regulation", "tracking")
SCENARIO = {"regulation": "flexarm-regulation", "tracking": "flexarm-tracking"}


def _scenario(task, name, **changes):
    sc = js.scenarios.get(SCENARIO[task])
    ctrl = sc.controller_named(name)
    return sc.replace(controller=ctrl, gains=ctrl.default_gains(task), **changes)


def _b64(p):
    """b1..b10 in NumPy float64 straight from the physical parameters (eqs. (7)-(10))."""
    J11, J12, J21, J22 = (float(getattr(p, k)) for k in ("J11", "J12", "J21", "J22"))
    Ks1, Ks2 = float(p.Ks1), float(p.Ks2)
    return np.array(
        [
            float(p.B11) / J11,
            Ks1 / J11,
            float(p.Ktg1) / J11,
            Ks1 * (1 / J11 + 1 / J12),
            Ks2 / J21,
            float(p.Ktg2) / J21,
            float(p.B21) / J21,
            Ks2 * (1 / J21 + 1 / J22),
            float(p.B22h) / J21,
            float(p.B22) * (1 / J21 + 1 / J22),
        ]
    )


def test_default_gains_are_the_papers():
    g = fc.SOSMC.default_gains("tracking")
    assert (g.k11, g.k12, g.k21, g.k22) == (200.0, 170.0, 170.0, 150.0)
    assert (g.a11, g.a12, g.a21, g.a22) == (0.5, 0.3, 0.5, 0.3)
    g = fc.ASOSMC.default_gains("regulation")
    assert (g.k11, g.k12, g.k21, g.k22) == (100.0, 95.0, 100.0, 150.0)
    assert (g.c1, g.c2, g.c3, g.c4, g.a12, g.a22) == (3.0, 2.0, 3.0, 2.0, 0.1, 0.1)
    np.testing.assert_array_equal(g.gamma, [10, 10, 10, 10, 100, 100, 10, 100])
    assert fc.SMC.default_gains("tracking").k1 == 100.0
    m = fm.MPC.default_gains("tracking")
    assert (m.np_, m.nc) == (10, 2)
    for ctrl in (fc.SMC, fc.SOSMC, fc.ASMC, fc.ASOSMC, fm.MPC):
        for task in TASKS:
            ctrl.default_gains(task).validate()
        with pytest.raises(ValueError, match="task"):
            ctrl.default_gains("hover")


@pytest.mark.parametrize(
    "gains,change,field",
    [
        (fc.SMC.default_gains(), dict(k1=-1.0), "SMCGains.k1"),
        (fc.SMC.default_gains(), dict(c3=0.0), "SMCGains.c3"),
        (fc.SMC.default_gains(), dict(a12=1.0), "SMCGains.a12"),
        (
            fc.SMC.default_gains(),
            dict(switching=Switching("smooth", 0.2)),
            "SMCGains.switching.kind",
        ),
        (fc.SMC.default_gains(), dict(switching=Switching("sat", 0.0)), "SMCGains.switching.eps"),
        (fc.SOSMC.default_gains(), dict(k22=0.0), "SOSMCGains.k22"),
        (fc.ASMC.default_gains(), dict(gamma=jnp.ones(7)), "ASMCGains.gamma"),
        (fc.ASOSMC.default_gains(), dict(gamma=-jnp.ones(8)), "ASOSMCGains.gamma"),
        (fc.ASOSMC.default_gains(), dict(estimate_init="guess"), "ASOSMCGains.estimate_init"),
        (fc.ASOSMC.default_gains(), dict(a22=1.0), "ASOSMCGains.a22"),
        (fm.MPC.default_gains(), dict(r=jnp.zeros(2)), "MPCGains.r"),
        (fm.MPC.default_gains(), dict(q=jnp.ones(3)), "MPCGains.q"),
        (fm.MPC.default_gains(), dict(nc=11), "MPCGains.nc"),
        (fm.MPC.default_gains(), dict(ts=0.0), "MPCGains.ts"),
        (fm.MPC.default_gains(), dict(preview="oracle"), "MPCGains.preview"),
    ],
)
def test_validate_names_the_field(gains, change, field):
    with pytest.raises(ValueError, match=field):
        gains.replace(**change).validate()


@partial(jax.jit, static_argnums=0)
def _sdot(ctrl, g, p, state, t, x, rp):
    """(s, ṡ, u, new state) along the true dynamics: ṡ = ∂s/∂x ẋ + ∂s/∂t (reference)."""
    ref = fa.reference(t, x, rp)
    u, new = ctrl.step(g, p, state, t, x, ref, 1e-3)

    def s_of(xx, tt):
        return ctrl.surface(g, p, state, tt, xx, fa.reference(tt, xx, rp))

    s, sdot = jax.jvp(s_of, (x, t), (fa.dynamics(t, x, u, p), jnp.ones_like(t)))
    return s, sdot, u, new


def _test_reference(task):
    amp = jnp.array([0.2, 0.3]) * (task == "tracking")
    return fa.RefParams(amp=amp, omega=jnp.array([3.0, 2.0]))


@pytest.mark.parametrize("task", TASKS)
def test_laws_impose_the_reaching_dynamics(task):
    """Nominal plant, no disturbance: SMC gives ṡ = −k sign(s) (eq. (32)), the super-twisting laws
    ṡ = −k_i1 |s|^½ sign(s) − k_i2 ∫sign(s) (eq. (17)); the drift brackets of eq. (31) cancel."""
    rng = np.random.default_rng(4)
    with jax.enable_x64(True):
        p = fa.Params(dist_amp=jnp.zeros(2))
        rp = _test_reference(task)
        for _ in range(3):
            x = jnp.asarray(rng.normal(size=8) * 0.2)
            t = jnp.float64(rng.uniform(0, 3))
            g = fc.SMC.default_gains(task)
            s, sdot, _, _ = _sdot(fc.SMC, g, p, fc.FlexState(), t, x, rp)
            np.testing.assert_allclose(sdot, -np.array([g.k1, g.k2]) * np.sign(s), rtol=1e-9)
            g = fc.SOSMC.default_gains(task)
            z = jnp.asarray(rng.normal(size=2))
            s, sdot, _, new = _sdot(fc.SOSMC, g, p, fc.FlexState(z=z), t, x, rp)
            k1, k2 = np.array([g.k11, g.k21]), np.array([g.k12, g.k22])
            expect = -k1 * np.sqrt(np.abs(s)) * np.sign(s) - k2 * z
            np.testing.assert_allclose(sdot, expect, rtol=1e-9, atol=1e-9)
            np.testing.assert_allclose(new.z, z + 1e-3 * np.sign(s), rtol=1e-12)


@pytest.mark.parametrize("name", ["asmc", "asosmc"])
@pytest.mark.parametrize("task", TASKS)
def test_adaptive_law_makes_the_lyapunov_function_decrease(name, task):
    """With estimates b̂ ≠ b, V = s²/2 + Σ (b − b̂)²/(2γ) (eq. (39)) has V̇ = −s v(s) (eqs. (38)-(40)),
    v the reaching term: the update law cancels every estimation-error term."""
    rng = np.random.default_rng(5)
    ctrl = dict(asmc=fc.ASMC, asosmc=fc.ASOSMC)[name]
    with jax.enable_x64(True):
        p = fa.Params(dist_amp=jnp.zeros(2))
        g = ctrl.default_gains(task)
        rp = _test_reference(task)
        b_true = np.asarray(fa.b_coefficients(p))[list(fc.ESTIMATED)]
        for _ in range(3):
            x = jnp.asarray(rng.normal(size=8) * 0.2)
            t = jnp.float64(rng.uniform(0, 3))
            bhat = jnp.asarray(b_true * rng.uniform(0.0, 2.0, 8))
            z = jnp.asarray(rng.normal(size=2)) if name == "asosmc" else None
            s, sdot, _, new = _sdot(ctrl, g, p, fc.FlexState(z=z, bhat=bhat), t, x, rp)
            bhat_dot = (np.asarray(new.bhat) - np.asarray(bhat)) / 1e-3
            # V̇1 = s11 ṡ11 − Σ_{b1,b2,b4} b̃ b̂'/γ, V̇2 = s12 ṡ12 − Σ_{b5..b10} b̃ b̂'/γ
            s_np, sd = np.asarray(s), np.asarray(sdot)
            terms = (b_true - np.asarray(bhat)) * bhat_dot / np.asarray(g.gamma)
            v1 = s_np[0] * sd[0] - terms[:3].sum()
            v2 = s_np[1] * sd[1] - terms[3:].sum()
            if name == "asmc":
                v = np.array([g.k1, g.k2]) * np.sign(s_np)
            else:
                v = np.array([g.k11, g.k21]) * np.sqrt(np.abs(s_np)) * np.sign(s_np) + np.array(
                    [g.k12, g.k22]
                ) * np.asarray(z)
            np.testing.assert_allclose([v1, v2], -s_np * v, rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("task", TASKS)
def test_sliding_dynamics_are_stable(task):
    """On s = 0 (equivalent control) the remaining closed-loop modes are stable. With the paper's
    regulation gains stage 1 keeps a lightly damped 16 rad/s deflection mode (Re ≈ −0.05/s)."""
    with jax.enable_x64(True):
        p = fa.Params()
        g = fc.SMC.default_gains(task)
        zero = fa.Reference(jnp.zeros(2), jnp.zeros(2), jnp.zeros(2))

        def u_eq(x):
            _, f, pp = fc.sliding_terms(g, fa.b_coefficients(p), x, zero)
            return -f / pp

        A, B = fa.linear_model(p)
        Acl = np.asarray(A + B @ jax.jit(jax.jacobian(u_eq))(jnp.zeros(8)))
    for blk in (slice(0, 4), slice(4, 8)):
        ev = np.linalg.eigvals(Acl[blk, blk])
        ev = ev[np.abs(ev) > 1e-9]  # the one mode ṡ = 0 leaves (s itself)
        assert len(ev) == 3 and np.all(ev.real < 0), ev
    if task == "regulation":
        slow = np.linalg.eigvals(Acl[:4, :4])
        assert np.abs(slow.real[np.abs(slow.imag) > 1]).max() < 0.1


def test_mpc_prediction_matrices_and_optimum():
    with jax.enable_x64(True):
        p = fa.Params()
        g = fm.MPC.default_gains().replace(q=jnp.array([1.0, 0.5, 2.0, 1.0]))
        A, B = (np.asarray(m) for m in fa.linear_model(p))
        Ad, Bd = (np.asarray(m) for m in jax.jit(fm.discretise, static_argnums=2)(A, B, g.ts))
        M = expm(np.block([[A, B], [np.zeros((2, 10))]]) * g.ts)
        np.testing.assert_allclose(Ad, M[:8, :8], rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(Bd, M[:8, 8:], rtol=1e-10, atol=1e-12)
        C = np.eye(8)[list(fm.OUTPUTS)]
        pm = jax.jit(fm.prediction_matrices, static_argnums=(3, 4))
        F, Phi = (np.asarray(m) for m in pm(Ad, Bd, C, g.np_, g.nc))
        assert F.shape == (40, 12) and Phi.shape == (40, 4)
        rng = np.random.default_rng(6)
        x_prev, u_prev = rng.normal(size=8), rng.normal(size=2)
        dU = rng.normal(size=4)
        # Predicted outputs by stepping the plant itself: x(k) comes from x(k−1) under u(k−1),
        # then the increments Δu act over Nc samples and the input is held.
        x = Ad @ x_prev + Bd @ u_prev
        xa = np.r_[x - x_prev, C @ x]
        ys, xk, uk = [], x, u_prev
        for i in range(g.np_):
            if i < g.nc:
                uk = uk + dU[2 * i : 2 * i + 2]
            xk = Ad @ xk + Bd @ uk
            ys.append(C @ xk)
        np.testing.assert_allclose(F @ xa + Phi @ dU, np.concatenate(ys), rtol=1e-9, atol=1e-9)
        # The first move of eq. (46) minimises the weighted cost (direct least squares).
        st = jax.jit(fm.MPC.init)(g, p, 0.0, jnp.asarray(x_prev), None)
        ref = fa.Reference(jnp.array([0.1, -0.2]), jnp.zeros(2), jnp.zeros(2))
        rs = np.tile([0.1, 0.0, -0.2, 0.0], g.np_)
        w = np.sqrt(np.tile(np.asarray(g.q), g.np_))
        lhs = np.vstack([w[:, None] * Phi, np.diag(np.sqrt(np.tile(np.asarray(g.r), g.nc)))])
        rhs = np.r_[w * (rs - F @ xa), np.zeros(4)]
        dU_star = np.linalg.lstsq(lhs, rhs, rcond=None)[0]
        st = st.replace(u=jnp.asarray(u_prev))
        step = jax.jit(fm.MPC.step)
        u, new = step(g, p, st, 0.0, jnp.asarray(x), ref, 1e-3)
        np.testing.assert_allclose(np.asarray(u) - u_prev, dU_star[:2], rtol=1e-8, atol=1e-10)
        # Between MPC samples (ts = 10 ms, called every 1 ms) the current is held.
        u2, new2 = step(g, p, new, 1e-3, jnp.asarray(x) + 1.0, ref, 1e-3)
        np.testing.assert_array_equal(u2, u)
        u3, _ = step(g, p, new2, 1e-2, jnp.asarray(x) + 1.0, ref, 1e-3)
        assert np.all(np.asarray(u3) != np.asarray(u))


_LAST_SECOND = (IntegralErrors(), PeakError(windows=((3.0, 4.0),)))


@pytest.mark.parametrize("name", NAMES)
def test_nominal_closed_loop_converges(name):
    """Paper gains, nominal plant with the default disturbance, 4 s: drive-angle errors over the
    last second below 10 % of the initial error (regulation) or 20 % of the 0.2 rad amplitude
    (tracking); deflections below their initial values (regulation) or 0.03 rad (tracking).
    Both tasks run in one vmapped rollout (they differ only in leaves)."""
    reg, trk = (_scenario(task, name, t_final=4.0) for task in TASKS)
    leaves = ("params", "model", "gains", "ref_params", "x0")
    both = jax.tree_util.tree_map(
        lambda a, b: jnp.stack([jnp.asarray(a), jnp.asarray(b)]),
        {k: getattr(reg, k) for k in leaves},
        {k: getattr(trk, k) for k in leaves},
    )
    res = jax.jit(jax.vmap(lambda d: rollout(reg.replace(**d), metrics=_LAST_SECOND)))(both)
    np.testing.assert_array_equal(res.fail_step, [-1, -1])
    last = np.asarray(res.metrics["peak_windows"][:, 0])
    x0 = np.asarray(reg.x0)[[0, 1, 4, 5]]
    assert np.all(last[0, [0, 2]] < 0.1 * x0[[0, 2]]), last[0]
    assert np.all(last[0, [1, 3]] < x0[[1, 3]]), last[0]
    assert np.all(last[1, [0, 2]] < 0.04), last[1]
    assert np.all(last[1, [1, 3]] < 0.03), last[1]


def _rhs(p):
    """ẋ of eqs. (11)-(12) in NumPy, from the physical parameters (independent of the package)."""
    b1, b2, b3, b4, b5, b6, b7, b8, b9, b10 = _b64(p)
    amp, w, ph = (np.asarray(v, np.float64) for v in (p.dist_amp, p.dist_freq, p.dist_phase))

    def f(t, x, u):
        i = u + amp * np.sin(w * t + ph)
        return np.array(
            [
                x[2],
                x[3],
                -b1 * x[2] + b2 * x[1] + b3 * i[0],
                b1 * x[2] - b4 * x[1] - b3 * i[0],
                x[6],
                x[7],
                -b7 * x[6] + b5 * x[5] + b9 * x[7] + b6 * i[1],
                b7 * x[6] - b8 * x[5] - b10 * x[7] - b6 * i[1],
            ]
        )

    return f


def _controller_step(sc, h):
    """The scenario's controller at time t on state y, reference included, jitted."""

    def step(cs, t, y):
        ref = sc.reference(t, y, sc.ref_params)
        return sc.controller.step(sc.gains, sc.model, cs, t, y, ref, h)

    return jax.jit(step)


def _controller_init(sc):
    def init(sc):
        t0 = jnp.zeros((), sc.x0.dtype)
        ref0 = sc.reference(t0, sc.x0, sc.ref_params)
        return sc.controller.init(sc.gains, sc.model, t0, sc.x0, ref0)

    return jax.jit(init)(sc)


def _solve_ivp_closed_loop(sc, n_ctrl, h):
    f = _rhs(sc.params)
    step = _controller_step(sc, h)
    x = np.asarray(sc.x0, np.float64)
    cs = _controller_init(sc)
    xs = [x]
    for k in range(n_ctrl):
        t = jnp.float64(k * h)
        y = jnp.asarray(x)
        u, cs = step(cs, t, y)
        sol = solve_ivp(
            f,
            (k * h, (k + 1) * h),
            x,
            args=(np.asarray(u),),
            method="DOP853",
            rtol=1e-12,
            atol=1e-12,
        )
        x = sol.y[:, -1]
        xs.append(x)
    return np.array(xs)


def _logged_rollout(sc):
    res = jax.jit(lambda s: rollout(s, metrics=(IntegralErrors(),), log_every=10))(sc)
    return {k: np.asarray(v) for k, v in res.log.items() if k in ("t", "x", "u")}


# Every law on regulation; the reference paths (eqs. (31)-(33), MPC set point) on tracking.
IVP_CASES = [("regulation", n) for n in NAMES if n != "mpc"] + [
    ("tracking", n) for n in ("asmc", "asosmc", "mpc")
]


@pytest.mark.parametrize("task,name", IVP_CASES)
def test_closed_loop_matches_solve_ivp(task, name):
    """RK4 at 0.1 ms with the 1 ms zero-order-hold control vs SciPy DOP853 (rtol 1e-12) with the
    same jax controller evaluated on SciPy's state: agreement to 1e-6 in float64. (At the scenarios'
    dt = 1 ms RK4 is only ~1e-3 accurate: the drive-2 pole at −521/s gives λ·dt ≈ 0.5.)

    The sampled super-twisting loops enter a period-2 discretisation chattering once s ≈ 0, in which
    any 1e-10 difference grows ×10 per sample; ASOSMC tracking gets there at 0.06 s, so its
    closed-loop comparison stops at 0.05 s (``test_asosmc_shadowing`` covers the long horizon)."""
    T = 0.05 if (task, name) == ("tracking", "asosmc") else 0.2
    with jax.enable_x64(True):
        sc = _scenario(task, name, t_final=T, dt=1e-4).astype(jnp.float64)
        x = _logged_rollout(sc)["x"]
        ref = _solve_ivp_closed_loop(sc, int(round(T / 1e-3)), 1e-3)
    assert x.shape == ref.shape
    np.testing.assert_allclose(x, ref, rtol=0, atol=1e-6)


def test_asosmc_shadowing_over_the_chattering_regime():
    """Sample by sample over 0.3 s of ASOSMC tracking (chattering from 0.06 s): the jax controller
    replayed on the rollout's states gives its logged inputs, and SciPy from each logged state under
    the logged input reaches the next logged state (RK4 at 0.1 ms: ~2e-8 per 1 ms interval)."""
    with jax.enable_x64(True):
        sc = _scenario("tracking", "asosmc", t_final=0.3, dt=1e-4).astype(jnp.float64)
        tr = SimpleNamespace(**_logged_rollout(sc))
        f = _rhs(sc.params)
        step = _controller_step(sc, 1e-3)
        cs = _controller_init(sc)
        for k in range(len(tr.t) - 1):
            t = jnp.float64(k * 1e-3)
            y = jnp.asarray(tr.x[k])
            u, cs = step(cs, t, y)
            np.testing.assert_allclose(u, tr.u[k], rtol=1e-12, atol=1e-12)
            sol = solve_ivp(
                f,
                (k * 1e-3, (k + 1) * 1e-3),
                tr.x[k],
                args=(tr.u[k],),
                method="DOP853",
                rtol=1e-12,
                atol=1e-12,
            )
            np.testing.assert_allclose(sol.y[:, -1], tr.x[k + 1], rtol=0, atol=1e-7)


def _ise(sc, gains, n_steps):
    """Σ e² dt over ``n_steps`` control periods: controller + Euler plant step in one small scan."""
    p, dt = sc.params, sc.dt
    ref0 = sc.reference(0.0, sc.x0, sc.ref_params)
    cs0 = sc.controller.init(gains, sc.model, 0.0, sc.x0, ref0)

    def body(carry, k):
        x, cs = carry
        t = k * dt
        ref = sc.reference(t, x, sc.ref_params)
        u, cs = sc.controller.step(gains, sc.model, cs, t, x, ref, dt)
        e = sc.plant.error(x, ref, p)
        return (x + dt * sc.plant.dynamics(t, x, u, p), cs), jnp.sum(e * e) * dt

    _, cost = jax.lax.scan(body, (sc.x0, cs0), jnp.arange(n_steps))
    return jnp.sum(cost)


@pytest.mark.parametrize("name", NAMES)
def test_gradient_of_cost_wrt_gains_is_finite(name):
    """d ISE / d gains over 0.2 s of tracking, through the switching, the |s|^½ at s = 0, the
    adaptive laws and the MPC's matrix exponential and solve."""
    sc = _scenario("tracking", name)
    grad_fn = jax.jit(jax.grad(lambda g, s: _ise(s, g, 200)))
    leaves = jax.tree_util.tree_leaves(grad_fn(sc.gains, sc))
    assert leaves and all(bool(jnp.all(jnp.isfinite(v))) for v in leaves)
    assert any(float(jnp.max(jnp.abs(v))) > 0 for v in leaves)
    # At rest on the reference without disturbance s = 0 at every sample: still finite.
    rest = sc.replace(
        params=sc.params.replace(dist_amp=jnp.zeros(2)),
        ref_params=sc.ref_params.replace(amp=jnp.zeros(2)),
    )
    leaves = jax.tree_util.tree_leaves(grad_fn(sc.gains, rest))
    assert all(bool(jnp.all(jnp.isfinite(v))) for v in leaves)


def test_model_initialised_estimates_reproduce_the_nominal_laws():
    """estimate_init='model' makes the first ASMC/ASOSMC inputs those of SMC/SOSMC."""
    sc = js.scenarios.get("flexarm-regulation")
    x0, ref = sc.x0, sc.reference(0.0, sc.x0, sc.ref_params)

    @partial(jax.jit, static_argnums=0)
    def first_input(ctrl, g):
        return ctrl.step(g, sc.model, ctrl.init(g, sc.model, 0.0, x0, ref), 0.0, x0, ref, 1e-3)[0]

    for plain, adaptive in ((fc.SMC, fc.ASMC), (fc.SOSMC, fc.ASOSMC)):
        g = adaptive.default_gains("regulation").replace(estimate_init="model")
        u_a = first_input(adaptive, g)
        u_p = first_input(plain, plain.default_gains("regulation"))
        np.testing.assert_allclose(u_a, u_p, rtol=1e-5)
    g = fc.ASMC.default_gains("regulation")
    np.testing.assert_array_equal(fc.ASMC.init(g, sc.model, 0.0, x0, ref).bhat, np.zeros(8))
