"""Issue 29: the gain space, gains files and the settings a law reads.

- signed gains are tuned (log magnitude, sign held), a 0 entry is held and named, and the summary
  names every held field with its reason;
- a law whose switching is already continuous (tanh or sat: the design) trains as deployed;
- structure is declared on the gains class (``structure_field``) and never tuned;
- a gains file of another scenario or task is refused unless ``--gains-any-task``;
- a setting or gains-file field the selected law does not read is refused.

Through the command line as a user types it (a user's module with ``--import``, tiny runs).
"""

import dataclasses
import json
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.analysis.gain_space import REASONS, gain_space
from jaxsmc.analysis.surrogate import training_law
from jaxsmc.gains import save_gains
from jaxsmc.pytree import structure
from jaxsmc.scenarios import load_gains

# A user's plant: ẍ = u + d sin(3t), an LQR-like state feedback u = K·(e, ė) (negative entries)
# plus a feed-forward gain ff (0 here) and a tanh reaching term whose tanh is the design, the
# command limited to ±u_max (an output limit: structure, as docs/extending.md declares it).
USER_MODULE = """
import jax, jax.numpy as jnp
from jaxsmc.sim.dispersion import Dispersion, Uncertain
from jaxsmc.controllers.switching import Switching, switch
from jaxsmc.pytree import pytree_dataclass, structure_field
from jaxsmc.scenarios import register
from jaxsmc.sim.scenario import Scenario
from jaxsmc.sim.system import Controller, Plant


@pytree_dataclass
class P:
    d: float = 0.3


@pytree_dataclass
class G:
    K: jnp.ndarray
    c: float = 2.0
    k: float = 0.5
    ff: float = 0.0
    u_max: float = structure_field(5.0)
    switching: Switching = Switching("tanh", 0.05)


def step(g, m, st, t, y, r, dt):
    e, de = y[0] - r[0], y[1]
    u = g.K[0] * e + g.K[1] * de - g.k * switch(de + g.c * e, g.switching) + g.ff * r[0]
    return jnp.stack([jnp.clip(u, -g.u_max, g.u_max)]), st


PLANT = Plant("user-di", lambda t, x, u, p: jnp.stack([x[1], u[0] + p.d * jnp.sin(3 * t)]),
              lambda x, r, p: x[:1] - r[:1], state_names=("x", "v"), error_names=("x",))
LAW = Controller("lqr-smc", lambda g, m, t, y, r: (), step, G,
                 lambda task="": G(K=jnp.asarray([-2.0, -3.0])))


def nominal():
    return Scenario(params=P(), model=P(), gains=G(K=jnp.asarray([-2.0, -3.0])),
                    ref_params=None, x0=jnp.asarray([1.0, 0.0]), name="user-di", plant=PLANT,
                    controller=LAW, reference=lambda t, x, rp: jnp.zeros(1), t_final=0.5,
                    dt=0.01, controllers=(("lqr-smc", LAW),))


register("user-di", nominal, Dispersion((Uncertain("params.d", "uniform", -1.0, 1.0),)),
         "a user's double integrator")
"""


def _run(*args, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", "jaxsmc.cli", *args],
        capture_output=True, text=True, timeout=600, cwd=cwd,
    )  # fmt: skip


def _refused(*args, match, cwd=None):
    r = _run(*args, cwd=cwd)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, (r.returncode, r.stderr[-3000:])
    assert len(lines) == 1 and lines[0].startswith("jaxsmc: error:"), r.stderr[-3000:]
    assert match in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def user(tmp_path):
    (tmp_path / "user_di.py").write_text(USER_MODULE)
    return tmp_path


def _tune_user(folder, *extra):
    out = folder / "out"
    r = _run("--import", "user_di", "tune", "user-di", "--samples", "4", "--val-samples", "4",
             "--steps", "3", "--no-baseline", "--out", str(out), *extra, cwd=folder)  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    return r, json.loads((out / "results.json").read_text())


# -- items 4 and 5: signed gains, held gains named; a smooth-by-design law trains as deployed --
@pytest.mark.slow
def test_cli_tune_signed_gains_held_fields_and_the_law_trained(user):
    """The user's LQR-like feedback K = [-2, -3] is tuned in log magnitude, its sign held (it
    had been frozen without a word, the summary saying "3 gains"); the 0 feed-forward gain is
    held and named with its reason (progress line, printed summary, results.json), and so is the
    output limit u_max, declared structure_field as docs/extending.md says. The law is
    tanh(s/0.05) by design: every step trains that very law (it had been annealed to 5e-4, a
    near-sign law, and deployed at 0.05); under the sign switching the surrogate is trained and
    the output says the two differ."""
    r, res = _tune_user(user, "--lr", "0.5")
    assert {"K[0]", "K[1]", "c", "k"} <= set(res["tuned"])
    K = np.asarray(res["gains_final"]["K"])
    assert np.all(K < 0) and not np.allclose(K, [-2.0, -3.0])
    line = "4 gains tuned (K[0..1], c, k); held: ff (0: no sign nor magnitude to scale"
    assert line in r.stdout and line in r.stderr
    assert "u_max (structure, declared by its gains class)" in r.stdout
    assert "switching (the law's switching, not a gain)" in r.stdout
    assert res["held"] == {REASONS["zero"]: ["ff"], REASONS["structure"]: ["u_max"],
                           REASONS["switching"]: ["switching"]}  # fmt: skip
    assert res["gains_final"]["u_max"] == 5.0
    assert res["history"]["eps"] == [0.05] * 3 and res["surrogate"] is None
    law = res["training_law"]
    assert law == {"trained": "tanh(s/ε), ε = 0.05", "deployed": "tanh(s/ε), ε = 0.05",
                   "as_deployed": True}  # fmt: skip
    assert "trained as deployed: tanh(s/ε), ε = 0.05" in r.stdout
    (user / "out").rename(user / "out-tanh")
    r, res = _tune_user(user, "--set", "switching=sign")
    assert res["history"]["eps"][0] == 0.05 and res["history"]["eps"][-1] == pytest.approx(5e-4)
    assert res["training_law"]["as_deployed"] is False
    assert (
        "trained on tanh(s/ε), ε 0.05 → 0.0005 (annealed); deployed (every reported number): "
        "sign(s)" in r.stdout
    )


def test_the_training_law_is_the_deployed_one_unless_the_law_is_sign():
    """sat and tanh are designs, trained as deployed; sign trains on the annealed surrogate."""
    sc = js.scenarios.get("flexarm-tracking", controller="smc")
    for kind, surrogate, same in (("sat", None, True), ("tanh", None, True),
                                  ("sign", "tanh", False)):  # fmt: skip
        g = js.controllers.switching.with_switching(sc.gains, kind=kind)
        law = training_law(g, surrogate, [0.2, 0.002])
        assert law["as_deployed"] is same, (kind, law)
    assert training_law(g, "tanh", [0.2, 0.002])["trained"] == (
        "tanh(s/ε), ε 0.2 → 0.002 (annealed)"
    )
    # a (0.2, 0.2) schedule of tanh on a tanh law of width 0.2 is that law: said so
    g = js.controllers.switching.with_switching(sc.gains, kind="tanh")
    assert training_law(g, "tanh", [0.2, 0.2])["as_deployed"]


def test_a_bound_tunes_a_zero_entry_linearly():
    mpc = js.scenarios.get("flexarm-tracking", controller="mpc").gains
    space = gain_space(mpc.replace(q=jnp.asarray([1.0, 0.0, 1.0, 1.0])))
    assert "q[1]" not in space.names and dict(zip(space.frozen, space.reasons))["q[1]"] == "zero"
    assert "q[1] (0: no sign nor magnitude to scale" in space.describe()
    space = gain_space(mpc.replace(q=jnp.asarray([1.0, 0.0, 1.0, 1.0])),
                         bounds={"q[1]": (-1.0, 1.0)})  # fmt: skip
    assert "q[1]" in space.names and space.frozen == ("ts", "np_", "nc", "preview")


def test_gain_space_holds_the_sign_and_refuses_what_cannot_be_tuned():
    g = js.scenarios.get("lv-multi-fault", controller="sta").gains
    g = g.replace(lam=jnp.asarray([-80.0, 0.0, 90.0], jnp.float32))
    space = gain_space(g, frozen=("alpha[1]",))
    assert space.names == ("c[0]", "c[1]", "c[2]", "lam[0]", "lam[2]", "alpha[0]", "alpha[2]")
    assert dict(zip(space.frozen, space.reasons)) == {
        "lam[1]": "zero", "alpha[1]": "frozen", "switching": "switching"
    }  # fmt: skip
    theta = jnp.linspace(-2.0, 2.0, space.size)
    lam = np.asarray(space.gains(theta, g).lam)
    assert lam[0] < 0 and lam[1] == 0 and lam[2] > 0
    np.testing.assert_allclose(space.theta(space.gains(theta, g), g), theta, rtol=1e-5, atol=1e-6)


# -- item 11: structure is declared on the gains class ----------------------------------------
STRUCTURE = {
    "AdaptiveSTAGains": {"centres", "widths", "scale"},
    "FANNCGains": {"centres_eta", "widths_eta", "centres_omega", "widths_omega", "scale_eta",
                   "scale_omega"},
    "ANNCGains": {"centres_eta", "widths_eta", "centres_omega", "widths_omega", "scale_eta",
                  "scale_omega"},
    "MRACGains": {"scale_eta", "scale_omega"},
    "GuidanceGains": {"max_dalpha", "max_dsigma", "alpha_min", "alpha_max"},
    "DifferentiatorGains": {"lam"},
}  # fmt: skip


def _gains_classes():
    """Every gains object of every controller of every registered scenario, nested loops too."""
    out = {}

    def walk(g):
        if dataclasses.is_dataclass(g) and not isinstance(g, js.controllers.switching.Switching):
            out.setdefault(type(g).__name__, g)
            for f in dataclasses.fields(g):
                walk(getattr(g, f.name))

    for name in js.scenarios.names():
        sc = js.scenarios.get(name)
        for _, ctrl in sc.controllers or ((sc.controller.name, sc.controller),):
            walk(ctrl.default_gains(sc.task))
    from jaxsmc.controllers import differentiator

    walk(differentiator.levant_gains(2, 1.0))  # the generic laws' building block
    return out


def test_structure_is_declared_on_every_gains_class_and_never_tuned():
    """Each gains class of the four systems says which of its fields are structure (an
    approximator's centres, widths and input scales, an output limit), and gain_space never tunes
    them: FANNC's widths and scales and MRAC's scales had been tuned, matched by no name list."""
    classes = _gains_classes()
    assert {"AdaptiveSTAGains", "FANNCGains", "MRACGains", "GuidanceGains", "SMCGains",
            "ASOSMCGains", "MPCGains", "STAGains", "AttitudeGains"} <= set(classes)  # fmt: skip
    for cls, g in classes.items():
        assert set(structure(g)) == STRUCTURE.get(cls, set()), cls
        try:
            space = gain_space(g)
        except ValueError as err:  # a cascade's own gains are its loops
            assert "no numeric gains" in str(err), (cls, err)
            continue
        assert not set(space.fields) & set(structure(g)), cls
        assert set(structure(g)) <= set(space.frozen), cls
    with pytest.raises(ValueError, match="widths_eta, which FANNCGains declares structure"):
        gain_space(classes["FANNCGains"], bounds={"widths_eta": (0.1, 100.0)})


@pytest.mark.slow
def test_cli_tune_never_moves_structure(tmp_path):
    """`jaxsmc tune hsv-case1 --controller mrac`: the regressors' input scales are held, named."""
    out = tmp_path / "t"
    r = _run("tune", "hsv-case1", "--controller", "mrac", "--set", "t_final=0.02", "--samples",
             "2", "--val-samples", "2", "--steps", "1", "--no-baseline",
             "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((out / "results.json").read_text())
    assert not {"scale_eta", "scale_omega"} & {n.split("[")[0] for n in res["tuned"]}
    assert res["gains_final"]["scale_eta"] == res["gains_paper"]["scale_eta"]
    assert "held: scale_eta, scale_omega (structure" in r.stdout


# -- item 10: a gains file of another scenario or task ----------------------------------------
@pytest.fixture
def files(tmp_path):
    arm = js.scenarios.get("flexarm-regulation", controller="smc")
    save_gains(tmp_path / "reg.json", arm.gains.replace(k1=arm.gains.k1 * 2), arm)
    lv = js.scenarios.get("lv-multi-fault", controller="smc")
    save_gains(tmp_path / "lv.json", lv.gains, lv)
    return tmp_path


SAID = "made on scenario 'flexarm-regulation' (task 'regulation'), not 'flexarm-tracking'"


def test_gains_file_of_another_scenario_or_task_is_refused_unless_allowed(files, capsys):
    """A flexarm-regulation file on flexarm-tracking, an lv-multi-fault file on
    lv-timevarying-fault (same task, another scenario): refused in one line by every command
    that takes --gains, before any rollout; --gains-any-task runs it and the output says so."""
    from jaxsmc.cli import main

    short = ["--set", "t_final=0.02"]
    for argv in (
        ["simulate", "flexarm-tracking", "--gains", str(files / "reg.json")],
        ["montecarlo", "flexarm-tracking", "--gains", str(files / "reg.json"), "--samples", "2"],
        ["simulate", "lv-timevarying-fault", "--gains", str(files / "lv.json")],
        ["simulate", "flexarm-tracking", "--gains-any-task"],
    ):
        assert main([*argv, *short]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and ("was made on scenario" in err[0] or "give --gains" in err[0])
        assert "--gains-any-task" in err[0], err
    assert main(["simulate", "flexarm-tracking", "--gains", str(files / "reg.json"),
                 "--gains-any-task", *short, "--json", str(files / "s.json")]) == 0  # fmt: skip
    assert SAID in capsys.readouterr().out
    assert SAID in json.loads((files / "s.json").read_text())["run"]["gains_foreign"]
    # the Python path: load_gains(..., any_task=True)
    with pytest.raises(ValueError, match="any_task=True"):
        js.scenarios.get("flexarm-tracking", gains=load_gains(files / "reg.json"))
    got = js.scenarios.get("flexarm-tracking", gains=load_gains(files / "reg.json", any_task=True))
    assert got.gains.k1 == js.scenarios.get("flexarm-regulation", controller="smc").gains.k1 * 2
    assert js.scenarios.get("flexarm-regulation", gains=load_gains(files / "reg.json"))


@pytest.mark.slow
def test_cli_montecarlo_report_says_the_gains_are_another_tasks(files):
    _refused("montecarlo", "flexarm-tracking", "--gains", str(files / "reg.json"), "--samples",
             "2", match=SAID)  # fmt: skip
    out = files / "mc"
    r = _run("montecarlo", "flexarm-tracking", "--gains", str(files / "reg.json"),
             "--gains-any-task", "--set", "t_final=0.02", "--samples", "2", "--quiet",
             "--envelope", "0", "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    assert SAID in r.stdout and "--gains-any-task" in r.stdout
    assert "--gains-any-task" in (out / "report.md").read_text()


# -- item 12: settings the law does not read ---------------------------------------------------
def test_settings_and_gains_file_fields_the_law_does_not_read_are_refused(tmp_path, capsys):
    """A width under the sign law, an observer under an explicit law or a first-order implicit
    one, from --set or from a gains file: refused in one line naming the setting (they had run
    without effect); what the law reads passes."""
    from jaxsmc.cli import main

    arm, short = "flexarm-tracking", ["--set", "t_final=0.01"]
    _refused("simulate", arm, *short, "--set", "switching_eps=5",
             match="--set switching_eps=5 has no effect: the sign law")  # fmt: skip
    sc = js.scenarios.get(arm, controller="sosmc")
    save_gains(tmp_path / "obs.json", sc.gains.replace(switching=sc.gains.switching.replace(
        observer=0.3)), sc)  # fmt: skip
    for argv, match in (
        (["tune", "lv-multi-fault", "--set", "gains.switching.eps=[0.1,0.1,0.1]"],
         "the sign law of AdaptiveSTAGains has no width"),
        (["montecarlo", arm, "--controller", "smc", "--samples", "2", "--set",
          "discretization=implicit", "--set", "gains.switching.observer=0.5"],
         "the implicit law of SMCGains has no observer"),
        (["simulate", arm, "--gains", str(tmp_path / "obs.json")],
         "gains.switching.observer = 0.3 has no effect: SOSMCGains's switching is explicit"),
    ):  # fmt: skip
        assert main([*argv, *short]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and match in err[0], err
    # what the law reads passes: a width with its tanh (in either order), the observer with
    # the implicit super-twisting law, a sign law's file carrying its default width
    from jaxsmc.cli import _scenario

    observer = load_gains(tmp_path / "obs.json")
    for sets, gains in (({"switching_eps": 0.1, "switching": "tanh"}, None),
                        ({"discretization": "implicit"}, observer)):  # fmt: skip
        assert _scenario(arm, "sosmc", sets, gains).gains.switching.kind in ("tanh", "sign")
    save_gains(tmp_path / "sign.json", sc.gains, sc)
    assert js.scenarios.get(arm, gains=load_gains(tmp_path / "sign.json"))
    with pytest.raises(ValueError, match="setting switching_eps=0.1 has no effect"):
        js.scenarios.get(arm, switching_eps=0.1)
