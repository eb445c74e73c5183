"""The wheel as a user installs it: built from the tracked sources, installed into a fresh venv from
the core lock, and run outside the checkout (its package data, one scenario per system, a small
Monte Carlo whose manifest records the locked versions; bench says it needs a checkout)."""

import json
import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# one worker builds the wheel and its venv once (loadgroup), not one per worker
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("wheel")]


def _locked(name: str) -> str:
    """The version requirements/core.txt pins for ``name``."""
    m = re.search(rf"^{name}==([^\s;]+)", (ROOT / "requirements" / "core.txt").read_text(), re.M)
    assert m, f"{name} is not in requirements/core.txt"
    return m.group(1)


def _run(cmd, cwd, env, timeout=900):
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    return r


@pytest.fixture(scope="module")
def wheel_venv(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    tracked = subprocess.run(
        ["git", "ls-files", "pyproject.toml", "README.md", "jaxsmc"],
        cwd=ROOT, capture_output=True, text=True, check=True,
    ).stdout.split()  # fmt: skip
    for f in tracked:  # only what is committed: a stray local file cannot make the wheel work
        (src / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / f, src / f)
    dist = tmp / "dist"
    build = [sys.executable, "-m", "build", "--wheel", "--no-isolation", "--outdir", str(dist)]
    r = _run([*build, str(src)], cwd=tmp, env=os.environ.copy())
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    (wheel,) = dist.glob("jaxsmc-*.whl")
    venv = tmp / "venv"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    py = venv / "bin" / "python"
    for cmd in (
        [sys.executable, "-m", "venv", str(venv)],
        [str(py), "-m", "pip", "install", "-q", "--require-hashes", "-r",
         str(ROOT / "requirements" / "core.txt")],
        [str(py), "-m", "pip", "install", "-q", "--no-deps", str(wheel)],
    ):  # fmt: skip
        r = _run(cmd, cwd=tmp, env=env)
        assert r.returncode == 0, r.stderr[-3000:]
    work = tmp / "work"  # outside the checkout: nothing of it on the path
    work.mkdir()
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{env['PATH']}"
    return wheel, venv, work, env


def test_wheel_contents_and_version(wheel_venv):
    wheel, venv, work, env = wheel_venv
    names = zipfile.ZipFile(wheel).namelist()
    assert "jaxsmc/systems/reentry/data/rlv_nominal.json" in names  # the nominal trajectory
    assert not any(n.startswith(("tests/", "benchmarks/", "studies/")) for n in names)
    from jaxsmc import __version__

    assert wheel.name.startswith(f"jaxsmc-{__version__}-")  # one version: the wheel's is the code's
    r = _run(["jaxsmc", "--version"], work, env)
    assert r.returncode == 0 and r.stdout.strip() == f"jaxsmc {__version__}"
    code = "import jaxsmc, sys; print(jaxsmc.__file__); print(jaxsmc.versions()['jax'])"
    r = _run([str(venv / "bin" / "python"), "-c", code], work, env)
    assert r.returncode == 0, r.stderr
    where, jax_version = r.stdout.split()
    assert Path(where).is_relative_to(venv) and jax_version == _locked("jax")
    r = _run(["jaxsmc", "list"], work, env)
    assert r.returncode == 0, r.stderr
    for name in ("lv-multi-fault", "hsv-case1", "rlv-case1", "flexarm-regulation"):
        assert name in r.stdout


@pytest.mark.parametrize(
    "scenario, t_final",
    [("flexarm-regulation", 0.2), ("lv-multi-fault", 0.2), ("hsv-case1", 0.2), ("rlv-case1", 0.5)],
)
def test_wheel_simulates_each_system(wheel_venv, scenario, t_final):
    _, _, work, env = wheel_venv
    out = work / f"{scenario}.json"
    r = _run(
        ["jaxsmc", "simulate", scenario, "--set", f"t_final={t_final}", "--json", str(out)],
        work, env,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    data = json.loads(out.read_text())
    assert data["scenario"] == scenario and data["fail_step"] == -1  # -1: never failed
    assert abs(data["t"][-1] - t_final) <= 1e-6 * t_final  # the whole horizon (float32 time)


def test_wheel_montecarlo_records_locked_versions(wheel_venv):
    _, _, work, env = wheel_venv
    out = work / "mc"
    r = _run(
        ["jaxsmc", "montecarlo", "flexarm-regulation", "--samples", "8", "--set", "t_final=0.2",
         "--out", str(out)],
        work, env,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-3000:]
    (manifest,) = out.rglob("manifest.json")
    recorded = json.loads(manifest.read_text())["study"]["versions"]
    for name in ("jax", "jaxlib", "numpy", "optax"):
        assert recorded[name] == _locked(name), name


def test_wheel_bench_says_it_needs_a_checkout(wheel_venv):
    _, _, work, env = wheel_venv
    r = _run(["jaxsmc", "bench", "--quick"], work, env)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and "source checkout" in r.stderr
