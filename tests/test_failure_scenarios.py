"""The failure probability of a scenario's closed loop (jaxsmc.analysis.failure, `jaxsmc
reliability`): against brute force, discrete inputs, divergence as failure, refusals as typed."""

import json
import subprocess
import sys

import numpy as np
import pytest
import toy

import jaxsmc as js

ARM = "flexarm-regulation"


def _toy(n_choices=20):
    """The toy loop with a destabilising a = 400 in one of ``n_choices`` equally likely values
    (that sample diverges: P = 1/n_choices exactly) and a dispersed mass."""
    disp = js.Dispersion(
        entries=(
            js.Uncertain(
                "params.a",
                "choice",
                choices=tuple(0.1 * i for i in range(n_choices - 1)) + (400.0,),
            ),
            js.Uncertain("params.m", "uniform", low=0.8, high=1.2),
        )
    )
    return toy.scenario(), disp


def test_a_diverged_sample_is_a_failure_and_subset_moves_a_discrete_input():
    """Only the a = 400 category fails (it diverges; its metrics stop early, so it would look
    *better*): P = 1/20 exactly. Subset simulation's chains must move that discrete input
    (P < p0: a level beyond the direct samples), brute force agrees, FORM refuses. On a
    plateau (every healthy sample's peak is the reference step's 0.5, exactly) the level does
    not stick: its threshold drops below the plateau."""
    sc, disp = _toy(20)
    kw = dict(fail="iae[0] > 100", sampler=disp, seed=0)
    mc = js.failure_probability(sc, method="mc", n=4000, **kw)
    assert mc.ci[0] <= 0.05 <= mc.ci[1]
    sub = js.failure_probability(sc, method="subset", n=400, **kw)
    assert len(sub.levels) >= 2 and sub.ci[0] <= 0.05 <= sub.ci[1]
    flat = js.failure_probability(sc, method="subset", n=400, **{**kw, "fail": "peak[0] > 100"})
    assert len(flat.levels) == 1 and flat.ci[0] <= 0.05 <= flat.ci[1]
    i = sub.inputs.index("params.a")
    assert sub.failure_values[i] == 400.0  # the failure point is in the failing category
    assert sub.replay().failed  # and its closed loop diverges
    with pytest.raises(ValueError, match=r"hold params\.a with condition="):
        js.failure_probability(sc, method="form", **kw)
    # conditioned on the failing category every sample fails: FORM refuses a failing origin
    with pytest.raises(ValueError, match="the origin u = 0 fails already"):
        js.failure_probability(sc, method="form", condition={"params.a": 400.0}, **kw)
    ok = js.failure_probability(sc, method="mc", n=200, condition={"params.a": 0.5}, **kw)
    assert ok.p == 0.0 and ok.conditioned == {"params.a": 0.5}


def test_same_seed_same_result_and_the_result_round_trips(tmp_path):
    sc, disp = _toy(20)
    kw = dict(fail="peak[0] > 100", sampler=disp, method="subset", n=200)
    a = js.failure_probability(sc, seed=3, **kw)
    b = js.failure_probability(sc, seed=3, **kw)
    assert a.summary() == b.summary()
    back = js.FailureProbability.load(a.save(tmp_path / "r.json"))
    assert back.summary() == a.summary()
    with pytest.raises(ValueError, match="only a result failure_probability returned"):
        back.replay()


def test_refusals_before_any_rollout():
    sc, disp = _toy(20)
    with pytest.raises(ValueError, match="fail must read 'METRIC OP THRESHOLD'"):
        js.failure_probability(sc, fail="peak[0] is big", sampler=disp)
    with pytest.raises(ValueError, match=r"unknown metric 'peek'"):
        js.failure_probability(sc, fail="peek[0] > 1", sampler=disp)
    with pytest.raises(ValueError, match="has no margin for its success criterion"):
        js.failure_probability(sc, sampler=disp)
    with pytest.raises(ValueError, match="not one of its choices"):
        js.failure_probability(sc, fail="peak[0] > 1", sampler=disp, condition={"params.a": 7.5})
    with pytest.raises(ValueError, match="needs a Dispersion"):
        js.failure_probability(sc, fail="peak[0] > 1", sampler=toy.sampler)
    with pytest.raises(ValueError, match="sensor noise"):
        js.failure_probability(sc.replace(sensor_noise=0.01), fail="peak[0] > 1", sampler=disp)
    with pytest.raises(ValueError, match="method must be one of"):
        js.failure_probability(sc, fail="peak[0] > 1", sampler=disp, method="magic")


def _cli(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "jaxsmc.cli", *args], capture_output=True, text=True, cwd=cwd,
        timeout=600,
    )  # fmt: skip


def test_cli_refuses_in_one_line_before_any_rollout(tmp_path):
    r = _cli("reliability", ARM, "--fail", "peek[0] > 1", "--set", "t_final=0.1")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines()[-1].startswith("jaxsmc: error: fail 'peek[0] > 1'")
    r = _cli("reliability", "lv-multi-fault", "--method", "form", "--set", "t_final=0.1")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "hold fault.count, fault.first" in r.stderr and "--condition" in r.stderr


@pytest.mark.slow
def test_cli_reliability_writes_its_folder_refuses_another_study_and_resumes(tmp_path):
    never = _cli("reliability", ARM, "--set", "t_final=0.5", "--fail", "iae[0] > 0.06",
                 "--samples", "200", "--max-levels", "3", cwd=tmp_path)  # fmt: skip
    assert never.returncode == 1 and "Traceback" not in never.stderr
    assert "reached max_levels=3 without a failing threshold" in never.stderr.splitlines()[-1]
    base = ["reliability", ARM, "--set", "t_final=1", "--fail", "iae[0] > 0.0659",
            "--samples", "200", "--out", "rel", "--quiet"]  # fmt: skip
    r = _cli(*base, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((tmp_path / "rel" / "result.json").read_text())
    assert res["method"] == "subset" and res["scenario"] == ARM and 0 < res["p"] < 1
    assert f"P_f = {res['p']:.4g}" in r.stdout
    for f in ("report.md", "levels.png", "failure_trajectory.png", "study.json"):
        assert (tmp_path / "rel" / f).stat().st_size > 100
    again = _cli(*base, cwd=tmp_path)
    assert again.returncode == 2 and "already holds this study; pass --resume" in again.stderr
    other = _cli(*[("300" if a == "200" else a) for a in base], cwd=tmp_path)
    assert other.returncode == 2 and "holds a different study (differs in: samples" in other.stderr
    resumed = _cli(*base, "--resume", cwd=tmp_path)
    assert resumed.returncode == 0 and "holds this study's finished result" in resumed.stdout
    assert f"P_f = {res['p']:.4g}" in resumed.stdout


@pytest.mark.slow
def test_subset_and_importance_agree_with_brute_force_on_the_arm_with_2_percent_of_it():
    """A threshold where P_f ≈ 1e-2 (the study takes one at 1e-4 against 10⁶ samples): brute
    force over 20 000 samples inside the 95 % interval of subset simulation and of importance
    sampling, each with at most 2 % of the brute-force rollouts."""
    sc = js.scenarios.get(ARM, t_final=1.0)
    fail = "iae[0] > 0.0659"
    brute = js.failure_probability(sc, fail=fail, method="mc", n=20_000, seed=11)
    assert 0.005 < brute.p < 0.02
    sub = js.failure_probability(sc, fail=fail, method="subset", n=120, seed=1)
    # FORM to a 1 % step (a sign-switching closed loop's margin is rough below that): its
    # design point need only centre the sampling, the weights keep the estimate unbiased
    imp = js.failure_probability(
        sc, fail=fail, method="importance", n=300, seed=1, starts=0, tol=1e-2, max_iter=20
    )
    for r in (sub, imp):
        assert r.calls <= 0.02 * brute.n, (r.method, r.calls)
        assert r.ci[0] <= brute.p <= r.ci[1], (r.method, r.p, r.ci, brute.p)
    assert np.isfinite(imp.beta[0]) and imp.design_values.shape == (1, len(imp.inputs))
