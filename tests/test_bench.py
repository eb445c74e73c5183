"""The benchmark's references agree with jaxsmc, and the bench command and study run.

Benchmarks, not timed tests: nothing here asserts a speed.
"""

import json
import subprocess
import sys
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import harness, reference_lv

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("loop", ["lv", "flexarm"])
def test_references_agree_with_jaxsmc_in_float64(loop):
    res = harness.check(harness.LOOPS[loop])
    for impl in harness.REF_IMPLS:
        if "skipped" in res[impl]:
            continue
        assert res[impl]["ok"], (impl, res[impl])
    # The float32 default stays close to the float64 run on the same drawn values.
    assert res["jaxsmc_float32"]["max_dev_over_max_iae"] < 1e-3


def test_check_catches_a_wrong_reference(monkeypatch):
    """The check runs the fault paths: a reference that ignores the faults fails it."""
    real = reference_lv._actuate

    def fault_free(t, delta, prev, p):
        p = {**p, "faults.kind": np.zeros_like(p["faults.kind"])}
        return real(t, delta, prev, p)

    monkeypatch.setattr(reference_lv, "_actuate", fault_free)
    res = harness.check(harness.LOOPS["lv"], impls=("numpy_vectorized",))
    assert not res["numpy_vectorized"]["ok"]


def test_numba_missing_is_skipped(monkeypatch):
    monkeypatch.setitem(sys.modules, "numba", None)  # `import numba` raises ImportError
    res = harness.check(harness.LOOPS["flexarm"], impls=("numba",))
    assert res["numba"] == {"skipped": "numba is not installed"}


@pytest.mark.parametrize("loop", ["lv", "flexarm", "reentry"])
def test_numba_float32_kernel_computes_in_float32(loop):
    """Every literal of the Numba kernels is typed, so the float32 build stays float32 (a Python
    float would promote it to float64) and differs from the float64 build by rounding only."""
    pytest.importorskip("numba")
    lp = harness.LOOPS[loop]
    ref = lp.reference_module()
    sc, sampler = lp.build(0.02)
    prob = ref.problem(harness.draw_batch(sc, sampler, 4))
    g64, g32 = ref.run_numba(prob), ref.run_numba(prob.astype(np.float32))
    for k in ref.METRIC_KEYS:
        assert g64[k].dtype == np.float64 and g32[k].dtype == np.float32
        scale = np.max(np.abs(g64[k]))
        assert 0 < np.max(np.abs(g32[k] - g64[k])) / scale < 1e-3, k


def test_lv_benchmark_faults_act_inside_the_horizon():
    sc, sampler = harness.LOOPS["lv"].build(0.5)
    batch = harness.draw_batch(sc, sampler, 64)
    kind = np.asarray(batch.params.faults.kind)
    onset = np.asarray(batch.params.faults.onset)
    assert batch.t_final == 0.5 and np.all(kind.sum(axis=1) > 0)
    assert np.all((onset[kind > 0] > 0) & (onset[kind > 0] < 0.5))
    assert batch.x0.dtype == jnp.float32  # float32 is the default


def test_step_cost_counts_one_closed_loop_step():
    costs = {}
    for name in ("lv", "flexarm"):
        sc, sampler = harness.LOOPS[name].build(0.01)
        costs[name] = harness.step_cost(harness.draw_batch(sc, sampler, 16))
    assert costs["lv"]["flops"] > costs["flexarm"]["flops"] > 100
    # RK4 evaluates sin/cos of the attitude four times per step, plus the controller's.
    assert costs["lv"]["transcendentals"] >= 16


def test_hsv_check_draws_dispersed_noise_free_samples():
    """The hsv agreement check runs on dispersed samples (aerodynamics, structure, altitude,
    disturbances differ between them), without the sensor noise the references cannot match."""
    lp = harness.LOOPS["hsv"]
    sc, sampler = lp.build(lp.check_t)
    batch = harness.draw_batch(sc, sampler, 8)
    assert batch.sensor_noise is None and batch.controller.name == "fannc"
    p = batch.params
    for leaf in (p.altitude, p.CM3[:, 2, 0], p.dB[:, 0], p.d2_amp[:, 0], p.d1_phase[:, 1]):
        assert len(np.unique(np.asarray(leaf))) == 8
    assert lp.check_n_loop == 8  # the per-sample loop is compared on every sample too


def test_gpu_plan_is_sized_for_a_million_samples():
    p = harness.plan(gpu=True)
    assert max(p.ns["lv"]) >= 10**6 and p.gpu and p.devices == 1
    assert set(p.ns) == set(harness.LOOPS)


@pytest.mark.slow
def test_bench_quick_writes_the_promised_json(tmp_path):
    """`jaxsmc bench --quick --json FILE` as a user types it (a subprocess of the command), on the
    hypersonic loop (the launch vehicle's goes through the same harness in
    test_benchmarks_study_smoke, every loop's references are checked in process by
    test_references_agree_with_jaxsmc_*). Its hsv references are the hsv agreement test: each
    checked against jaxsmc on 8 dispersed samples (every one, the per-sample loop included) before
    it is
    timed, float64 to 1e-8 relative, float32 against jaxsmc's float32 run to 1e-3 of the batch's
    largest value."""
    out = tmp_path / "bench.json"
    loops = "hsv"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "jaxsmc.cli",
            "bench",
            "--quick",
            "--loops",
            loops,
            "--json",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert "wrote" in r.stdout
    res = json.loads(out.read_text())
    assert {"cpu", "cores", "jax"} <= set(res["machine"])
    assert set(res["loops"]) == {"hsv"}
    for loop in res["loops"]:
        r = res["loops"][loop]
        thr = r["throughput"]
        assert "8192" in thr["jaxsmc"] and all(v > 0 for v in thr["jaxsmc"].values())
        refs = ["numpy_loop", "numpy_vectorized"]
        try:
            import numba  # noqa: F401

            refs.append("numba")
        except ImportError:
            pass
        for impl in refs:
            assert thr[impl] > 0 and r["ratios"][impl] > 0
        assert 0 < r["roofline_fraction"] < 1
        assert set(r["compile_s"]) == set(r["peak_rss_mb"]) == set(thr["jaxsmc"])
        if "numba" in refs:
            assert r["ratios"]["numba_float32"] > 0
        assert r["jaxsmc"]["8192"]["runner"] == "run_batch"
    hsv = res["loops"]["hsv"]
    assert {"throughput", "ratios", "references", "jaxsmc", "compile_s"} <= set(hsv)
    assert hsv["scenario"] == "hsv-case3" and hsv["controller"] == "fannc"
    check = hsv["references"]["check"]
    for impl in refs + (["numba_float32"] if "numba" in refs else []):
        c = check[impl]
        assert c["ok"] and c["samples"] == 8, (impl, c)
        assert c["max_rel"] <= c["rtol"] == (1e-3 if impl.endswith("float32") else 1e-8), c
    if "numba" in refs:
        assert hsv["ratios"]["numba_float32"] > 0


@pytest.mark.slow
def test_benchmarks_study_smoke(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "studies" / "benchmarks.py"),
            "--smoke",
            "--out",
            str(tmp_path),
        ],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((tmp_path / "results.json").read_text())
    assert res["loops"]["lv"]["references"]["check"]["numpy_loop"]["ok"]
    assert res["loops"]["lv"]["throughput"]["jaxsmc_vmap"]["64"] > 0
    assert "## Targets" in (tmp_path / "report.md").read_text()
    for png in ("throughput_lv.png", "memory.png"):
        assert (tmp_path / png).stat().st_size > 10_000
