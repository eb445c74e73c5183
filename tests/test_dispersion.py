import jax
import jax.numpy as jnp
import numpy as np
import pytest
import toy
from scipy import stats

import jaxsmc as js
from jaxsmc.sim.dispersion import Dispersion, Uncertain

DISP = Dispersion(
    (
        Uncertain("params.m", "uniform", 0.8, 1.2, mode="scale", unit="-", doc="mass"),
        Uncertain("params.d", "normal", mean=0.0, std=0.1, mode="set", unit="N"),
        Uncertain("params.w", "loguniform", 1.0, 10.0, unit="rad/s"),
        Uncertain("x0[0]", "truncnormal", -0.1, 0.1, mean=0.0, std=0.2, mode="add", unit="m"),
        Uncertain("params.a", "choice", choices=(0.0, 1.0, 2.0)),
    )
)


def _draws(disp, n=4000):
    keys = jax.random.split(jax.random.key(0), n)
    return np.asarray(jax.vmap(lambda k: disp.values(disp.unit(k)))(keys))


def test_marginals_follow_their_laws():
    v = _draws(DISP)
    assert stats.kstest(v[:, 0], stats.uniform(0.8, 0.4).cdf).pvalue > 1e-3
    assert stats.kstest(v[:, 1], stats.norm(0, 0.1).cdf).pvalue > 1e-3
    assert stats.kstest(np.log(v[:, 2]), stats.uniform(0, np.log(10)).cdf).pvalue > 1e-3
    assert v[:, 3].min() >= -0.1 and v[:, 3].max() <= 0.1
    assert set(np.unique(v[:, 4])) == {0.0, 1.0, 2.0}


def test_apply_writes_each_path_with_its_mode():
    sc = toy.scenario()
    out = DISP.apply(sc, jnp.array([1.1, 0.05, 3.0, 0.02, 2.0]))
    assert float(out.params.m) == pytest.approx(1.1 * sc.params.m)
    assert float(out.params.d) == pytest.approx(0.05)
    assert float(out.params.w) == pytest.approx(3.0)
    np.testing.assert_allclose(out.x0, [0.02, 0.0], atol=1e-7)
    assert float(out.params.a) == 2.0
    nominal = DISP.apply(sc, jnp.asarray(DISP.nominal_values(sc)[:4].tolist() + [0.0]))
    assert float(nominal.params.m) == pytest.approx(sc.params.m)


def test_correlated_draws_keep_marginals_and_correlate_ranks():
    disp = DISP.correlated({("params.m", "params.d"): 0.8})
    v = _draws(disp)
    rho = stats.spearmanr(v[:, 0], v[:, 1]).statistic
    assert 0.7 < rho < 0.85
    assert stats.kstest(v[:, 0], stats.uniform(0.8, 0.4).cdf).pvalue > 1e-3
    with pytest.raises(
        ValueError, match=r"params.m and params.d must be a number in \[-1, 1\], got 1.5"
    ):
        DISP.correlated({("params.m", "params.d"): 1.5})
    with pytest.raises(ValueError, match="params.m and params.m must be 1"):
        DISP.correlated({("params.m", "params.m"): 0.5})
    with pytest.raises(ValueError, match="positive definite.*cannot hold together"):
        DISP.correlated({("params.m", "params.d"): 0.9, ("params.m", "params.w"): 0.9,
                         ("params.d", "params.w"): -0.9})  # fmt: skip


def test_bad_entries_are_refused():
    with pytest.raises(ValueError, match="low must be <= high"):
        Uncertain("params.m", "uniform", 2.0, 1.0)
    with pytest.raises(ValueError, match="unknown distribution of params.m 'gauss'"):
        Uncertain("params.m", "gauss")
    with pytest.raises(ValueError, match="std must be > 0"):
        Uncertain("params.m", "normal", std=0.0)
    with pytest.raises(ValueError, match="unknown dispersion entry 'params.zz'"):
        DISP.replace_entry("params.zz", low=0.0)
    with pytest.raises(ValueError, match="has no field 'zz'"):
        Dispersion((Uncertain("params.zz"),)).apply(toy.scenario(), jnp.array([1.0]))


def test_monte_carlo_reports_named_inputs_and_is_reproducible():
    sc = toy.scenario()
    a = js.monte_carlo(sc, n=6, seed=3, sampler=DISP, progress=False)
    b = js.monte_carlo(sc, n=6, seed=3, sampler=DISP, chunk_size=4, progress=False)
    assert set(a.inputs) == set(DISP.names)
    np.testing.assert_array_equal(a.inputs["params.m"], b.inputs["params.m"])
    np.testing.assert_array_equal(a.metrics["iae"], b.metrics["iae"])


def test_robustness_doc_lists_every_preset_entry():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "robustness.md").read_text()
    for name in js.scenarios.names():
        preset = js.scenarios.sampler(name)
        if not isinstance(preset, Dispersion):  # a plain sampler another test registered
            continue
        for path in preset.names:
            assert f"| {path}" in doc, f"{path} of {name} missing from docs/robustness.md"


def test_a_sampler_function_is_wrapped_once_and_anything_else_refused():
    from jaxsmc.analysis.montecarlo import _sampler_id, study
    from jaxsmc.sim.batch import run_batch
    from jaxsmc.sim.dispersion import FunctionSampler, as_sampler
    from jaxsmc.sim.keys import seed_key

    wrapped = as_sampler(toy.sampler)
    assert isinstance(wrapped, FunctionSampler) and wrapped.fn is toy.sampler
    assert as_sampler(wrapped) is wrapped
    disp = Dispersion((Uncertain("params.m", low=0.5, high=1.5),))
    assert as_sampler(disp) is disp
    # equal wrappers of one function: one jit cache entry, one fingerprint as the bare function
    assert FunctionSampler(toy.sampler) == wrapped and hash(FunctionSampler(toy.sampler)) == hash(
        wrapped
    )
    assert _sampler_id(wrapped) == "toy.sampler"
    assert wrapped.entries == () and wrapped.finish is None and wrapped.validate(None) == []
    sc = toy.scenario(t_final=0.05)
    a, _ = run_batch(sc, toy.sampler, seed_key(0), np.arange(3))
    b, _ = run_batch(sc, wrapped, seed_key(0), np.arange(3))
    np.testing.assert_array_equal(a.metrics["iae"], b.metrics["iae"])
    assert study(sc, toy.sampler, 3, 0, 3, None, program=False) == study(
        sc, wrapped, 3, 0, 3, None, program=False
    )
    for bad in (3, "toy", None, Dispersion):
        with pytest.raises(ValueError, match="a sampler must be a Dispersion or a function"):
            as_sampler(bad)
    with pytest.raises(ValueError, match="FunctionSampler needs a function"):
        FunctionSampler(disp)
