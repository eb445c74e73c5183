"""Replaying one Monte-Carlo sample: ``mc.replay(i)`` and
``jaxsmc simulate NAME --sample I --seed S`` give the sample the study ran (same inputs, same
metrics), as a user types it."""

import json
import subprocess
import sys

import numpy as np
import pytest

import jaxsmc as js

SETTINGS = dict(t_final=0.3)


def _mc(tmp_path=None):
    sc = js.scenarios.get("flexarm-tracking", **SETTINGS)
    return sc, js.monte_carlo(sc, n=5, seed=11, out=tmp_path, progress=False)


def test_replay_is_the_sample_the_study_ran(tmp_path):
    sc, mc = _mc(tmp_path / "mc")
    for i in (0, 3):
        tr = mc.replay(i)
        np.testing.assert_allclose(tr.metrics["iae"], mc.metrics["iae"][i], rtol=1e-5)
        np.testing.assert_allclose(tr.metrics["peak"], mc.metrics["peak"][i], rtol=1e-5)
    # a different sample is a different run: the check above can fail
    assert not np.allclose(mc.replay(1).metrics["iae"], mc.metrics["iae"][3], rtol=1e-5)
    loaded = js.MonteCarloResult.load(tmp_path / "mc" / "result.npz")
    with pytest.raises(ValueError, match="loaded from disk: pass the scenario"):
        loaded.replay(0)
    tr = loaded.replay(3, scenario=sc)
    np.testing.assert_allclose(tr.metrics["iae"], mc.metrics["iae"][3], rtol=1e-5)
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
    iae = np.asarray(record["metrics"]["iae"])
    np.testing.assert_allclose(iae, mc.metrics["iae"][3], rtol=1e-5)
    run = record["run"]  # the file says what was run
    assert (run["sample"], run["seed"], run["set"], run["t_final"]) == (3, 11, ["t_final=0.3"], 0.3)
    r = _cli("simulate", "flexarm-tracking", "--seed", "4")
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0
    assert "--seed needs --sample" in r.stderr
