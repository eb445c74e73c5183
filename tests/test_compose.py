"""Composite controllers (cascade, every), the MPC on `every`, and the exact clock of a sample.

The two-loop toy: the double integrator of `toy` (ẋ1 = x2, ẋ2 = (u + d sin wt)/m); an outer PI law
on the position error commands a velocity, an inner PI law on the velocity error gives the force.
"""

import jax
import jax.extend
import jax.numpy as jnp
import numpy as np
import pytest
import toy

import jaxsmc as js
from jaxsmc.controllers.compose import CascadeGains, cascade, every
from jaxsmc.metrics import IntegralErrors
from jaxsmc.pytree import pytree_dataclass
from jaxsmc.sim import batch
from jaxsmc.sim.rollout import rollout
from jaxsmc.sim.system import Controller


@pytree_dataclass
class PIGains:
    kp: float = 2.0
    ki: float = 0.0


def _zero(gains, model, t, y, ref):
    return jnp.zeros((), y.dtype)


def _outer_step(g, model, z, t, y, ref, dt):
    e = ref[0] - y[0]
    return (g.kp * e + g.ki * z)[None], z + dt * e


def _inner_step(g, model, w, t, y, ref, dt):
    e = ref[0] - y[1]
    return (model.m * (g.kp * e + g.ki * w))[None], w + dt * e


OUTER = Controller(
    "pos",
    _zero,
    _outer_step,
    PIGains,
    lambda task="": PIGains(2.0, 0.0),
    signals=lambda g, m, z, t, y, ref: {"z": z},
)
INNER = Controller(
    "vel",
    _zero,
    _inner_step,
    PIGains,
    lambda task="": PIGains(40.0, 10.0),
    signals=lambda g, m, w, t, y, ref: {"w": w},
)
GAINS = CascadeGains(PIGains(2.0, 0.0), PIGains(40.0, 10.0))


def _scenario(ctrl, gains=GAINS, **kw):
    base = dict(controller=ctrl, gains=gains, controllers=(), t_final=3.0, ref_params=0.5)
    return toy.scenario(**{**base, **kw})


def test_cascade_inner_tracks_the_outer_command():
    """Zero-order hold at 5 periods: the command is the outer law at each update sample (from the
    logged state), held for 5 periods; the inner loop's velocity follows it, the position the
    reference."""
    with jax.enable_x64(True):
        sc = _scenario(cascade(OUTER, INNER, every=5)).astype(jnp.float64)
        tr = js.simulate(sc)
    cmd = tr.signals["command"][:-1, 0].reshape(-1, 5)
    assert np.all(cmd == cmd[:, :1]), "held between outer updates"
    np.testing.assert_allclose(cmd[:, 0], 2.0 * (0.5 - tr.x[:-1:5, 0]), rtol=0, atol=1e-14)
    assert set(tr.signals) == {"command", "outer.z", "inner.w"}
    # The inner loop tracks each held command: within an outer period its velocity error falls
    # to a fifth, and over the run it is a tenth of the command (disturbance d sin wt included).
    err = np.abs(tr.x[:-1, 1].reshape(-1, 5) - cmd)
    assert err[:, -1].sum() < 0.25 * err[:, 0].sum()
    assert err.sum() < 0.15 * np.abs(cmd).sum()
    assert abs(tr.e[-1, 0]) < 0.01


def test_cascade_linear_hold_ramps_to_each_command():
    with jax.enable_x64(True):
        sc = _scenario(cascade(OUTER, INNER, every=4, hold="linear")).astype(jnp.float64)
        tr = js.simulate(sc)
    ref_in = tr.signals["command"][:-1, 0].reshape(-1, 4)
    fresh = 2.0 * (0.5 - tr.x[:-1:4, 0])  # the outer command computed at each update
    np.testing.assert_allclose(ref_in[:, -1], fresh, rtol=1e-12, atol=1e-14)  # reached at the end
    start = np.concatenate([fresh[:1], fresh[:-1]])
    w = np.arange(1, 5) / 4
    np.testing.assert_allclose(ref_in, (1 - w) * start[:, None] + w * fresh[:, None], atol=1e-13)
    with pytest.raises(ValueError, match="hold must be one of zoh, linear"):
        cascade(OUTER, INNER, hold="cubic")


def test_gradient_reaches_both_loops_and_matches_finite_differences():
    """d ISE / d (outer, inner gains) through a 2-period linear-hold cascade, float64, 1 s: central
    differences agree to 1e-4 relative for every gain of both loops."""
    with jax.enable_x64(True):
        sc = _scenario(cascade(OUTER, INNER, every=2, hold="linear"), t_final=1.0)
        sc = sc.astype(jnp.float64)
        gains = jax.tree_util.tree_map(
            jnp.float64, CascadeGains(PIGains(2.0, 0.5), PIGains(20.0, 5.0))
        )

        @jax.jit
        def cost(g):
            res = rollout(sc.replace(gains=g), metrics=(IntegralErrors(),))
            return res.metrics["ise"][0]

        grad = jax.grad(cost)(gains)
        leaves, tree = jax.tree_util.tree_flatten(gains)
        glv = jax.tree_util.tree_leaves(grad)
        for i, (v, g) in enumerate(zip(leaves, glv, strict=True)):
            h = 1e-5 * abs(float(v))
            plus = [x + h if j == i else x for j, x in enumerate(leaves)]
            minus = [x - h if j == i else x for j, x in enumerate(leaves)]
            fd = (cost(tree.unflatten(plus)) - cost(tree.unflatten(minus))) / (2 * h)
            assert abs(float(g)) > 1e-8, f"gain {i} gets no gradient"
            np.testing.assert_allclose(float(g), float(fd), rtol=1e-4, err_msg=f"gain {i}")


def test_every_holds_its_output_and_equals_the_slower_loop():
    """every(SMC, 4) at a 1-step control period is SMC at a 4-step control period: the same
    states and inputs, held between updates."""
    fast = js.simulate(toy.scenario(controller=every(toy.SMC, 4), controllers=()))
    slow = js.simulate(toy.scenario(control_dt=0.04))
    u = fast.u_cmd[:-1, 0].reshape(-1, 4)
    assert np.all(u == u[:, :1]) and not np.all(u[1:, 0] == u[:-1, 0])
    np.testing.assert_array_equal(fast.x, slow.x)
    np.testing.assert_array_equal(fast.u, slow.u)
    # Called by hand without a clock (periods counted from t), sample by sample: the same inputs.
    sc, ctrl = fast.scenario, fast.scenario.controller
    ref = toy.reference(0.0, None, sc.ref_params)
    step = jax.jit(lambda s, t, y: ctrl.step(sc.gains, sc.model, s, t, y, ref, sc.dt))
    state = ctrl.init(sc.gains, sc.model, 0.0, jnp.asarray(fast.x[0]), ref)
    for j in range(10):
        u, state = step(state, j * sc.dt, jnp.asarray(fast.x[j]))
        np.testing.assert_allclose(u, fast.u_cmd[j], rtol=1e-6, err_msg=f"sample {j}")
    with pytest.raises(ValueError, match="positive whole number"):
        every(toy.SMC, 0)


def _conds_in_loops(jaxpr, in_loop=False):
    """How many cond equations sit inside a scan's body, at any depth."""
    n = 0
    for eqn in jaxpr.eqns:
        n += eqn.primitive.name == "cond" and in_loop
        for sub in jax.extend.core.jaxprs_in_params(eqn.params):
            n += _conds_in_loops(sub, in_loop or eqn.primitive.name == "scan")
    return n


def test_scheduled_update_stays_a_cond_in_a_batch_with_failures():
    """In a vmapped rollout the schedule of every() stays unbatched, so its update is a cond
    that runs only when due, not a select that computes it at every step: the rollout freezes a
    failed sample's floating-point controller state only (with the whole state frozen the
    schedule was batched and the cond became a select). A batch in which samples diverge gives
    each sample the results of its own run."""
    idx = jnp.arange(8)

    def conds(sc):
        run = lambda i: batch.batch_rollout(sc, toy.unstable_sampler, jax.random.key(3), i)  # noqa: E731
        return _conds_in_loops(jax.make_jaxpr(run)(idx).jaxpr)

    sc = toy.scenario(controller=every(toy.SMC, 4), controllers=(), t_final=0.4)
    assert conds(sc) == conds(sc.replace(controller=toy.SMC)) + 1  # the tick's and every()'s
    res, _ = batch.batch_rollout(sc, toy.unstable_sampler, jax.random.key(3), idx)
    fail = np.asarray(res.fail_step)
    assert np.any(fail >= 0) and np.any(fail < 0)  # both kinds of sample in the batch
    for i in range(8):
        alone = js.simulate(batch.draw(sc, toy.unstable_sampler, jax.random.key(3), i), None)
        assert alone.fail_step == fail[i]
        for k, v in alone.metrics.items():
            np.testing.assert_allclose(np.asarray(res.metrics[k])[i], v, rtol=1e-5, atol=0)


def test_mpc_updates_every_ts_on_every():
    sc = js.scenarios.get("flexarm-regulation", controller="mpc", t_final=0.05)
    tr = js.simulate(sc)
    u = tr.u_cmd[:-1].reshape(-1, 10, 2)  # ts = 10 ms, control every 1 ms
    assert np.all(u == u[:, :1]) and not np.all(u[1:, 0] == u[:-1, 0])
    bad = sc.replace(gains=sc.gains.replace(ts=0.0105))
    with pytest.raises(ValueError, match="MPCGains.ts must be a whole multiple"):
        js.simulate(bad)


# -- the clock: exact time to go ----------------------------------------------------------------


def _clock_init(gains, model, t, y, ref, clock):
    return {"k": clock.k, "t": clock.t, "t_go": clock.t_go, "t_arg": t}


def _clock_step(gains, model, state, t, y, ref, dt, clock):
    u = -gains.c * y[1:] - gains.k * (y[:1] - ref)
    return u, {"k": clock.k, "t": clock.t, "t_go": clock.t_go, "t_arg": t}


CLOCKED = Controller(
    "clocked",
    _clock_init,
    _clock_step,
    toy.ToyGains,
    lambda task="": toy.ToyGains(),
    signals=lambda g, m, s, t, y, ref: s,
    uses_clock=True,
)


def test_time_to_go_is_exact_in_float32_at_2000_s():
    """In float32 at t ≈ 2000 s, t_go = (N − k)·dt from integers equals the float64 value to the
    float32 resolution of t_go itself; t_final − t does not (its error is ulp(2000) ≈ 1.2e-4)."""
    dt, tf = 0.1, 2000.0
    sc = toy.scenario(
        controller=CLOCKED, controllers=(), t_final=tf, dt=dt, metrics=(IntegralErrors(),)
    )
    tr = js.simulate(sc, log_every=1)
    s = tr.signals
    assert s["t_go"].dtype == np.float32
    k = s["k"][:-1].astype(np.int64)
    np.testing.assert_array_equal(k, np.arange(sc.n_steps))
    np.testing.assert_array_equal(s["t"], s["t_arg"])  # the clock's t is the step's t
    exact = (sc.n_steps - k) * dt  # float64
    t_go = s["t_go"][:-1].astype(np.float64)
    assert np.all(np.abs(t_go - exact) <= np.spacing(s["t_go"][:-1]))
    naive = (np.float32(tf) - s["t"][:-1]).astype(np.float64)
    assert np.max(np.abs(naive - exact) / exact) > 1e-5  # what a float32 t_final − t gives
    # Composites forward the clock to the loops that take it: every 3rd sample here.
    sc3 = sc.replace(controller=every(CLOCKED, 3), t_final=0.6)
    s3 = js.simulate(sc3).signals
    np.testing.assert_array_equal(s3["k"][:-1], 3 * (np.arange(6) // 3))
    np.testing.assert_allclose(s3["t_go"], (6 - s3["k"]) * dt, rtol=1e-6)
