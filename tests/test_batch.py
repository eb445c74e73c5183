"""Sample i is bit-identical alone, in batches of any size, chunked, resumed, on several devices."""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest
import toy

import jaxsmc as js
from jaxsmc.analysis.montecarlo import ResultsFolderError
from jaxsmc.sim.batch import run_batch

KEY = jax.random.key(7)


def _run(indices, **kw):
    res, inputs = run_batch(toy.scenario(), toy.sampler, KEY, np.asarray(indices), **kw)
    return res, inputs


def test_sample_identical_across_batch_sizes():
    alone = [_run([i]) for i in (0, 3, 6)]
    res7, _ = _run(range(7))
    res100, _ = _run(range(100))
    for j, i in enumerate((0, 3, 6)):
        for name, v in alone[j][0].metrics.items():
            np.testing.assert_array_equal(v[0], res7.metrics[name][i])
            np.testing.assert_array_equal(v[0], res100.metrics[name][i])
        np.testing.assert_array_equal(alone[j][0].x_final[0], res100.x_final[i])


def test_run_blocks_with_a_compiled_block_equals_run_batch():
    """The benchmark runs run_batch's blocks on its AOT-compiled program (compiled once)."""
    from jaxsmc.sim import batch

    sc, one = toy.scenario(), jax.devices()[:1]
    block = jax.numpy.arange(batch.block_size(one[0]), dtype=jax.numpy.int32)
    compiled = batch.batch_rollout.lower(sc, toy.sampler, KEY, block).compile()
    got, _ = batch.run_blocks(lambda i: compiled(sc, KEY, i), np.arange(300), one)
    want, _ = _run(range(300), devices=one)
    np.testing.assert_array_equal(got.x_final, want.x_final)


def test_block_size_per_platform():
    from types import SimpleNamespace

    from jaxsmc.sim import batch

    assert batch.block_size(jax.devices("cpu")[0]) == batch.BLOCK
    # An accelerator needs wide batches: one block is a whole large Monte-Carlo chunk there.
    assert batch.block_size(SimpleNamespace(platform="gpu")) == batch.BLOCK_ACCELERATOR >= 2**16


def test_chattering_arm_sample_identical_across_batch_sizes():
    """The arm's sign-switched loop amplifies one-ulp differences: the block-shaped batches keep
    every sample bit-identical, across a block boundary too."""
    import jaxsmc as js

    sc = js.scenarios.get("flexarm-tracking", controller="smc", t_final=0.3)
    samp = js.scenarios.sampler("flexarm-tracking")
    big, _ = run_batch(sc, samp, KEY, np.arange(300))
    for idx in ([0], [5, 6, 7], [298, 299]):
        small, _ = run_batch(sc, samp, KEY, np.asarray(idx))
        np.testing.assert_array_equal(small.x_final, big.x_final[idx])
        for name in small.metrics:
            np.testing.assert_array_equal(small.metrics[name], big.metrics[name][idx])


def test_monte_carlo_chunked_equals_unchunked(tmp_path):
    full = js.monte_carlo(toy.scenario(), n=10, seed=1, sampler=toy.sampler, progress=False)
    chunked = js.monte_carlo(
        toy.scenario(),
        n=10,
        seed=1,
        sampler=toy.sampler,
        chunk_size=3,
        progress=False,
        out=tmp_path / "a",
    )
    for k in full.metrics:
        np.testing.assert_array_equal(full.metrics[k], chunked.metrics[k])
    for k in full.inputs:
        np.testing.assert_array_equal(full.inputs[k], chunked.inputs[k])
    loaded = js.MonteCarloResult.load(tmp_path / "a" / "result.npz")
    np.testing.assert_array_equal(loaded.metrics["iae"], full.metrics["iae"])
    assert loaded.summary() == chunked.summary()


def test_resume_after_interruption_gives_same_result(tmp_path):
    out = tmp_path / "run"

    def study(seed=2, **kw):
        return js.monte_carlo(
            toy.scenario(),
            n=9,
            seed=seed,
            sampler=toy.sampler,
            chunk_size=2,
            progress=False,
            out=out,
            **kw,
        )

    ref = study()
    # Simulate a kill: drop some finished chunks and the final result, then resume.
    for name in ("chunk_000001.npz", "chunk_000004.npz"):
        (out / "chunks" / name).unlink()
    (out / "result.npz").unlink()
    resumed = study(resume=True)
    for k in ref.metrics:
        np.testing.assert_array_equal(ref.metrics[k], resumed.metrics[k])
    with pytest.raises(ResultsFolderError, match="--resume"):
        study()
    with pytest.raises(ResultsFolderError, match="different study.*seed"):
        study(seed=3, resume=True)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    with pytest.raises(ResultsFolderError, match="not a jaxsmc results folder"):
        js.monte_carlo(
            toy.scenario(), n=9, seed=2, sampler=toy.sampler, progress=False, out=foreign
        )


def test_diverging_samples_counted_not_averaged():
    mc = js.monte_carlo(toy.scenario(), n=40, seed=0, sampler=toy.unstable_sampler, progress=False)
    unstable = mc.inputs["params.a"] > 0
    assert unstable.any() and (~unstable).any()
    np.testing.assert_array_equal(mc.failed, unstable)
    assert not mc.success[unstable].any()
    # a diverged sample has no total (its metrics stop at the failure): the worst is a diverged one
    total = mc.total("iae")
    np.testing.assert_array_equal(np.isnan(total), unstable)
    assert unstable[int(total.argmax())]
    s = mc.summary()
    assert s["n_failed"] == unstable.sum()
    assert s["metrics"]["iae"]["x1"]["count"] == (~unstable).sum()
    assert "NaN" not in json.dumps(s) and "Infinity" not in json.dumps(s)
    lo, hi = s["success"]["wilson95"]
    assert lo <= s["success"]["rate"] <= hi


_DEVICE_SCRIPT = textwrap.dedent("""
    import os, sys
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=" + sys.argv[1]
    sys.path.insert(0, sys.argv[3])
    import jax, numpy as np, toy
    from jaxsmc.sim.batch import run_batch
    assert len(jax.local_devices()) == int(sys.argv[1])
    res, _ = run_batch(toy.scenario(), toy.sampler, jax.random.key(7), np.arange(13))
    import jaxsmc as js
    arm = js.scenarios.get("flexarm-tracking", controller="smc", t_final=0.2)
    res2, _ = run_batch(arm, js.scenarios.sampler("flexarm-tracking"), jax.random.key(7),
                        np.arange(5))
    np.savez(sys.argv[2], x=res.x_final, iae=res.metrics["iae"], fail=res.fail_step,
             arm=res2.x_final)
""")


@pytest.mark.slow
@pytest.mark.parametrize("devices", [2, 4])
def test_sharded_equals_single_device(tmp_path, devices):
    script = tmp_path / "run.py"
    script.write_text(_DEVICE_SCRIPT)
    out = {}
    for d in (1, devices):
        path = tmp_path / f"d{d}.npz"
        env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_NUM_CPU_DEVICES")}
        subprocess.run(
            [sys.executable, str(script), str(d), str(path), os.path.dirname(__file__)],
            check=True,
            env=env,
            timeout=300,
        )
        out[d] = np.load(path)
    for k in ("x", "iae", "fail", "arm"):
        np.testing.assert_array_equal(out[1][k], out[devices][k])
    res, _ = _run(range(13))
    np.testing.assert_array_equal(res.x_final, out[1]["x"])
