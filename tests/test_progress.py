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


def _program(monkeypatch, min_steps, samp):
    """``batch_rollout`` jitted afresh, traced (at its first call) with ticks from runs of
    ``min_steps`` steps: short runs keep the test cheap, and a new function keeps every cached
    trace out (``jax.clear_caches`` would make each later test of the worker trace again)."""
    monkeypatch.setattr(progress, "TICK_MIN_STEPS", min_steps)
    return jax.jit(lambda sc, key, idx: batch_rollout.__wrapped__(sc, samp, key, idx))


def _run(program, sc, idx):
    core, key = sc.core(), seed_key(3)
    return run_blocks(lambda i: program(core, key, i), idx)[0]


def _same(a, b):
    for k in a.metrics:
        assert np.array_equal(a.metrics[k], b.metrics[k], equal_nan=True), k
    assert np.array_equal(a.fail_step, b.fail_step)
    assert np.array_equal(a.x_final, b.x_final)


@pytest.mark.slow
def test_ticks_reach_the_sink_and_change_no_bit(monkeypatch):
    sc, samp = _arm(2.5)
    idx = np.arange(5)
    ticking = _program(monkeypatch, 1000, samp)
    plain = _run(ticking, sc, idx)
    ticks = []
    with progress.reporting(ticks.append):
        watched = _run(ticking, sc, idx)
    assert ticking._cache_size() == 1  # watching is the same program, not a recompile
    _same(plain, watched)
    quiet = []
    with progress.reporting(quiet.append):
        silent = _run(_program(monkeypatch, 10**12, samp), sc, idx)
    assert quiet == []  # compiled without ticks, and the same bits
    _same(plain, silent)
    # One sweep of the outer scan: rising counts up to the run's end, at most TICKS_PER_RUN.
    assert 10 <= len(ticks) <= progress.TICKS_PER_RUN
    assert ticks == sorted(set(ticks)) and 0.9 * sc.n_steps <= ticks[-1] <= sc.n_steps
    # At the default threshold a short run does not tick (the long runs' ticks as typed:
    # test_cli's bars, which also cover the logged path).
    monkeypatch.undo()
    ticks.clear()
    with progress.reporting(ticks.append):
        run_batch(*_arm(0.4), seed_key(3), idx[:1])
    assert ticks == []


@pytest.mark.slow
def test_gradient_through_a_ticking_rollout(monkeypatch):
    """Reverse mode through the ticks (tuning, sensitivity): the same gradient as without them."""
    from jaxsmc.sim.rollout import rollout

    sc, _ = _arm(2.5)

    def grad():  # a fresh trace each time
        f = lambda x0: rollout(sc.core().replace(x0=x0)).metrics["iae"].sum()  # noqa: E731
        return np.asarray(jax.jit(jax.grad(f))(jax.numpy.asarray(sc.x0)))

    monkeypatch.setattr(progress, "TICK_MIN_STEPS", 1000)
    ticks = []
    with progress.reporting(ticks.append):
        g = grad()
    assert ticks and np.all(np.isfinite(g)) and np.any(g != 0)
    monkeypatch.setattr(progress, "TICK_MIN_STEPS", 10**12)
    assert np.array_equal(g, grad())


@pytest.mark.slow
def test_one_sink_at_a_time_and_a_failing_sink_fails_nothing(monkeypatch):
    first, second = [], []
    with progress.reporting(first.append):
        with progress.reporting(second.append):  # a second study: it runs unwatched
            progress._host_tick(7)
        progress._host_tick(8)  # the first sink is still installed
    assert first == [7, 8] and second == []
    with progress.reporting(second.append):  # and removed on exit
        progress._host_tick(9)
    assert second == [9]

    def broken(k):
        raise ValueError("the display failed")

    sc, samp = _arm(2.5)
    with progress.reporting(broken):
        res = _run(_program(monkeypatch, 1000, samp), sc, np.arange(2))
    assert np.all(res.fail_step == -1) and np.all(np.isfinite(res.metrics["iae"]))


def test_steps_done_counts_sweeps_and_tolerates_repeats():
    seen = []
    sink = progress.steps_done(n_steps=100, blocks=2, update=seen.append, every=0.1)
    for k in (20, 40, 60, 80, 100, 10, 50, 40, 100):  # 40 after 50: a repeated tick
        sink(k)
    assert seen == pytest.approx([0.1, 0.2, 0.3, 0.4, 0.5, 0.75, 1.0])
    assert count_blocks(np.arange(3)) == 1
    assert count_blocks(np.array([0, 10**6])) == 2
