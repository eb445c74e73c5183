"""The plant, controllers and scenario of notebooks/bring_your_own_plant.py, tested as
docs/extending.md says a new plant should be: the plant against a closed form, the controller's
finite-time convergence, the registered name through monte_carlo and the command line, one gain's
gradient through the rollout against central differences, and validate() naming the field.

The code under test is the notebook's own: its imports and definitions (between the two marker
lines, less the one line of device setup) are executed here as a module, so the notebook and these
tests cannot drift apart.
"""

import sys
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.sim.scenario import Scenario
from jaxsmc.sim.system import Controller

NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "bring_your_own_plant.py"
BEGIN = "# --- definitions: begin"
END = "# --- definitions: end ---"


def _definitions() -> types.ModuleType:
    text = NOTEBOOK.read_text()
    assert BEGIN in text and END in text, "the notebook lost its definition markers"
    code = text[text.index(BEGIN) : text.index(END)]
    # the device setup must run before JAX starts: pytest has started it already
    lines = code.splitlines(keepends=True)
    setup = [i for i, line in enumerate(lines) if line.startswith("js.use_cpu_cores(")]
    assert len(setup) == 1
    code = "".join("\n" if i in setup else line for i, line in enumerate(lines))
    mod = types.ModuleType("byo_double_integrator")
    sys.modules[mod.__name__] = mod
    exec(compile(code, str(NOTEBOOK), "exec"), mod.__dict__)
    return mod


byo = _definitions()
# The notebook's code registered its scenario at import (collection) time; keep it registered only
# while this file's tests run, so the rest of the session sees the built-in scenarios alone.
_ENTRY = js.scenarios.entry(byo.NAME)
js.scenarios._REGISTRY.pop(byo.NAME)


@pytest.fixture(autouse=True, scope="module")
def _registered():
    js.scenarios._REGISTRY[byo.NAME] = _ENTRY
    yield
    js.scenarios._REGISTRY.pop(byo.NAME, None)


def test_plant_matches_the_closed_form():
    """Open loop with a constant input u0: x(t) = x0 + v0 t + ½ b u0 t² + (A/ω²)(sin φ − sin(ωt+φ))
    + (A cos φ / ω) t, through js.simulate (RK4, 1 ms) in float64."""
    u0, x0, v0 = 0.3, 0.2, -0.5
    p = byo.DIParams(b=1.3, dist_amp=0.7, dist_freq=2.5, dist_phase=0.4)
    hold = Controller(
        "hold",
        init=lambda g, m, t, y, r: (),
        step=lambda g, m, s, t, y, r, dt: (jnp.full((1,), u0, y.dtype), s),
        gains_type=type(None),
        default_gains=lambda task="": None,
    )
    with jax.enable_x64(True):
        sc = byo.nominal().replace(params=p, controller=hold, gains=None, t_final=3.0)
        sc = sc.replace(controllers=(("hold", hold),))  # validate() checks the name
        sc = sc.replace(x0=jnp.asarray([x0, v0])).astype(jnp.float64)
        tr = js.simulate(sc, log_every=10)
    t, (b, a, w, f) = tr.t, (p.b, p.dist_amp, p.dist_freq, p.dist_phase)
    x = x0 + v0 * t + 0.5 * b * u0 * t**2 + a / w**2 * (np.sin(f) - np.sin(w * t + f))
    x += a * np.cos(f) / w * t
    v = v0 + b * u0 * t + a / w * (np.cos(f) - np.cos(w * t + f))
    np.testing.assert_allclose(tr.x[:, 0], x, atol=1e-11)
    np.testing.assert_allclose(tr.x[:, 1], v, atol=1e-11)


def test_super_twisting_reaches_the_surface_in_finite_time():
    """On the nominal plant the sampled STA puts |s| inside 1e-4 m/s within 1 s and keeps it there
    (finite time, not asymptotic); then e decays as ė = −c e; ν converges to −d."""
    sc = byo.nominal()
    tr = js.simulate(sc, log_every=1)
    s = np.abs(tr.s[:, 0])
    outside = np.nonzero(s > 1e-4)[0]
    t_reach = tr.t[outside[-1] + 1]
    assert 0.3 < t_reach < 1.0, t_reach
    assert s[tr.t >= t_reach].max() < 1e-4
    after = tr.t >= 2.0  # on the surface ė = −c e: e(5 s) = e(2 s) exp(−3 c)
    ratio = tr.e[-1, 0] / tr.e[after][0, 0]
    assert abs(ratio - np.exp(-3.0 * sc.gains.c)) < 0.05 * np.exp(-3.0 * sc.gains.c), ratio
    d = byo.disturbance(tr.t, sc.params)
    assert np.max(np.abs(tr.signals["nu"][after, 0] + d[after])) < 0.02
    # the plain SMC on the same plant also reaches (k > |d|), with a discontinuous control
    smc = js.simulate(sc.replace(controller="smc"), log_every=1)
    assert np.abs(smc.s[smc.t >= 2.0, 0]).max() < 0.01
    assert smc.metrics["tv_rate"][0] > 100 * tr.metrics["tv_rate"][0]


def test_registered_name_runs_monte_carlo_and_the_cli(tmp_path, capsys):
    assert "byo-double-integrator" in js.scenarios.names()
    mc = js.monte_carlo(js.scenarios.get("byo-double-integrator"), n=16, seed=0, progress=False)
    assert mc.n == 16 and mc.controller == "sta" and not mc.failed.any()
    assert mc.success.all()  # every draw of the dispersion settles into ±1 cm by 3 s
    assert mc.metrics["iae"].shape == (16, 1)
    assert set(mc.inputs) >= {"params.b", "params.dist_amp", "x0[0]"}
    from jaxsmc.cli import main

    # in the process that registered the name, the command line runs it too (same program)
    assert main(["montecarlo", "byo-double-integrator", "--samples", "16", "--quiet"]) == 0
    assert "byo-double-integrator / sta: 16 samples" in capsys.readouterr().out
    assert main(["simulate", "byo-double-integrator", "--set", "gains.lam=-1"]) == 2
    assert "STAGains.lam must be > 0" in capsys.readouterr().err


def test_lambda_gradient_matches_central_differences():
    """d IAE / d λ through js.rollout (tanh switching, float64) against a Richardson-extrapolated
    central difference."""
    with jax.enable_x64(True):
        sc = js.scenarios.get(
            "byo-double-integrator", t_final=1.0, switching="tanh", switching_eps=0.05
        ).astype(jnp.float64)

        @jax.jit
        def iae(lam):
            return js.rollout(sc.replace(gains=sc.gains.replace(lam=lam))).metrics["iae"][0]

        lam = jnp.float64(5.0)
        ad = float(jax.grad(iae)(lam))

        def diff(h):
            return (float(iae(lam + h)) - float(iae(lam - h))) / (2 * h)

        fd = (4 * diff(5e-4) - diff(1e-3)) / 3
    assert ad != 0.0
    assert abs(ad - fd) <= 1e-5 * abs(fd), (ad, fd)


def test_validate_errors_name_the_field():
    from jaxsmc.controllers.switching import Switching

    cases = [
        ({"gains": byo.STAGains(lam=-1.0)}, "STAGains.lam must be > 0"),
        ({"gains": byo.STAGains(alpha=float("nan"))}, "STAGains.alpha must be finite"),
        ({"gains": byo.SMCGains(k=0.0), "controller": byo.SMC}, "SMCGains.k must be > 0"),
        ({"params": byo.DIParams(b=0.0)}, "DIParams.b must be > 0"),
        ({"params": byo.DIParams(dist_amp=-0.1)}, "DIParams.dist_amp must be >= 0"),
        ({"gains": byo.STAGains(switching=Switching("tanh"))}, "STAGains.switching.eps"),
        ({"x0": jnp.zeros(3)}, "x0 must have 2 entries"),
    ]
    for change, message in cases:
        with pytest.raises(ValueError, match=message):
            Scenario.replace(byo.nominal(), **change).validate()
    with pytest.raises(ValueError, match="dispersion entry params.b"):
        bad = byo.DISPERSION.replace_entry("params.b", low=-0.5)
        bad.validate(byo.nominal())


def test_registry_names_and_clashes():
    """get(name) runs under the registered name (its dispersion, its title), whatever the
    factory calls its scenario; a name held by another factory is refused in either order."""
    from jaxsmc.sim.dispersion import Dispersion, Uncertain

    narrow = Dispersion((Uncertain("params.b", "uniform", 0.99, 1.01, mode="scale"),))
    js.scenarios.register("byo-v2", byo.nominal, narrow, "a variant")
    try:
        assert js.scenarios.get("byo-v2").name == "byo-v2"
        mc = js.monte_carlo(js.scenarios.get("byo-v2"), n=4, seed=0, progress=False)
        assert set(mc.inputs) == {"params.b"}  # its own dispersion, not byo-double-integrator's
        js.scenarios.register("byo-v2", byo.nominal, narrow, "again")  # a cell run twice
        with pytest.raises(ValueError, match="'flexarm-regulation' is already registered"):
            js.scenarios.register("flexarm-regulation", byo.nominal, narrow, "mine")
        with pytest.raises(ValueError, match="'byo-v2' is already registered"):
            js.scenarios.register("byo-v2", lambda: byo.nominal(), narrow, "another factory")
    finally:
        js.scenarios._REGISTRY.pop("byo-v2", None)


def test_dispersion_entries_that_cannot_work_are_refused():
    """A continuous 'set' law into an integer field would truncate every draw; a virtual entry
    the finish hook ignores would fill mc.inputs with values that change nothing."""
    from jaxsmc.sim.dispersion import Dispersion, Uncertain

    sc = byo.nominal().replace(x0=jnp.asarray([1.0, 0.0]))
    whole = sc.replace(gains=sc.gains.replace(lam=5))
    with pytest.raises(ValueError, match="an integer field"):
        Dispersion((Uncertain("gains.lam", "uniform", 4.5, 5.5),)).validate(whole)
    ignored = Dispersion(
        (Uncertain("dist.scale", "uniform", 0.5, 1.5),),
        finish=lambda s, v: s,
        virtual=("dist.scale",),
    )
    with pytest.raises(ValueError, match="dist.scale .* never changes the scenario"):
        ignored.validate(sc)
    with pytest.raises(ValueError, match="x0 must be floating point"):
        sc.replace(x0=jnp.asarray([1, 0])).validate()


# -- the guide's lines on the dispersion and the tuner (issue 29, item 17) ---------------------
def test_guide_tied_in_scale_mode_writes_the_same_factor():
    """docs/extending.md: with mode="scale", tied=("model.b",) on params.b gives each path its own
    nominal × the same factor, keeping their ratio, not their value."""
    from jaxsmc.sim.batch import sample
    from jaxsmc.sim.dispersion import Dispersion, Uncertain

    disp = Dispersion(
        (Uncertain("params.b", "uniform", 0.8, 1.2, mode="scale", tied=("model.b",)),)
    )
    sc = byo.nominal().replace(params=byo.DIParams(b=1.3))
    disp.validate(sc)
    for i in range(4):
        s, inputs = sample(sc, disp, jax.random.PRNGKey(0), i)
        f = np.float32(inputs["params.b"])
        assert 0.8 <= f <= 1.2
        assert np.float32(s.params.b) == np.float32(1.3) * f
        assert np.float32(s.model.b) == f  # model.b's nominal is 1: the factor, not 1.3·f


def test_guide_finish_derives_a_parameter_from_the_drawn_ones():
    """docs/extending.md's finish(sc, values) -> sc: J = m l² follows every draw of m and l;
    dispersing J as well is refused (the hook overwrites it)."""
    from jaxsmc.pytree import pytree_dataclass
    from jaxsmc.sim.batch import sample
    from jaxsmc.sim.dispersion import Dispersion, Uncertain
    from jaxsmc.sim.system import Plant

    @pytree_dataclass
    class PendParams:
        mass: float = 1.0
        length: float = 0.5
        inertia: float = 0.25

    plant = Plant(
        "rotor",
        lambda t, x, u, p: jnp.stack([x[1], u[0] / p.inertia]),
        lambda x, r, p: x[:1],
        state_names=("angle", "rate"),
        error_names=("angle",),
    )
    hold = Controller(
        "hold",
        init=lambda g, m, t, y, r: (),
        step=lambda g, m, s, t, y, r, dt: (jnp.zeros((1,), y.dtype), s),
        gains_type=type(None),
        default_gains=lambda task="": None,
    )
    sc = Scenario(params=PendParams(), model=PendParams(), gains=None, ref_params=None,
                  x0=jnp.asarray([0.1, 0.0]), name="rotor", plant=plant, controller=hold,
                  reference=lambda t, x, rp: jnp.zeros(1), t_final=0.1, dt=0.01,
                  controllers=(("hold", hold),))  # fmt: skip
    seen = []

    def finish(sc, values):  # J = m l², whatever m and l were drawn
        seen.append(set(values))
        p = sc.params
        return sc.replace(params=p.replace(inertia=p.mass * p.length**2))

    entries = (
        Uncertain("params.mass", "uniform", 0.9, 1.1, mode="scale"),
        Uncertain("params.length", "uniform", 0.95, 1.05, mode="scale"),
    )
    disp = Dispersion(entries, finish=finish)
    disp.validate(sc)
    draws = jax.jit(jax.vmap(lambda i: sample(sc, disp, jax.random.PRNGKey(1), i)[0].params))(
        jnp.arange(8)
    )
    assert seen[-1] == {"params.mass", "params.length"}  # every entry's value, by path
    m, length, inertia = (np.asarray(getattr(draws, f)) for f in ("mass", "length", "inertia"))
    assert np.ptp(m) > 0 and np.ptp(length) > 0
    np.testing.assert_allclose(inertia, m * length**2, rtol=1e-6)
    both = Dispersion((*entries, Uncertain("params.inertia", "uniform", 0.2, 0.3)), finish=finish)
    with pytest.raises(ValueError, match="params.inertia .*finish hook overwrites it"):
        both.validate(sc)


@pytest.mark.slow
def test_guide_a_tanh_by_design_law_trains_as_deployed():
    """docs/extending.md: the guide's SMC with Switching("tanh", 0.05) as its gains' switching is
    tuned as that very law (every step at ε = 0.05, said in the summary); the same law with the
    sign switching trains on an annealed surrogate, and the summary says the two laws differ."""
    from jaxsmc.controllers.switching import Switching

    sc = js.scenarios.get(byo.NAME, controller="smc", t_final=0.2)
    kw = dict(n_train=2, n_val=2, steps=2, baseline=None, progress=False, val_history=0)
    res = js.tune(sc.replace(gains=byo.SMCGains(switching=Switching("tanh", 0.05))), **kw)
    assert res.history["eps"] == [0.05, 0.05] and res.training_law()["as_deployed"]
    assert "trained as deployed: tanh(s/ε), ε = 0.05" in res.headline()
    res = js.tune(sc, **kw)  # SMCGains' own switching: sign
    assert not res.training_law()["as_deployed"]
    assert "; deployed (every reported number): sign(s)" in res.headline()
