"""The per-sample limit state (``jaxsmc.sim.limit_state``): its value is the sample's rollout, and
its gradients in standard-normal coordinates and in the gains agree with central differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import toy

import jaxsmc as js
from jaxsmc.sim.batch import draw, sample_values
from jaxsmc.sim.dispersion import Dispersion, Uncertain
from jaxsmc.sim.keys import seed_key
from jaxsmc.sim.limit_state import limit_state, limit_state_grads, limit_states

DISP = Dispersion(
    (
        Uncertain("params.m", "uniform", low=0.7, high=1.3, mode="scale"),
        Uncertain("params.d", "normal", mean=0.2, std=0.1),
        Uncertain("x0[0]", "truncnormal", mean=0.0, std=0.2, low=-0.5, high=0.5, mode="add"),
    )
)


def _iae(m):
    return jnp.sum(m["iae"])


@pytest.mark.slow
def test_the_value_is_the_drawn_samples_rollout():
    """Each coordinate system gives the drawn sample; the value equals ``js.simulate`` of the
    drawn scenario to float32 rounding, not bit for bit: each is a program of its own (here, a
    smooth tanh law, they agree to a few ulps; a chattering law amplifies them, see
    ``sim.batch.replay``)."""
    sc = toy.scenario(t_final=1.0)
    key = seed_key(3)
    idx = jnp.arange(4)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(idx)
    u = jax.vmap(lambda k: DISP.unit(k, jnp.float32))(keys)
    z = jax.vmap(lambda k: DISP.normal(k, jnp.float32))(keys)
    v = jax.vmap(lambda i: sample_values(sc, DISP, key, i))(idx)
    np.testing.assert_allclose(jax.vmap(DISP.from_normal)(z), u, rtol=2e-6)
    run = jax.jit(limit_states, static_argnames=("sampler", "objective", "metrics"))
    drawn, fail = run(sc, DISP, key, idx)
    at_values, _ = run(sc, DISP, key, idx, values=v)
    at_unit, _ = run(sc, DISP, key, idx, unit=u)
    at_normal, _ = run(sc, DISP, key, idx, _iae, normal=z)
    for name in drawn:  # the same sample; the coordinates as inputs make other programs (1 ulp)
        np.testing.assert_allclose(at_values[name], drawn[name], rtol=1e-6)
        np.testing.assert_allclose(at_unit[name], drawn[name], rtol=1e-6)
    np.testing.assert_allclose(at_normal, jnp.sum(drawn["iae"], axis=1), rtol=1e-5)
    assert np.all(np.asarray(fail) < 0)
    for i in range(4):
        tr = js.simulate(draw(sc, DISP, key, i))
        one, f1 = limit_state(sc, DISP, key, i)
        assert int(f1) == tr.fail_step == -1
        for name in ("iae", "ise", "peak"):
            np.testing.assert_allclose(drawn[name][i], tr.metrics[name], rtol=1e-5)
            np.testing.assert_allclose(one[name], tr.metrics[name], rtol=1e-5)
    # a sampler function: its drawn sample only
    fn_vals, _ = run(sc, toy.sampler, key, idx, _iae)
    want = [float(jnp.sum(js.simulate(draw(sc, toy.sampler, key, i)).metrics["iae"])) for i in idx]
    np.testing.assert_allclose(fn_vals, want, rtol=1e-5)


def test_refusals():
    sc = toy.scenario(t_final=0.1)
    key = seed_key(0)
    with pytest.raises(ValueError, match="coordinates once"):
        limit_state(sc, DISP, key, 0, unit=jnp.full(3, 0.5), normal=jnp.zeros(3))
    with pytest.raises(ValueError, match="normal coordinates need a Dispersion"):
        limit_state(sc, toy.sampler, key, 0, normal=jnp.zeros(3))
    with pytest.raises(ValueError, match="a sampler must be a Dispersion or a function.*got 3"):
        limit_state(sc, 3, key, 0)


def _central(f, x, d, h):
    """Richardson-extrapolated central difference of f at x along d."""

    def diff(h):
        return (float(f(x + h * d)) - float(f(x - h * d))) / (2 * h)

    return (4 * diff(h / 2) - diff(h)) / 3


def test_gradients_in_normal_coordinates_and_gains_match_central_differences():
    """float64, the toy's tanh law (smooth), samples off the surface: d g / d z and d g / d gain
    from one reverse pass per sample (vmapped) agree with central differences."""
    with jax.enable_x64(True):
        sc = toy.scenario(t_final=1.0).astype(jnp.float64)
        key = seed_key(1)
        idx = jnp.arange(3)
        z = jax.vmap(lambda i: DISP.normal(jax.random.fold_in(key, i), jnp.float64))(idx)
        grads = jax.jit(limit_state_grads, static_argnames=("sampler", "objective", "metrics"))
        val, fail, gz, gg = grads(sc, DISP, key, idx, _iae, normal=z)
        assert np.all(np.asarray(fail) < 0) and gz.shape == (3, 3) and gg.c.shape == (3,)

        def g_of_z(i):
            return jax.jit(lambda zi: limit_state(sc, DISP, key, i, _iae, normal=zi)[0])

        def g_of_gain(i, field):
            def f(x):
                gains = sc.gains.replace(**{field: x})
                return limit_state(sc, DISP, key, i, _iae, normal=z[i], gains=gains)[0]

            return jax.jit(f)

        rng = np.random.default_rng(0)
        for i in range(3):
            np.testing.assert_allclose(g_of_z(i)(z[i]), val[i], rtol=1e-12)
            d = rng.standard_normal(3)
            fd = _central(g_of_z(i), z[i], d, 1e-4)
            ad = float(np.dot(np.asarray(gz[i]), d))
            assert ad != 0.0
            assert abs(ad - fd) <= 1e-5 * max(abs(fd), abs(ad)), (i, ad, fd)
            for field in ("c", "k"):
                x = getattr(sc.gains, field)
                fd = _central(g_of_gain(i, field), x, 1.0, 1e-4 * x)
                ad = float(getattr(gg, field)[i])
                assert ad != 0.0
                assert abs(ad - fd) <= 1e-5 * max(abs(fd), abs(ad)), (i, field, ad, fd)
