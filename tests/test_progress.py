"""Progress from inside a running rollout (``sim.progress``): the ticks arrive while it runs,
installing a sink changes neither the program nor a bit of the result (the command line's bars:
``tests/test_cli.py::test_montecarlo_progress_and_envelopes_as_typed``)."""

import jax
import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.sim import progress
from jaxsmc.sim.batch import batch_rollout, count_blocks, run_batch, run_blocks
from jaxsmc.sim.keys import seed_key

ARM = "flexarm-regulation"


def _arm(t_final):
    return js.scenarios.get(ARM, t_final=t_final), js.scenarios.sampler(ARM)


def test_ticks_reach_the_sink_and_change_no_bit(monkeypatch):
    sc, samp = _arm(20.0)
    assert sc.n_steps >= progress.TICK_MIN_STEPS
    idx = np.arange(5)
    plain, _ = run_batch(sc, samp, seed_key(3), idx)
    compiled = batch_rollout._cache_size()
    ticks = []
    with progress.reporting(ticks.append):
        watched, _ = run_batch(sc, samp, seed_key(3), idx)
    assert batch_rollout._cache_size() == compiled  # the same program, not a recompile
    for k in plain.metrics:
        assert np.array_equal(plain.metrics[k], watched.metrics[k], equal_nan=True), k
    assert np.array_equal(plain.fail_step, watched.fail_step)
    assert np.array_equal(plain.x_final, watched.x_final)
    # The same bits as a program compiled without the ticks at all (a fresh jit of the same
    # function, traced with ticking off; jax.clear_caches would slow every later test).
    monkeypatch.setattr(progress, "TICK_MIN_STEPS", 10**12)
    fresh = jax.jit(batch_rollout.__wrapped__, static_argnames=("sampler", "metrics", "log_every"))
    core, key = sc.core(), seed_key(3)
    quiet = []
    with progress.reporting(quiet.append):
        silent, _ = run_blocks(lambda i: fresh(core, samp, key, i), idx)
    assert quiet == []  # it was compiled without them
    monkeypatch.undo()
    for k in plain.metrics:
        assert np.array_equal(plain.metrics[k], silent.metrics[k], equal_nan=True), k
    assert np.array_equal(plain.x_final, silent.x_final)
    # One sweep of the outer scan: rising counts up to the run's end, at most TICKS_PER_RUN.
    assert progress.TICKS_PER_RUN // 2 <= len(ticks) <= progress.TICKS_PER_RUN
    assert ticks == sorted(set(ticks)) and 0.9 * sc.n_steps <= ticks[-1] <= sc.n_steps
    # A short run does not tick (the logged path's ticks: test_cli's envelope bar).
    ticks.clear()
    with progress.reporting(ticks.append):
        run_batch(*_arm(0.4), seed_key(3), idx[:1])
    assert ticks == []


def test_gradient_through_a_ticking_rollout(monkeypatch):
    """Reverse mode through the ticks (tuning, sensitivity): the same gradient as without them."""
    from jaxsmc.sim.rollout import rollout

    sc, _ = _arm(20.0)

    def grad():
        f = lambda x0: rollout(sc.core().replace(x0=x0)).metrics["iae"].sum()  # noqa: E731
        return np.asarray(jax.jit(jax.grad(f))(jax.numpy.asarray(sc.x0)))

    ticks = []
    with progress.reporting(ticks.append):
        g = grad()
    assert ticks and np.all(np.isfinite(g)) and np.any(g != 0)
    monkeypatch.setattr(progress, "TICK_MIN_STEPS", 10**12)
    assert np.array_equal(g, grad())


def test_one_sink_at_a_time():
    with progress.reporting(lambda k: None):
        with pytest.raises(RuntimeError, match="already installed"):
            with progress.reporting(lambda k: None):
                pass
    with progress.reporting(lambda k: None):  # the first one was removed on exit
        pass


def test_steps_done_counts_sweeps_and_tolerates_repeats():
    seen = []
    sink = progress.steps_done(n_steps=100, blocks=2, update=seen.append, every=0.1)
    for k in (20, 40, 60, 80, 100, 10, 50, 40, 100):  # 40 after 50: a repeated tick
        sink(k)
    assert seen == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5, 0.75, 1.0])
    assert count_blocks(np.arange(3)) == 1
    assert count_blocks(np.array([0, 10**6])) == 2
