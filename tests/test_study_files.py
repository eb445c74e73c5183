"""Issue 29: a study's folder, its resume, its files, its signals and its error lines.

Through the command line as a user types it: a resume after the user's code changed, a full disk,
Ctrl-C in every phase, and one line instead of a traceback for what a user's code or files get
wrong.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

#: A user's module (``--import``): a toy plant whose disturbance and law gain are literals in its
#: code, as a user writes them; ``edit`` changes one of them.
USER_MODULE = '''
import jax
import jax.numpy as jnp
from jaxsmc.pytree import pytree_dataclass
from jaxsmc.scenarios import register
from jaxsmc.sim.scenario import Scenario
from jaxsmc.sim.system import Controller, Plant


@pytree_dataclass
class P:
    m: float = 1.0


@pytree_dataclass
class G:
    c: float = 2.0


def dynamics(t, x, u, p):
    return jnp.stack([x[1], (u[0] + DIST * jnp.sin(3.0 * t)) / p.m])


def step(gains, model, state, t, y, ref, dt):
    s = gains.c * (y[0] - ref[0]) + y[1]
    return (-model.m * gains.c * y[1] - GAIN * jnp.tanh(s / 0.05))[None], state


DIST = 0.2
GAIN = 1.5
LAW = Controller("smc", lambda g, m, t, y, r: (), step, G, lambda task="": G())
PLANT = Plant("toy", dynamics, lambda x, r, p: x[:1] - r, error_names=("x1",))


def nominal():
    return Scenario(
        params=P(), model=P(), gains=G(), ref_params=0.5, x0=jnp.zeros(2), name="my-toy",
        plant=PLANT, controller=LAW, reference=lambda t, x, rp: jnp.full((1,), rp),
        t_final=0.2, dt=0.01, controllers=(("smc", LAW),),
    )


def draw(key, sc):
    return sc.replace(params=sc.params.replace(m=jax.random.uniform(key, minval=0.5, maxval=1.5)))


register("my-toy", nominal, draw, "a user's toy")
'''


def _env(**extra):
    """The test's environment with this tree importable, no bytecode written (an edited module of
    the same size and second would be read from a stale .pyc) and ``extra``."""
    root = str(Path(__file__).resolve().parents[1])
    path = os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])
    return {**os.environ, "PYTHONPATH": path, "PYTHONDONTWRITEBYTECODE": "1", **extra}


def _jaxsmc(*args, cwd=None, env=None, **kw):
    """``jaxsmc ARGS`` as a user types it (the installed entry point's ``main``)."""
    return subprocess.run(
        [sys.executable, "-c", "import sys; from jaxsmc.cli import main; sys.exit(main())", *args],
        capture_output=True, text=True, timeout=600, cwd=cwd, env=env or _env(), **kw,
    )  # fmt: skip


def _one_line(r, rc, match):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == rc, (r.returncode, r.stderr[-3000:])
    assert lines and lines[-1].startswith("jaxsmc: error:") and match in lines[-1], r.stderr[-3000:]
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    return lines[-1]


# -- item 7: the program is fingerprinted -------------------------------------------------------
def test_resume_after_the_users_code_changed_is_refused(tmp_path):
    """A study of a user's module, the module edited (its disturbance ×10, its law's gain ×3,
    its sampler's range), one chunk missing: --resume refuses, naming the program and the edited
    module, and runs nothing; a comment added changes no program and resumes; the unedited module
    resumes to the same study."""
    (tmp_path / "user_plant.py").write_text(USER_MODULE)
    cmd = ["--import", "user_plant", "montecarlo", "my-toy", "--samples", "4", "--chunk-size",
           "2", "--envelope", "0", "--quiet", "--out", "mc"]  # fmt: skip
    r = _jaxsmc(*cmd, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    before = json.loads((tmp_path / "mc" / "summary.json").read_text())
    chunk = tmp_path / "mc" / "runs" / "smc" / "chunks" / "chunk_000001.npz"
    chunk.unlink()
    edits = (("DIST = 0.2", "DIST = 2.0"), ("GAIN = 1.5", "GAIN = 4.5"), ("maxval=1.5", "maxval=2"))
    for old, new in edits:
        assert old in USER_MODULE
        (tmp_path / "user_plant.py").write_text(USER_MODULE.replace(old, new))
        line = _one_line(_jaxsmc(*cmd, "--resume", cwd=tmp_path), 2, "holds a different study")
        assert "the program" in line and "edited since: user_plant" in line, line
        assert not chunk.exists()  # nothing was run
    (tmp_path / "user_plant.py").write_text("# a comment moves every line\n" + USER_MODULE)
    r = _jaxsmc(*cmd, "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads((tmp_path / "mc" / "summary.json").read_text()) == before
