"""Issue 10 items 1, 2, 7: one per-sample path, no needless recompiles, failures never pay."""

import jax.numpy as jnp
import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.analysis import sensitivity as sens_mod
from jaxsmc.analysis import worstcase as wc_mod
from jaxsmc.analysis.objectives import Objective, objective
from jaxsmc.sim import batch
from jaxsmc.sim.keys import seed_key

NAME = "flexarm-regulation"  # its dispersion draws sensor noise for every sample


def _scenario():
    return js.scenarios.get(NAME, t_final=0.3)


@pytest.mark.slow
def test_sample_i_is_the_same_in_every_entry_point():
    """Monte Carlo, compare, sensitivity and worst case meet the same sample i: the same inputs
    bit for bit and the same sensor-noise stream. (Sensitivity and worst case run the sample in a
    program with a reverse pass, which XLA fuses differently: their metric agrees to a few ulp; a
    skipped noise stream, the defect this guards against, moved it by 1e-4.)"""
    sc, samp = _scenario(), js.scenarios.sampler(NAME)
    assert any(e.path.startswith("noise.") for e in samp.entries)
    mc = js.monte_carlo(sc, n=4, seed=2, progress=False)
    cmp = js.compare(sc, ["asosmc", "smc"], n=4, seed=2, progress=False)
    for k in mc.metrics:
        np.testing.assert_array_equal(cmp.results["asosmc"].metrics[k], mc.metrics[k])
    se = js.sensitivity(sc, samp, n=4, seed=2, chunk_size=4)
    np.testing.assert_array_equal(se.values, np.stack([mc.inputs[n] for n in samp.names], 1))
    np.testing.assert_allclose(se.metric, mc.total("iae"), rtol=1e-6)
    wc = js.worst_case(sc, samp, n_starts=4, steps=1, learning_rate=1e-12, seed=2)
    # The first ascent step evaluates the starts, Monte-Carlo samples 0..3, before moving.
    np.testing.assert_allclose(wc.history[0], mc.total("iae").max(), rtol=1e-6)
    # Sample 0 replayed alone (batch.draw) has its sensor noise on and gives the same metric.
    alone = batch.draw(sc, samp, seed_key(2), 0)
    assert np.any(np.asarray(alone.sensor_noise) > 0)
    got = js.simulate(alone, log_every=None).metrics["iae"].sum()
    np.testing.assert_allclose(float(got), mc.total("iae")[0], rtol=1e-6)


def _cache_sizes():
    return (
        batch.batch_rollout._cache_size(),
        sens_mod._value_and_grads._cache_size(),
        wc_mod._ascent_step._cache_size(),
        wc_mod._metric_at._cache_size(),
    )


@pytest.mark.slow
def test_second_identical_call_compiles_nothing():
    sc, samp = _scenario(), js.scenarios.sampler(NAME)

    def calls(s, lr):
        # The sizes of test_sample_i_is_the_same_in_every_entry_point: the same programs, which
        # the run's persistent compilation cache then compiles once for both tests.
        js.monte_carlo(s, n=4, seed=1, sampler=samp, progress=False)
        js.sensitivity(s, samp, n=4, seed=1, chunk_size=4)
        js.worst_case(s, samp, n_starts=4, steps=1, learning_rate=lr, seed=1)

    calls(sc, 0.05)
    before = _cache_sizes()
    calls(sc, 0.05)
    # Study metadata is host-side and a learning rate is a traced leaf: none of these recompile.
    renamed = sc.replace(name="my-study", success=lambda m: m["iae"][..., 0] < 1.0)
    calls(renamed, 0.01)
    assert _cache_sizes() == before


def test_objectives_hash_by_value():
    assert objective("iae") == objective("iae") and hash(objective("iae")) == hash(objective("iae"))
    assert objective("peak[1]") != objective("peak")
    m = {"iae": jnp.array([1.0, 2.0]), "peak": jnp.array([3.0, 4.0])}
    assert float(objective("iae")(m)) == 3.0 and float(objective("peak[1]")(m)) == 4.0


def test_failures_never_pay():
    values = jnp.array([1.0, 2.0, 0.1, jnp.nan])
    failed = jnp.array([False, False, True, False])
    pen = np.asarray(objective("iae").penalised(values, failed))
    np.testing.assert_array_equal(pen, [1.0, 2.0, 20.0, 20.0])  # 10 × the worst healthy value
    assert (pen[2:] > pen[:2].max()).all()
    const = Objective(key="iae", failure=50.0)
    np.testing.assert_array_equal(np.asarray(const.penalised(values, failed)), [1, 2, 50, 50])
    none_ok = np.asarray(objective("iae").penalised(values[:1], jnp.array([True])))
    assert none_ok[0] == Objective(key="iae").floor
    with pytest.raises(ValueError, match="factor"):
        Objective(key="iae", factor=0.5)
    assert "10 × the worst healthy" in objective("iae").penalty_text()
