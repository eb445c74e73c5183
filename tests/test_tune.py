"""Issue 13: differentiable gain tuning (``js.tune``), gain files and ``jaxsmc tune``.

The gradient of the tuning objective (reparametrised gains → the per-sample path → rollout →
weighted metrics → failure penalty → CVaR) is checked against central differences for every tuned
gain of one controller per plant; the rest runs on the toy double integrator (fast to compile) and
one tiny command-line round trip on the arm.
"""

import json
import re
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import toy

import jaxsmc as js
from jaxsmc.analysis import tune as T
from jaxsmc.analysis.gain_space import gain_space
from jaxsmc.analysis.objectives import Objective, tune_objective
from jaxsmc.analysis.tune_result import validate
from jaxsmc.gains import save_gains
from jaxsmc.scenarios import load_gains

FD_CASES = [
    # scenario, controller, horizon (s), initial-state offset, switching width, base-gain changes,
    # difference step in log-gain (the arm's |s|^½ terms bend within ±3e-4; at 3e-5 the launch
    # vehicle's smallest derivatives, ~1e-7 of the objective, drown in rounding)
    # (γ_P = 10⁶ as in test_gradients: at γ_P = 1 it moves a 0.3 s run's IAE by ~1e-12; the arm's
    # γ × 1000: at the paper's γ the estimates b̂ move its 0.2 s IAE by ~1e-12 of its value too)
    (
        "lv-multi-fault",
        "adaptive-sta",
        0.3,
        {0: 0.1, 1: -0.08, 2: 0.09},
        5e-3,
        {"gamma_p": 1e6},
        3e-4,
    ),
    ("flexarm-tracking", "asosmc", 0.2, {0: 0.05, 2: -0.04}, 0.5, {"gamma": 1e3}, 3e-5),
]


@pytest.mark.slow
@pytest.mark.parametrize("name, ctrl, t_final, offset, eps, scaled, h", FD_CASES)
def test_tuning_objective_gradient_matches_central_differences(
    name, ctrl, t_final, offset, eps, scaled, h
):
    """jax.grad of the objective tune minimises, d J/d θ_j for every tuned entry θ_j (log-gains),
    against a central difference, float64, tanh surrogate."""
    with jax.enable_x64(True):
        sc = js.scenarios.get(name, controller=ctrl, t_final=t_final).astype(jnp.float64)
        x0 = np.asarray(sc.x0).copy()
        for i, dx in offset.items():
            x0[i] += dx
        changes = {k: getattr(sc.gains, k) * v for k, v in scaled.items()}
        sc = sc.replace(x0=jnp.asarray(x0), gains=sc.gains.replace(**changes))
        space = gain_space(sc.gains)
        loss, theta0 = T.tuning_loss(
            sc, js.scenarios.sampler(name), 0, np.arange(4), "cvar50:iae", space, eps=eps
        )
        vg = jax.jit(jax.value_and_grad(loss))  # one compiled program for values and gradient
        f = lambda th: vg(th)[0]  # noqa: E731
        grad = np.asarray(vg(theta0)[1])
        assert float(f(theta0)) > 0

        for j, label in enumerate(space.names):
            e = np.zeros(space.size)
            e[j] = h
            fd = (float(f(theta0 + e)) - float(f(theta0 - e))) / (2 * h)
            assert grad[j] != 0.0, label
            assert abs(grad[j] - fd) <= 1e-4 * max(abs(fd), abs(grad[j])), (label, grad[j], fd)
        assert len(space.names) == (18 if ctrl == "adaptive-sta" else 20)


def _toy(**kw):
    return toy.scenario(t_final=1.0, **kw)


def test_diverging_gains_are_penalised_not_rewarded_and_the_gradient_is_assembled_right():
    """c = 600 makes the toy's sampled loop diverge on every sample: its metrics stop early (a raw
    IAE far below the paper's gains'), but the objective counts each failure as the penalty."""
    sc = _toy()
    bad_sc = sc.replace(gains=sc.gains.replace(c=600.0))
    paper = js.monte_carlo(sc, n=8, sampler=toy.sampler, progress=False)
    bad = js.monte_carlo(bad_sc, n=8, sampler=toy.sampler, progress=False)
    assert bad.failed.all() and not paper.failed.any()
    raw = bad.metrics["iae"].reshape(8, -1).sum(axis=1)  # the steps before each failure
    assert raw.max() < paper.total("iae").min()  # unpenalised, divergence would pay
    assert np.isnan(bad.total("iae")).all()  # which total() never offers as a value
    obj = tune_objective("cvar95:iae")
    space = gain_space(sc.gains)
    loss, theta0 = T.tuning_loss(sc, toy.sampler, 0, np.arange(8), obj, space)
    loss = jax.jit(loss)
    theta_bad = theta0.at[space.names.index("c")].set(np.log(600 / 2.0))
    assert float(loss(theta_bad)) == pytest.approx(1e6)  # the floor: no healthy sample
    assert float(loss(theta_bad)) > 1e4 * float(loss(theta0))
    val = validate(
        bad_sc, sampler=toy.sampler, key=js.sim.keys.seed_key(0), n_val=8, obj=obj, scales=[1.0]
    )
    assert val["failed"] == 8 and val["objective"] == pytest.approx(1e6)  # validation counts them
    # Some samples diverging (a ≈ 400 on one in four): each counts as 10 × the worst healthy one,
    # carries no gradient of its own, and the step's gradient (per-sample gradients weighted by
    # dJ/dv_i) is jax.grad of the objective.
    obj = tune_objective("mean:iae")
    idx = np.arange(12)
    loss_u, _ = T.tuning_loss(sc, toy.unstable_sampler, 0, idx, obj, space)
    mc = js.monte_carlo(sc, n=12, sampler=toy.unstable_sampler, progress=False)
    iae, failed = mc.total("iae"), mc.failed
    assert 0 < failed.sum() < 12
    J_ref, g_ref = jax.jit(jax.value_and_grad(loss_u))(theta0)
    assert float(J_ref) == pytest.approx(
        np.where(failed, 10 * iae[~failed].max(), iae).mean(), rel=1e-5
    )
    args = dict(sampler=toy.unstable_sampler, obj=obj, space=space, metrics=None, surrogate=None)
    v, fail, _, g = T._value_and_grads(sc.core(), key=js.sim.keys.seed_key(0), theta=theta0,
                                       base=sc.gains, eps=jnp.asarray(1.0), scales=jnp.ones(1),
                                       idx=jnp.asarray(idx), **args)  # fmt: skip
    J, grad, ok, n_bad = T._combine(obj, v, fail, g)
    assert bool(ok) and int(n_bad) == 0
    np.testing.assert_allclose(grad, g_ref, rtol=1e-5)
    assert float(J) == pytest.approx(float(J_ref), rel=1e-6)


@pytest.mark.slow
def test_frozen_gains_stay_put_and_bounds_hold():
    sc = _toy()
    res = js.tune(sc, n_train=8, n_val=8, steps=3, sampler=toy.sampler, frozen=("c",),
                  bounds={"k": (1.0, 1.6)}, learning_rate=1.0, baseline="cma")  # fmt: skip
    assert res.gains_tuned.c == sc.gains.c and res.gains_final.c == sc.gains.c
    assert 1.0 < res.gains_final.k < 1.6 and res.gains_final.k != sc.gains.k
    assert res.space.names == ("k",) and res.space.frozen == ("c",)
    assert 1.0 < res.gains_baseline.k < 1.6 and res.gains_baseline.c == sc.gains.c
    # rollouts: the paper's score, 3 gradient steps, 3 selection scores; the baseline the same
    assert res.rollouts_used == 8 * (1 + 3 + 3) and res.baseline["rollouts"] == res.rollouts_used
    assert res.validation["tuned"]["objective"] <= res.validation["paper"]["objective"]
    summary = res.summary()
    assert summary["val_objective_paper"] == res.validation["paper"]["objective"]
    assert summary["samples"] == {"validation": [0, 8], "training": [8, 16], "fresh_batches": False}


def _nan_gradient(m):
    """Finite value, NaN gradient: 0·√0 (d√x/dx = ∞ at 0)."""
    iae = jnp.sum(m["iae"])
    return iae + 0.0 * jnp.sqrt(iae - iae)


@pytest.mark.slow
def test_non_finite_gradients_are_skipped_and_reported():
    sc = _toy()
    res = js.tune(sc, n_train=8, n_val=8, steps=2, sampler=toy.sampler, baseline=None,
                  objective=Objective(fn=_nan_gradient), val_history=0)  # fmt: skip
    assert [s["step"] for s in res.skipped] == [1, 2]
    # CVaR95 of 8 samples weighs only the worst one: it is the one non-finite gradient that counts
    assert "non-finite gradient on 1 sample(s)" in res.skipped[0]["reason"]
    assert res.history["applied"] == [False, False]
    assert res.gains_final == sc.gains and res.gains_tuned == sc.gains
    assert res.summary()["skipped_steps"] == res.skipped


def test_objective_specs_and_gain_space_refusals():
    o = tune_objective("cvar90:iae+0.5*tv_rate")
    assert (o.risk, o.level, o.names) == ("cvar", 0.9, ("iae", "tv_rate"))
    assert tune_objective("mean:peak[1]").spec == "mean:peak[1]"
    # a weight in exponent form keeps its sign's + (a term ending in e does not)
    o = tune_objective("mean:iae+1e+3*tv_rate+itae")
    assert [(t.key, w) for t, w in o.terms] == [("iae", 1.0), ("tv_rate", 1000.0), ("itae", 1.0)]
    for bad, match in (
        ("cvar95:", "cannot read"),
        ("max:iae", "risk"),
        ("iae+-1*tv_rate", "must be > 0"),
    ):
        with pytest.raises(ValueError, match=match):
            tune_objective(bad)
    # an integer gain cannot move under a gradient: refused unless frozen (it had been listed
    # as tuned and come back unchanged)
    toy_gains = _toy().gains.replace(c=2)
    with pytest.raises(ValueError, match=r"ToyGains.c is an integer \(2\)"):
        gain_space(toy_gains)
    assert gain_space(toy_gains, frozen=("c",)).fields == ("k",)
    g = js.scenarios.get("lv-multi-fault").gains
    assert "centres" not in gain_space(g).fields  # the fuzzy rules are structure
    with pytest.raises(ValueError, match="did you mean 'lam'"):
        gain_space(g, frozen=("lamb",))
    with pytest.raises(ValueError, match="strictly inside"):
        gain_space(g, bounds={"lam": (1, 50)})
    with pytest.raises(ValueError, match="nothing to tune"):
        gain_space(toy.ToyGains(), frozen=("c", "k"))
    with pytest.raises(ValueError, match="unknown metric 'nosuch'"):
        js.tune(_toy(), n_train=4, n_val=4, steps=1, sampler=toy.sampler, objective="mean:nosuch")


def test_gains_file_round_trip_and_refusals(tmp_path):
    sc = js.scenarios.get("lv-multi-fault")
    gains = sc.gains.replace(lam=sc.gains.lam * np.float32(0.37))
    save_gains(tmp_path / "g.json", gains, sc)
    tuned = js.load_gains(tmp_path / "g.json")
    assert (tuned.controller, tuned.plant) == ("adaptive-sta", "launch-vehicle")
    np.testing.assert_array_equal(np.asarray(tuned.gains.lam), np.asarray(gains.lam))  # bit-exact
    got = js.scenarios.get("lv-multi-fault", gains=tuned)
    assert got.controller.name == "adaptive-sta" and got.gains.lam[0] == gains.lam[0]
    with pytest.raises(ValueError, match="for controller 'adaptive-sta', not 'sta'"):
        js.scenarios.get("lv-multi-fault", controller="sta", gains=tuned)
    with pytest.raises(ValueError, match="for plant 'launch-vehicle'"):
        js.scenarios.get("flexarm-regulation", gains=tuned)
    with pytest.raises(ValueError, match="must be of type ASOSMCGains"):
        js.scenarios.get("flexarm-regulation", gains=gains)
    arm = js.scenarios.get("flexarm-regulation")
    save_gains(tmp_path / "a.json", arm.gains.replace(k11=123.0), arm)
    assert (  # another task's gains, allowed (tests/test_gain_space.py: refused without)
        js.scenarios.get(
            "flexarm-tracking", gains=load_gains(tmp_path / "a.json", any_task=True)
        ).gains.k11
        == 123
    )
    rec = json.loads((tmp_path / "a.json").read_text())
    rec["gains"]["gamma"] = [1.0, 2.0]
    (tmp_path / "b.json").write_text(json.dumps(rec))
    with pytest.raises(ValueError, match=r"b.json: gains.gamma must have shape \(8,\)"):
        load_gains(tmp_path / "b.json")
    del rec["gains"]["k11"]
    (tmp_path / "d.json").write_text(json.dumps(rec))
    with pytest.raises(ValueError, match="gains lacks field 'k11'"):
        load_gains(tmp_path / "d.json")
    (tmp_path / "c.json").write_text("{}")
    with pytest.raises(ValueError, match="not a jaxsmc gains file"):
        load_gains(tmp_path / "c.json")
    # an integer gain (the MPC's horizons) is never truncated: 10.7 is refused, 10.0 is 10
    mpc = js.scenarios.get("flexarm-regulation", controller="mpc")
    save_gains(tmp_path / "m.json", mpc.gains, mpc)
    rec = json.loads((tmp_path / "m.json").read_text())
    for value, ok in ((10.7, False), (10.0, True)):
        rec["gains"]["np_"] = value
        (tmp_path / "m.json").write_text(json.dumps(rec))
        if ok:
            assert load_gains(tmp_path / "m.json").gains.np_ == 10
        else:
            with pytest.raises(ValueError, match=r"gains.np_ must be a whole number.*10.7"):
                load_gains(tmp_path / "m.json")


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "jaxsmc.cli", *args], capture_output=True, text=True, timeout=600
    )


@pytest.mark.slow
def test_cli_tune_writes_gains_that_montecarlo_reads(tmp_path, capsys):
    out = tmp_path / "tune"
    short = ["--set", "t_final=0.05", "--set", "integrator=euler"]  # Euler: half the compile
    r = _cli("tune", "flexarm-tracking", "--controller", "smc", *short, "--samples", "4",
             "--val-samples", "6", "--steps", "2", "--seed", "5", "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert "step 2/2" in r.stderr and "tuned" in r.stdout
    res = json.loads((out / "results.json").read_text())
    for key in ("val_objective_paper", "val_objective_tuned", "val_objective_baseline",
                "improvement_pct", "rollouts_used", "objective", "gains_tuned"):  # fmt: skip
        assert key in res, key
    assert res["versions"]["jax"] == jax.__version__ and "jaxlib" in res["versions"]
    gains = json.loads((out / "gains.json").read_text())
    assert gains["controller"] == "smc"
    # the file's re-check command repeats the settings the tuning ran with
    assert "--set t_final=0.05 --set integrator=euler --samples N" in gains["info"]["recheck"]
    # The validation samples are Monte-Carlo samples 0..5 of the seed: the command line, reading
    # the file, reproduces the tuned gains' validation (mean IAE = Σ of the printed axis means).
    r = _cli("montecarlo", "flexarm-tracking", "--gains", str(out / "gains.json"), *short,
             "--samples", "6", "--seed", "5", "--quiet")  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert "flexarm-tracking / smc: 6 samples, seed 5" in r.stdout
    means = [float(m) for m in re.findall(r"iae\.\w+ +mean (\S+)", r.stdout)]
    assert len(means) == 4
    assert sum(means) == pytest.approx(res["validation"]["tuned"]["iae_mean"], rel=2e-3)
    # Refusals (in-process: the same `main`), one line each, before any rollout.
    from jaxsmc.cli import main

    for argv, match in (
        (["simulate", "flexarm-tracking", "--controller", "asosmc", "--gains",
          str(out / "gains.json")], "is for controller 'smc', not 'asosmc'"),
        (["montecarlo", "lv-multi-fault", "--gains", str(out / "gains.json"), "--samples", "2"],
         "is for plant 'flexible-arm'"),
        (["tune", "flexarm-tracking", "--samples", "2", "--out", str(out)],
         "already holds a tuning result"),
        (["tune", "flexarm-tracking", "--objective", "cvar95:nosuch"], "unknown metric 'nosuch'"),
        (["tune", "flexarm-tracking", "--bound", "k11=1,2"], "strictly inside"),
        (["tune", "flexarm-tracking", "--lr", "inf"], "learning_rate must be a finite number"),
        (["tune", "flexarm-tracking", "--controller", "smc", "--eps", "inf,0.01", "--steps", "1"],
         "eps (surrogate width) must be finite"),
        (["tune", "flexarm-tracking", "--objective", "mean:peak[7]"],
         "metric 'peak' has 4 components (0..3), got component 7"),
        (["tune", "flexarm-tracking", "--controller", "mpc", "--eps", "0.1,0.01"],
         "mpc has no switching terms"),
    ):  # fmt: skip
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("jaxsmc: error:") and match in err[0], err


# -- issue 29: a headline that cannot hide failures, and a loop that does not take the bait ------
TESTS = __import__("pathlib").Path(__file__).resolve().parent
SPEED = "toy-speed"  # the toy with a per-sample speed limit: stiffer gains break it more often


def _speed_module(folder):
    """A user module registering the speed-limited toy, for `jaxsmc --import toy_speed`."""
    (folder / "toy_speed.py").write_text(
        f"import sys\nsys.path.insert(0, {str(TESTS)!r})\nimport toy\n"
        "from jaxsmc.scenarios import register\n"
        f"register({SPEED!r}, lambda: toy.scenario(name={SPEED!r}), toy.speed_limit_sampler, "
        "'the toy with a speed limit')\n"
    )


def _speed_cli(folder, *args, **kw):
    _speed_module(folder)
    cmd = [sys.executable, "-m", "jaxsmc", "--import", "toy_speed", "tune", SPEED, *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=folder, timeout=600, **kw)


@pytest.mark.slow
def test_cli_a_tuning_that_diverges_more_is_a_regression_with_failures_in_the_headline(tmp_path):
    """The step the tuner selects keeps every training sample healthy but diverges on 11 of 64
    validation samples against the start's 4. Priced against each candidate's own worst healthy
    value, the tuned CVaR95 read 23 % lower; now every failure costs the same fixed penalty (the
    start's), the headline shows each gain set's divergence and success rate with its interval,
    and the tuning is reported as a regression, not an improvement."""
    r = _speed_cli(tmp_path, "--samples", "16", "--val-samples", "64", "--steps", "2",
                   "--lr", "0.5", "--eval-every", "1", "--out", "out")  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((tmp_path / "out" / "results.json").read_text())
    val = res["validation"]
    assert val["tuned"]["failed"] > val["paper"]["failed"]  # the construction: more failures
    assert res["improvement_pct"] is None and "diverge on 11 of 64" in res["regression"]
    line = next(s for s in r.stdout.splitlines() if "tuned − paper" in s)
    assert "REGRESSION, not an improvement" in line and "lower" not in r.stdout
    # the worst 4 of 64 are failures for both: both CVaRs are the one fixed penalty
    penalty = res["failure_penalty"]
    assert "starting gains' training batch" in penalty["reference"]
    for name in ("paper", "tuned"):
        assert val[name]["objective"] == pytest.approx(penalty["value"], rel=1e-6)
    for name in ("paper", "tuned", "baseline"):
        row = next(s for s in r.stdout.splitlines() if s.startswith(f"  {name} "))
        k = val[name]["failed"]
        lo, hi = (100 * x for x in val[name]["failed_ci95"])
        assert f"diverged {k}/64" in row and f"(Wilson 95 % [{lo:.1f}, {hi:.1f}] %)" in row, row
        assert "success" in row
    assert res["headline"] == r.stdout.splitlines()[: len(res["headline"])]


def test_selection_never_trades_healthy_samples_for_failures_unless_asked():
    """A stated failure penalty (0.5) below a healthy sample's mean value (1) makes divergence
    pay on the objective: the objective alone picks an iterate (and a baseline) with more
    training failures; the default rule picks the fewest, then the lowest objective."""
    sc = toy.scenario(t_final=1.0)
    obj = tune_objective("mean:iae", failure=0.5)
    kw = dict(n_train=8, n_val=8, steps=6, sampler=toy.speed_limit_sampler, objective=obj,
              learning_rate=0.5, eval_every=1, val_history=0)  # fmt: skip
    safe = js.tune(sc, **kw)
    asked = js.tune(sc, selection="objective", **kw)
    ev = safe.evals  # the same iterates, scored on the training batch
    assert asked.evals == ev and max(ev["train_failed"]) > ev["train_failed"][0]
    safe_at, asked_at = ev["step"].index(safe.selected_step), ev["step"].index(asked.selected_step)
    assert ev["train_failed"][safe_at] == min(ev["train_failed"])
    assert ev["train_true"][asked_at] == min(ev["train_true"]) < ev["train_true"][safe_at]
    assert ev["train_failed"][asked_at] > ev["train_failed"][safe_at]  # the trade it was asked for
    assert asked.baseline["train_failed"] > safe.baseline["train_failed"]  # the baseline's too
    assert safe.baseline["train_failed"] <= ev["train_failed"][0]
    assert asked.regression and np.isnan(asked.improvement_pct)  # and it says so
    assert not safe.regression
    assert "the lowest objective)" in asked.headline()


def _toy_600():
    return toy.scenario(name="toy-600", gains=toy.ToyGains(c=600.0))


def test_all_diverged_start_refused_and_an_all_diverging_step_backtracked(capsys):
    """c = 600 diverges on every sample: refused in one line after the start's score, before
    the loop. lr = 6 on the speed-limited toy: Adam's first step breaks the limit on all 8
    training samples; it is halved until one holds (found by the next step's gradient rollouts,
    for the last step by its selection score) and the history and headline say so."""
    from jaxsmc.cli import main

    sc = toy.scenario(t_final=1.0)
    start = r"every training sample diverges under the starting gains: 8 of 8 \(training samples"
    with pytest.raises(ValueError, match=start + r" \[8, 16\) of seed 0"):
        js.tune(sc.replace(gains=sc.gains.replace(c=600.0)), n_train=8, n_val=8, steps=1,
                sampler=toy.sampler)  # fmt: skip
    res = js.tune(sc, n_train=8, n_val=8, steps=2, sampler=toy.speed_limit_sampler,
                  objective="mean:iae", learning_rate=6.0, eval_every=1, baseline=None,
                  val_history=0)  # fmt: skip
    assert [(b["step"], b["halvings"]) for b in res.backtracked] == [(1, 1), (2, 2)]
    assert res.history["applied"] == [True, True] and res.stopped is None
    assert "step 1: every training sample diverged after it; retried at 1/2 of it" in (
        res.headline()
    )
    assert res.summary()["backtracked_steps"] == res.backtracked
    final = js.monte_carlo(res.scenario_with("final"), n=16, sampler=toy.speed_limit_sampler,
                           progress=False)  # fmt: skip
    assert not final.failed[8:].all()  # the final gains keep a training sample
    # the command line: one line, exit 2
    js.scenarios.register("toy-600", _toy_600, toy.sampler, "the toy at c = 600: diverges")
    assert main(["tune", "toy-600", "--samples", "4", "--val-samples", "4", "--steps", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "every training sample diverges under the starting gains" in err[0]


def _zero(m):
    return 0.0 * jnp.sum(m["iae"])


def _nan(m):
    return jnp.sum(m["iae"]) * jnp.nan


def test_objectives_the_run_cannot_see_are_refused(capsys):
    """A weight float32 turns into 0 (1e-50), or that cannot move a sum beside another (1e-9 next
    to 1), is refused naming it before any rollout; an objective that is 0, or a term that is not
    finite, on every healthy training sample at the start is refused (not "nan % lower")."""
    from jaxsmc.cli import main

    sc = _toy()
    kw = dict(n_train=4, n_val=4, steps=1, sampler=toy.sampler)
    for spec, match in (
        ("mean:1e-50*iae", "objective weight 1e-50 of iae is outside what a float32 run carries"),
        ("mean:1e+30*iae", "objective weight 1e+30 of iae is outside"),
        ("mean:iae+1e-9*tv_rate", "objective weight 1e-09 of tv_rate is below float32's resolu"),
    ):
        with pytest.raises(ValueError, match=re.escape(match)):
            js.tune(sc, objective=spec, **kw)
    assert main(["tune", "flexarm-tracking", "--objective", "cvar95:1e-50*iae"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "objective weight 1e-50 of iae" in err[0], err
    with pytest.raises(ValueError, match="is 0 on every healthy training sample"):
        js.tune(sc, objective=Objective(fn=_zero), **kw)
    with pytest.raises(ValueError, match="objective term _nan is not finite on any healthy"):
        js.tune(sc, objective=Objective(fn=_nan), **kw)


def test_an_interrupted_tuning_keeps_its_steps_and_resumes_to_the_same_result(tmp_path):
    """Ctrl-C after step 2 of 4 (a progress callback raising KeyboardInterrupt, as SIGINT does):
    TuneInterrupted says what is kept; DIR/tune_state.json holds the finished steps; the same
    call with resume=True gives the uninterrupted result exactly; another tuning in that folder,
    or a plain rerun, is refused."""
    sc = toy.scenario(t_final=1.0)
    kw = dict(n_train=8, n_val=8, steps=4, sampler=toy.speed_limit_sampler, objective="mean:iae",
              learning_rate=0.5, eval_every=1, baseline="cma")  # fmt: skip
    whole = js.tune(sc, **kw)

    def ctrl_c(line):
        if line.startswith("  step 2/"):  # said once step 2 is kept
            raise KeyboardInterrupt

    out = tmp_path / "t"
    with pytest.raises(T.TuneInterrupted, match=r"2 of 4 steps finished and are kept in .*"
                                                r"tune_state.json; rerun .* --resume"):  # fmt: skip
        js.tune(sc, out=out, progress=ctrl_c, **kw)
    assert json.loads((out / T.STATE).read_text())["step"] == 2
    assert not (out / "results.json").exists()
    with pytest.raises(ValueError, match="holds an interrupted tuning .2 steps finished.; pass "
                                         "--resume"):  # fmt: skip
        js.tune(sc, out=out, **kw)
    with pytest.raises(ValueError, match=r"another tuning \(differs in: .*tuning.steps \(4 th"):
        js.tune(sc, out=out, resume=True, **{**kw, "steps": 5})
    res = js.tune(sc, out=out, resume=True, **kw)
    assert res.gains_tuned == whole.gains_tuned and res.gains_final == whole.gains_final
    assert res.evals == whole.evals and res.history == whole.history
    assert res.rollouts_used == whole.rollouts_used and res.baseline == whole.baseline
    assert not (out / T.STATE).exists() and (out / "gains.json").exists()
    with pytest.raises(ValueError, match="holds no interrupted tuning"):
        js.tune(sc, out=tmp_path / "empty", resume=True, **kw)


def test_nested_gains_say_what_they_are():
    """A cascade's gains live in nested gains objects, which the tuner does not reach: the
    refusal names them, their fields and what can be done."""
    g = js.scenarios.get("rlv-case1").gains
    with pytest.raises(ValueError) as err:
        gain_space(g)
    msg = str(err.value)
    assert "nested in outer (GuidanceGains: k_scale" in msg and "inner (AttitudeGains: c" in msg
    assert "--set gains.outer.k_scale=V" in msg


@pytest.mark.slow
def test_cli_ctrl_c_during_tune_exits_130_keeps_its_steps_and_resumes(tmp_path):
    """SIGINT after step 2 of 6: exit 130 with tune's own line (no "finished chunks", which tune
    has none of), the finished steps on disk, and `--resume` ends where the uninterrupted
    command ends, gains bit for bit."""
    import signal

    _speed_module(tmp_path)
    cmd = [sys.executable, "-m", "jaxsmc", "--import", "toy_speed", "tune", SPEED, "--set",
           "t_final=1", "--samples", "8", "--val-samples", "8", "--steps", "6", "--lr", "0.5",
           "--objective", "mean:iae", "--eval-every", "1", "--out"]  # fmt: skip
    p = subprocess.Popen([*cmd, "cut"], cwd=tmp_path, text=True, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE)  # fmt: skip
    seen = []
    for line in p.stderr:
        seen.append(line)
        if line.startswith("  step 2/6"):
            p.send_signal(signal.SIGINT)
            break
    _, err = p.communicate(timeout=600)
    err = "".join(seen) + err
    assert p.returncode == 130, err[-3000:]
    last = err.strip().splitlines()[-1]
    assert re.fullmatch(r"jaxsmc: interrupted; [2-6] of 6 steps finished and are kept in "
                        r"cut/tune_state.json; rerun the same command with --resume to "
                        r"continue", last), last  # fmt: skip
    assert "chunks" not in err
    kept = json.loads((tmp_path / "cut" / "tune_state.json").read_text())
    assert kept["step"] >= 2 and not (tmp_path / "cut" / "results.json").exists()
    for out, extra in (("cut", ["--resume"]), ("whole", [])):
        r = subprocess.run([*cmd, out, *extra], cwd=tmp_path, capture_output=True, text=True,
                           timeout=600)  # fmt: skip
        assert r.returncode == 0, r.stderr[-3000:]
    cut, whole = (json.loads((tmp_path / d / "gains.json").read_text()) for d in ("cut", "whole"))
    assert cut["gains"] == whole["gains"]
    cut, whole = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("cut", "whole"))
    assert cut["evaluations"] == whole["evaluations"] and cut["history"] == whole["history"]
