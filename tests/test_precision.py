"""float32 values in a float64 run are named: a scenario built outside jax.enable_x64 and then
cast (``astype(jnp.float64)``) carries float32's 0.0500000007 for 0.05, and a float64 reference
check of it agrees to ~1e-7 instead of ~1e-13 with no other hint."""

import os
import subprocess
import sys
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.pytree import InputWarning
from tests import toy


def _quiet(sc):
    """``sc.validate()`` with every InputWarning an error: no false positive."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", InputWarning)
        return sc.validate()


def test_float32_rounded_field_is_warned_in_a_float64_run():
    built32 = toy.scenario(x0=jnp.asarray([0.05, 0.0]), model=toy.ToyParams(d=jnp.asarray(0.2)))
    with jax.enable_x64(True):
        sc = built32.astype(jnp.float64)
        assert sc.x0.dtype == jnp.float64 and float(sc.x0[0]) == float(np.float32(0.05))
        with pytest.warns(InputWarning) as got:
            js.simulate(sc, log_every=100)
        msg = str(got[0].message)
        assert msg.startswith("model.d = 0.20000000298023224 in a float64 run is the float32 ")
        assert "rounding of 0.2 (also x0[0])" in msg and "jax.enable_x64" in msg
        # a float32 leaf in a float64 run is the same: params.d named
        mixed = toy.scenario(x0=jnp.asarray([0.0, 0.0]), params=toy.ToyParams(d=np.float32(0.2)))
        assert [p for p, _, _ in mixed.float32_rounded()] == ["params.d"]
        # the same numbers built inside x64, and exactly representable ones built in float32
        _quiet(toy.scenario(x0=jnp.asarray([0.05, 0.0])).astype(jnp.float64))
    exact32 = toy.scenario(
        x0=jnp.asarray([0.5, -1.0]), params=toy.ToyParams(m=jnp.asarray(0.25), d=jnp.asarray(3.0))
    )
    with jax.enable_x64(True):
        _quiet(exact32.replace(ref_params=jnp.asarray(2.0**-30)).astype(jnp.float64))
    _quiet(built32)  # a float32 run is a float32 run


def test_no_registered_scenario_is_float32_rounded_in_float64():
    with jax.enable_x64(True):
        for name in js.scenarios.names():
            _quiet(js.scenarios.get(name).astype(jnp.float64))


MODULE = """
import numpy as np
import jaxsmc as js
from jaxsmc.scenarios import register


def nominal():
    sc = js.scenarios.get("flexarm-regulation", t_final=0.01)
    amp = np.asarray([0.05, 0.03], np.float32)  # a table kept in float32, e.g. read from a file
    return sc.replace(params=sc.params.replace(dist_amp=amp))


register("f32-arm", nominal, js.scenarios.sampler("flexarm-regulation"), "a float32 table")
"""


@pytest.mark.slow
def test_cli_float64_run_names_the_float32_field(tmp_path):
    (tmp_path / "f32mod.py").write_text(MODULE)
    env = {**os.environ, "JAX_ENABLE_X64": "1"}

    def run(*args):
        r = subprocess.run(
            [sys.executable, "-m", "jaxsmc.cli", *args], capture_output=True, text=True,
            cwd=tmp_path, env=env, timeout=600,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr[-3000:]
        return r.stderr

    err = run("--import", "f32mod", "simulate", "f32-arm", "--quiet")
    lines = [line for line in err.splitlines() if "float32" in line]
    assert len(lines) == 1, err
    assert lines[0].startswith(
        "jaxsmc: warning: params.dist_amp[0] = 0.05000000074505806 in a float64 run is the "
        "float32 rounding of 0.05:"
    ), lines[0]
    err = run("simulate", "flexarm-regulation", "--set", "t_final=0.01", "--quiet")
    assert "float32" not in err, err
