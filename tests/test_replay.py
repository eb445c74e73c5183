"""Replaying one Monte-Carlo sample: ``mc.replay(i)`` and
``jaxsmc simulate NAME --sample I --seed S`` give the sample the study ran (same inputs, and the
study's metrics bit for bit: the sample runs in its lane of the study's block program), as a user
types it; the logged trajectory, a program of its own, states how far its metrics are."""

import json
import subprocess
import sys

import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.metrics import IntegralErrors
from jaxsmc.sim.batch import draw, metrics_difference
from jaxsmc.sim.keys import seed_key
from jaxsmc.sim.rollout import log_interval

SETTINGS = dict(t_final=0.3)


def _same_as_study(tr, mc, i):
    """Every metric of the replay equal to the study's sample i, bit for bit, and its fail step."""
    assert set(tr.metrics) == set(mc.metrics)
    for k, v in mc.metrics.items():
        assert np.array_equal(np.asarray(tr.metrics[k]), v[i]), (k, tr.metrics[k], v[i])
    assert tr.fail_step == mc.fail_step[i]
    assert set(tr.log_metrics) == set(mc.metrics)  # the logged run's own, beside
    assert isinstance(tr.log_fail_step, int)


def _mc(tmp_path=None):
    sc = js.scenarios.get("flexarm-tracking", **SETTINGS)
    return sc, js.monte_carlo(sc, n=5, seed=11, out=tmp_path, progress=False)


def test_replay_is_the_sample_the_study_ran(tmp_path):
    sc, mc = _mc(tmp_path / "mc")
    for i in (0, 3):
        _same_as_study(mc.replay(i), mc, i)
    # a different sample is a different run: the check above can fail
    assert not np.allclose(mc.replay(1).metrics["iae"], mc.metrics["iae"][3], rtol=1e-5)
    loaded = js.MonteCarloResult.load(tmp_path / "mc" / "result.npz")
    with pytest.raises(ValueError, match="loaded from disk: pass the scenario"):
        loaded.replay(0)
    _same_as_study(loaded.replay(3, scenario=sc), mc, 3)
    # another horizon, setting or dispersion would replay another sample: refused, saying why
    narrow = js.scenarios.sampler(sc.name).replace_entry("params.J11", low=0.5, high=1.5)
    for kw, match in (
        (dict(scenario=js.scenarios.get("flexarm-tracking")), "t_final"),
        (dict(scenario=sc.replace(params=sc.params.replace(Ks1=2.0))), "params"),
        (dict(scenario=sc, sampler=narrow), "dispersion"),
    ):
        with pytest.raises(ValueError, match=f"not the study's.*{match}"):
            loaded.replay(3, **kw)
    with pytest.raises(ValueError, match=r"sample must be an integer in \[0, 5\), got 5"):
        mc.replay(5)


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "jaxsmc.cli", *args], capture_output=True, text=True, timeout=600
    )


@pytest.mark.slow
def test_simulate_sample_on_the_command_line(tmp_path):
    _, mc = _mc()
    out = tmp_path / "s.json"
    r = _cli(
        "simulate", "flexarm-tracking", "--set", "t_final=0.3",
        "--sample", "3", "--seed", "11", "--json", str(out),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "Monte-Carlo sample 3 of seed 11" in r.stdout
    record = json.loads(out.read_text())
    _cli_same_as_study(r.stdout, record, mc, 3)
    run = record["run"]  # the file says what was run
    assert (run["sample"], run["seed"], run["set"], run["t_final"]) == (3, 11, ["t_final=0.3"], 0.3)
    r = _cli("simulate", "flexarm-tracking", "--seed", "4")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0
    assert "--seed needs --sample" in r.stderr


def _cli_same_as_study(stdout, record, mc, i):
    """``simulate --sample I --json``'s metrics are the study's bit for bit (JSON keeps each
    float exactly), and the output says how far the logged run's are."""
    for k, v in mc.metrics.items():
        got = np.asarray(record["metrics"][k], dtype=v.dtype)
        assert np.array_equal(got, v[i]), (k, got, v[i])
    assert record["fail_step"] == mc.fail_step[i]
    assert set(record["log_metrics"]) == set(mc.metrics)
    assert isinstance(record["log_fail_step"], int)
    assert f"metrics: the study's for sample {i}, bit for bit" in stdout
    assert "the logged trajectory ran as a program of its own, its metrics within" in stdout


@pytest.mark.slow
def test_replay_of_a_chattering_law_is_the_study_bit_for_bit(tmp_path):
    """The arm's first-order SMC, whose sign law turned one-ulp differences of a separately
    compiled run into 2.5e-2 of ITAE: the study's metrics, bit for bit, in Python and on the
    command line, for samples past the study's first chunk and past its first block."""
    sc = js.scenarios.get("flexarm-regulation", controller="smc", t_final=0.2)
    mc = js.monte_carlo(sc, n=300, seed=5, chunk_size=100, progress=False)
    _same_as_study(mc.replay(290, log_every=None), mc, 290)  # block 1 on one CPU device
    tr = mc.replay(5)
    _same_as_study(tr, mc, 5)
    # the logged rows are js.simulate of the drawn sample, whose metrics are not the study's
    drawn = draw(sc, js.scenarios.sampler(sc.name), seed_key(5), 5)
    own = js.simulate(drawn)
    for k, v in own.metrics.items():
        assert np.array_equal(tr.log_metrics[k], v), k
    assert metrics_difference(tr.metrics, tr.log_metrics) > 1e-4  # the old replay's metrics
    out = tmp_path / "s.json"
    r = _cli(
        "simulate", "flexarm-regulation", "--controller", "smc", "--set", "t_final=0.2",
        "--sample", "5", "--seed", "5", "--json", str(out),
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    record = json.loads(out.read_text())
    _cli_same_as_study(r.stdout, record, mc, 5)
    own = js.simulate(drawn, log_every=log_interval(drawn, 10))  # the command's default logging
    for k, v in own.metrics.items():
        assert np.array_equal(np.asarray(record["log_metrics"][k], dtype=v.dtype), v), k
    assert record["log_fail_step"] == own.fail_step
    gap = metrics_difference({k: v[5] for k, v in mc.metrics.items()}, own.metrics)
    assert f"its metrics within {gap:.1e} (relative) of these" in r.stdout


@pytest.mark.slow
def test_replay_runs_the_metrics_the_study_ran(tmp_path):
    """A study of other metrics than the scenario's is replayed with them (the same program and
    the same keys); a loaded one, which keeps only their names, is refused, saying why."""
    sc = js.scenarios.get("flexarm-tracking", **SETTINGS)
    mc = js.monte_carlo(
        sc, n=3, seed=2, out=tmp_path / "mc", progress=False, metrics=(IntegralErrors(),)
    )
    _same_as_study(mc.replay(2), mc, 2)
    loaded = js.MonteCarloResult.load(tmp_path / "mc" / "result.npz")
    with pytest.raises(ValueError, match=r"replay\(2\): the study ran the metrics"):
        loaded.replay(2, scenario=sc)


@pytest.mark.slow
@pytest.mark.parametrize(
    "name,t_final", [("lv-multi-fault", 0.5), ("hsv-case1", 0.5), ("rlv-case1", 0.05)]
)
def test_replay_is_the_study_bit_for_bit_on_every_system(tmp_path, name, t_final):
    """The study run by `jaxsmc montecarlo`, replayed by `jaxsmc simulate --sample` and by
    ``mc.replay``: every metric of every sample bit for bit."""
    r = _cli(
        "montecarlo", name, "--set", f"t_final={t_final}", "--samples", "3", "--seed", "2",
        "--out", str(tmp_path / "mc"), "--quiet", "--envelope", "0",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    sc = js.scenarios.get(name, t_final=t_final)
    ctrl = sc.controller.name
    mc = js.MonteCarloResult.load(tmp_path / "mc" / "runs" / ctrl / "result.npz")
    out = tmp_path / "s.json"
    r = _cli(
        "simulate", name, "--set", f"t_final={t_final}", "--sample", "2", "--seed", "2",
        "--json", str(out), "--quiet",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    _cli_same_as_study(r.stdout, json.loads(out.read_text()), mc, 2)
    _same_as_study(mc.replay(1, scenario=sc), mc, 1)
