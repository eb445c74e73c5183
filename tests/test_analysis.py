"""Sensitivity, worst-case search and paired comparison on cases whose answers are known."""

import jax.numpy as jnp
import numpy as np
import pytest
import toy

import jaxsmc as js
from jaxsmc.analysis.sensitivity import sensitivity
from jaxsmc.analysis.worstcase import worst_case
from jaxsmc.pytree import pytree_dataclass
from jaxsmc.sim.dispersion import Dispersion, Uncertain
from jaxsmc.sim.scenario import Scenario
from jaxsmc.sim.system import Controller, Plant

# A static test plant: the state never moves, the "error" is a known function of the initial state,
# so every metric is that function times the horizon and its maximiser over the box is known.
CENTRE = jnp.array([0.3, -0.2, 0.0])


@pytree_dataclass
class Nothing:
    pass


def _error_bump(x, ref, p):
    return jnp.exp(-2.0 * jnp.sum((x - CENTRE) ** 2))[None]


def _error_linear(x, ref, p):
    return (5.0 + 3.0 * x[0] - 1.0 * x[1] + 0.0 * x[2])[None]


def _static(error):
    plant = Plant(
        "static",
        lambda t, x, u, p: jnp.zeros_like(x),
        error,
        error_names=("e",),
        state_names=("a", "b", "c"),
    )
    ctrl = Controller(
        "none",
        lambda g, m, t, y, r: (),
        lambda g, m, s, t, y, r, dt: (jnp.zeros(1), s),
        Nothing,
        lambda task="": Nothing(),
    )
    return Scenario(
        params=Nothing(),
        model=Nothing(),
        gains=Nothing(),
        ref_params=(),
        x0=jnp.zeros(3),
        name="static",
        plant=plant,
        controller=ctrl,
        reference=lambda t, x, rp: (),
        t_final=0.1,
        dt=0.01,
    )


BOX = Dispersion(tuple(Uncertain(f"x0[{i}]", "uniform", -1.0, 1.0) for i in range(3)))


def test_worst_case_finds_the_known_maximum():
    sc = _static(_error_bump)
    res = worst_case(sc, BOX, metric="iae", n_starts=8, steps=60, learning_rate=0.05, seed=0)
    np.testing.assert_allclose(res.values, CENTRE, atol=0.03)
    assert res.metric == pytest.approx(0.1, rel=1e-3)  # max of the bump × horizon
    assert res.metric >= res.random_metric
    # Replayable alone as a scenario.
    tr = js.simulate(res.scenario)
    assert float(tr.metrics["iae"][0]) == pytest.approx(res.metric, rel=1e-5)


def test_sensitivity_signs_and_ranking_agree_with_rank_correlation():
    sc = _static(_error_linear)
    res = sensitivity(sc, BOX, n=200, seed=1, metric="iae")
    g, r = res.gradient_index, res.rank_correlation
    std = 2.0 / np.sqrt(12.0)
    np.testing.assert_allclose(g, np.array([3.0, -1.0, 0.0]) * 0.1 * std, rtol=1e-4, atol=1e-7)
    assert np.sign(r[0]) == 1 and np.sign(r[1]) == -1 and abs(r[2]) < 0.2
    assert res.ranking("gradient")[:2] == res.ranking("rank")[:2] == ["x0[0]", "x0[1]"]
    # The metric is exactly linear: the sampling regression recovers the same index.
    np.testing.assert_allclose(res.regression_index, g, rtol=1e-3, atol=1e-6)
    assert not res.exploded.any()


def _error_kinked(x, ref, p):
    # finite everywhere, its gradient not where x[2] < 0 (sqrt's slope at 0 times max's zero)
    return (5.0 + 3.0 * x[0] - 1.0 * x[1] + jnp.sqrt(jnp.maximum(x[2], 0.0)))[None]


def test_sensitivity_keeps_samples_whose_gradient_overflowed_out_of_the_gradient_index_only():
    res = sensitivity(_static(_error_kinked), BOX, n=64, seed=1, metric="iae")
    v = res.values
    assert not res.failed.any(), "a finite rollout is not a diverged sample"
    np.testing.assert_array_equal(res.overflowed, v[:, 2] < 0)
    assert 10 < res.overflowed.sum() < 54
    assert "samples' gradients overflowed" in res.objective and "0 diverged" in res.objective
    # their metric is the rollout's, and it counts in the rank correlation
    want = 0.1 * (5.0 + 3.0 * v[:, 0] - v[:, 1] + np.sqrt(np.maximum(v[:, 2], 0.0)))
    np.testing.assert_allclose(res.metric, want, rtol=1e-5)
    std = 2.0 / np.sqrt(12.0)
    np.testing.assert_allclose(res.gradient_index[:2], [0.3 * std, -0.1 * std], rtol=1e-4)
    assert res.exploded.tolist() == [False, False, True]
    assert res.rank_correlation[0] > 0.5


@pytest.mark.slow
def test_sensitivity_on_a_closed_loop():
    """Toy double integrator stepping to 0.5: a heavier mass slows the response (the switching gain
    is fixed), and d·sin(w t) with d > 0 initially pushes towards the target, so ISE rises with m
    and falls with d. Gradient and rank correlation must both say so, and rank m first."""
    disp = Dispersion(
        (
            Uncertain("params.m", "uniform", 0.6, 1.4),
            Uncertain("params.d", "uniform", 0.0, 1.0),
            Uncertain("params.w", "uniform", 2.0, 4.0),
        )
    )
    res = sensitivity(toy.scenario(t_final=1.0), disp, n=64, seed=0, metric="ise")
    assert not res.failed.any()
    g, r = res.gradient_index, res.rank_correlation
    assert np.sign(g[0]) == np.sign(r[0]) == 1
    assert np.sign(g[1]) == np.sign(r[1]) == -1
    assert res.ranking("gradient")[0] == res.ranking("rank")[0] == "params.m"
