"""A fifth system, as docs/architecture.md says one is added: one folder (its plant and its
scenario, importing ``jaxsmc.extend`` only) plus one registry line; then every tool runs on it,
the ``jaxsmc`` command included."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

import jaxsmc as js

NAME = "pendulum-hold"

PLANT = '''
"""A damped pendulum: m l² θ̈ = −m g l sin θ − b θ̇ + u."""
import jax.numpy as jnp

from jaxsmc.extend import Plant, check_nonnegative, check_positive, pytree_dataclass


@pytree_dataclass
class Params:
    m: float = 1.0  # kg
    l: float = 0.5  # m
    g: float = 9.81  # m/s²
    b: float = 0.05  # N m s

    def validate(self):
        for name in ("m", "l", "g"):
            check_positive(f"Params.{name}", getattr(self, name))
        check_nonnegative("Params.b", self.b)
        return self


def dynamics(t, x, u, p):
    ml2 = p.m * p.l**2
    return jnp.stack([x[1], (-p.m * p.g * p.l * jnp.sin(x[0]) - p.b * x[1] + u[0]) / ml2])


def energy(x, p):
    return 0.5 * p.m * p.l**2 * x[..., 1] ** 2 + p.m * p.g * p.l * (1.0 - jnp.cos(x[..., 0]))


PLANT = Plant(
    name="pendulum",
    dynamics=dynamics,
    error=lambda x, ref, p: x[:1] - ref[:1],
    command=lambda x, ref, p: ref[:1],
    within_bounds=lambda x, p: jnp.abs(x[1]) < 1e3,
    error_names=("angle",),
    state_names=("angle", "rate"),
)
'''

SCENARIOS = '''
"""Hold the pendulum at 0.5 rad with a sliding-mode law on s = ė + c e."""
import jax.numpy as jnp
import numpy as np

from jaxsmc.extend import (
    Controller, Dispersion, Scenario, Switching, Uncertain, check_positive, pytree_dataclass,
    switch,
)
from pendulum.plant import PLANT, Params


@pytree_dataclass
class Gains:
    c: float = 4.0
    k: float = 3.0
    switching: Switching = Switching("sign", 0.01)

    def validate(self):
        check_positive("Gains.c", self.c)
        check_positive("Gains.k", self.k)
        self.switching.validate("Gains.switching")
        return self


def step(gains, model, state, t, y, ref, dt):
    e, de = y[0] - ref[0], y[1]
    s = de + gains.c * e
    ml2 = model.m * model.l**2
    u = ml2 * (-gains.c * de - gains.k * switch(s, gains.switching))
    u = u + model.m * model.g * model.l * jnp.sin(y[0]) + model.b * y[1]
    return jnp.stack([u]), state


SMC = Controller(
    name="smc",
    init=lambda gains, model, t0, y0, ref0: (),
    step=step,
    gains_type=Gains,
    default_gains=lambda task="": Gains(),
    surface=lambda gains, model, state, t, y, ref: jnp.stack([y[1] + gains.c * (y[0] - ref[0])]),
)


def hold() -> Scenario:
    return Scenario(
        params=Params(), model=Params(), gains=Gains(), ref_params=0.5,
        x0=np.array([0.0, 0.0]), name="pendulum-hold", plant=PLANT, controller=SMC,
        reference=lambda t, x, rp: jnp.stack([rp, 0.0 * rp]),
        t_final=3.0, dt=1e-3, controllers=(("smc", SMC),),
    )


DISPERSION = Dispersion((
    Uncertain("params.m", "uniform", 0.8, 1.2, mode="scale"),
    Uncertain("params.b", "uniform", 0.0, 0.2),
))
'''

#: the one registry line
INIT = (
    "from jaxsmc.extend import register\n"
    "from pendulum import scenarios\n\n"
    f'register("{NAME}", scenarios.hold, scenarios.DISPERSION, "a pendulum held at 0.5 rad")\n'
)


@pytest.fixture(scope="module")
def pendulum(tmp_path_factory):
    root = tmp_path_factory.mktemp("fifth")
    folder = root / "pendulum"
    folder.mkdir()
    for name, code in (("plant", PLANT), ("scenarios", SCENARIOS), ("__init__", INIT)):
        (folder / f"{name}.py").write_text(textwrap.dedent(code))
    sys.path.insert(0, str(root))
    import pendulum

    yield root, pendulum
    sys.path.remove(str(root))
    for mod in [m for m in sys.modules if m == "pendulum" or m.startswith("pendulum.")]:
        del sys.modules[mod]
    js.scenarios._REGISTRY.pop(NAME, None)


def test_the_folder_imports_the_extension_face_only(pendulum):
    root, _ = pendulum
    for path in (root / "pendulum").glob("*.py"):
        lines = [x for x in path.read_text().splitlines() if "jaxsmc" in x and "import" in x]
        assert all(x.startswith("from jaxsmc.extend import") for x in lines), (path, lines)


def test_the_unforced_undamped_plant_keeps_its_energy(pendulum):
    """A physics check of the new plant through js.simulate (RK4, 1 ms, float64): with u = 0 and
    b = 0 the energy ½ m l² θ̇² + m g l (1 − cos θ) stays what it was, to RK4's 1e-10."""
    _, pm = pendulum
    zero = js.extend.Controller(
        "zero",
        init=lambda g, m, t, y, r: (),
        step=lambda g, m, s, t, y, r, dt: (0.0 * y[:1], s),
        gains_type=type(None),
        default_gains=lambda task="": None,
    )
    with jax.enable_x64(True):
        sc = js.scenarios.get(NAME)
        sc = sc.replace(
            params=pm.plant.Params(b=0.0), controller=zero, gains=None, controllers=()
        ).replace(x0=np.array([1.0, 0.0]))
        tr = js.simulate(sc.astype(np.float64), log_every=10)
        e = np.asarray(pm.plant.energy(tr.x, sc.params))
    assert np.ptp(tr.x[:, 0]) > 1.5  # it swings
    assert np.max(np.abs(e - e[0])) < 1e-10 * e[0], np.max(np.abs(e - e[0]))


@pytest.mark.slow
def test_every_tool_runs_on_the_registered_name(pendulum, tmp_path):
    root, _ = pendulum
    assert NAME in js.scenarios.names()
    tr = js.simulate(js.scenarios.get(NAME), log_every=1)
    s = np.abs(tr.s[:, 0])
    assert s[tr.t >= 1.0].max() < 0.05 and abs(tr.e[-1, 0]) < 0.01  # reached, then slides
    mc = js.monte_carlo(js.scenarios.get(NAME), n=8, seed=0, progress=False)
    assert not mc.failed.any() and mc.inputs["params.m"].shape == (8,)
    out = tmp_path / "tr.json"
    r = subprocess.run(
        [sys.executable, "-c", "import sys; from jaxsmc.cli import main; sys.exit(main())",
         "--import", "pendulum", "simulate", NAME, "--json", str(out)],
        cwd=root, capture_output=True, text=True, timeout=300,
        env={**__import__("os").environ, "PYTHONPATH": str(Path(js.__file__).parents[1])},
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    iae = json.loads(out.read_text())["metrics"]["iae"]
    np.testing.assert_array_equal(np.asarray(iae, np.float32), tr.metrics["iae"])
