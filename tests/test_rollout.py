import jax
import jax.numpy as jnp
import numpy as np
import pytest
import toy

import jaxsmc as js
from jaxsmc.metrics import DEFAULT_METRICS, evaluate
from jaxsmc.sim.integrators import euler, rk4


def _oscillator(t, x, u, p):
    return jnp.stack([x[1], -x[0]])


@pytest.mark.parametrize("method,order", [(rk4, 4), (euler, 1)])
def test_integrator_order(method, order):
    """Global error against the closed form cos t shrinks as dt^order."""
    with jax.enable_x64(True):
        errs = []
        for n in (50, 100):
            dt = 1.0 / n
            x = jnp.array([1.0, 0.0])
            for k in range(n):
                x = method(_oscillator, k * dt, x, None, None, dt)
            errs.append(abs(float(x[0]) - np.cos(1.0)))
    assert np.log2(errs[0] / errs[1]) == pytest.approx(order, abs=0.15)


def test_rollout_tracks_and_streaming_metrics_match_pure():
    with jax.enable_x64(True):
        sc = toy.scenario().astype(jnp.float64)
        tr = js.simulate(sc, log_every=1)
        assert not tr.failed
        assert abs(tr.e[-1, 0]) < 0.05  # inside the boundary layer (φ = 0.05) of the toy law
        # The log holds x(t_k) and the u applied from t_k: re-evaluating the metrics on it
        # (drop the final row, which is t_final) must give the streaming values.
        pure = evaluate(DEFAULT_METRICS, tr.t[:-1], tr.e[:-1], tr.r[:-1], tr.u[:-1], sc.dt)
        for k, v in pure.items():
            np.testing.assert_allclose(tr.metrics[k], v, rtol=1e-10, atol=1e-12, err_msg=k)


def test_zero_order_hold_and_decimated_log():
    sc = toy.scenario(control_dt=0.05)
    tr = js.simulate(sc, log_every=1)
    u = tr.u[:-1, 0].reshape(-1, 5)
    assert np.all(u == u[:, :1]), "u must be held over each control period"
    assert not np.all(u[1:, 0] == u[:-1, 0])
    dec = js.simulate(sc, log_every=10)
    assert dec.t.shape == (sc.n_steps // 10 + 1,)
    np.testing.assert_allclose(dec.t, tr.t[::10], atol=1e-6)
    np.testing.assert_array_equal(dec.x, tr.x[::10])
    np.testing.assert_array_equal(dec.error, tr.e[::10])  # DESIGN.md's name for e
    for k in tr.metrics:
        np.testing.assert_array_equal(dec.metrics[k], tr.metrics[k])


def test_memory_does_not_grow_with_horizon():
    """Without a log the compiled rollout's temporaries do not depend on the number of steps."""

    def temp_bytes(t_final):
        sc = toy.scenario(t_final=t_final)
        f = jax.jit(lambda s: js.rollout(s).metrics)
        mem = f.lower(sc).compile().memory_analysis()
        return mem.temp_size_in_bytes + mem.output_size_in_bytes

    assert temp_bytes(100.0) == temp_bytes(1.0)


def test_diverging_sample_is_frozen_and_flagged():
    sc = toy.scenario(params=toy.ToyParams(a=400.0))
    tr = js.simulate(sc, log_every=1)
    assert tr.failed and 0 < tr.fail_step < sc.n_steps
    assert np.all(np.isfinite(tr.x))
    # Frozen: the state does not move after the failure.
    np.testing.assert_array_equal(tr.x[tr.fail_step + 1], tr.x[-1])
    assert all(np.all(np.isfinite(v)) for v in tr.metrics.values())


def test_sensor_noise_is_reproducible_and_per_sample():
    from jaxsmc.sim.batch import run_batch

    clean = js.simulate(toy.scenario(), log_every=1)
    noisy = toy.scenario(sensor_noise=jnp.array([0.01, 0.05]))
    a, b = js.simulate(noisy, log_every=1), js.simulate(noisy, log_every=1)
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.allclose(a.x, clean.x)
    assert abs(a.e[-1, 0]) < 0.1
    res, _ = run_batch(noisy, toy.sampler, jax.random.key(0), np.arange(4))
    assert len({float(v) for v in res.metrics["iae"][:, 0]}) == 4
    with pytest.raises(ValueError, match="sensor_noise must be >= 0"):
        js.simulate(toy.scenario(sensor_noise=jnp.array([-0.1, 0.0])))


def test_compensated_add_recovers_increments_below_half_an_ulp_on_any_tree():
    from jaxsmc.sim.integrators import compensated_add, rk4, rk4_increment

    x = {"a": jnp.float32(24061.0), "b": (jnp.ones(2, jnp.float32), jnp.float32(0.0))}
    d = {"a": jnp.float32(-3e-4), "b": (jnp.full(2, 1e-9, jnp.float32), jnp.float32(0.25))}

    def body(carry, _):
        return compensated_add(*carry, d), None

    c0 = jax.tree_util.tree_map(jnp.zeros_like, x)
    (xk, _), _ = jax.jit(lambda c: jax.lax.scan(body, c, length=20000))((x, c0))
    plain = jax.jit(
        lambda v: jax.lax.scan(lambda y, _: (y + jnp.float32(-3e-4), None), v, length=20000)
    )
    assert float(plain(x["a"])[0]) == 24061.0  # plain summation loses every increment
    np.testing.assert_allclose(float(xk["a"]), 24061.0 - 20000 * 3e-4, rtol=1e-7)
    np.testing.assert_allclose(np.asarray(xk["b"][0]), 1.0 + 20000 * 1e-9, rtol=1e-7)
    assert float(xk["b"][1]) == 5000.0
    # rk4 is x + rk4_increment, bit for bit.
    f = lambda t, y, u, p: -p * y + u  # noqa: E731
    y = jnp.linspace(-1.0, 1.0, 5, dtype=jnp.float32)
    step = rk4(f, 0.1, y, 0.3, 2.0, 0.01)
    np.testing.assert_array_equal(step, y + rk4_increment(f, 0.1, y, 0.3, 2.0, 0.01))


def test_dynamics_of_the_wrong_shape_is_refused_not_broadcast():
    """ẋ of shape (1,) for a (2,) state would broadcast into both components and run."""
    import dataclasses

    sc = toy.scenario(t_final=0.1)
    for bad in (lambda t, x, u, p: u / p.m, lambda t, x, u, p: jnp.sum(x)):
        plant = dataclasses.replace(sc.plant, dynamics=bad)
        with pytest.raises(ValueError, match=r"dynamics returned ẋ of shape \((1,)?\) for a state"):
            js.simulate(sc.replace(plant=plant))


def test_error_and_input_must_be_named_vectors():
    """A scalar error or input, or error_names of the wrong length, is refused while tracing
    (they had been an IndexError deep in the rollout, or components left out of the plot)."""
    import dataclasses

    sc = toy.scenario(t_final=0.1)
    for plant, match in (
        (dataclasses.replace(sc.plant, error=lambda x, r, p: x[0] - r[0]), "must return a vector"),
        (dataclasses.replace(sc.plant, error_names=("a", "b", "c")), "error_names has 3 names"),
    ):
        with pytest.raises(ValueError, match=match):
            js.simulate(sc.replace(plant=plant))
