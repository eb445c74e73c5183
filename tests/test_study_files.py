"""Issue 29: a study's folder, its resume, its files, its signals and its error lines.

Through the command line as a user types it: a resume after the user's code changed, a full disk,
Ctrl-C in every phase, and one line instead of a traceback for what a user's code or files get
wrong.
"""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

#: A user's module (``--import``): a toy plant whose disturbance and law gain are literals in its
#: code, as a user writes them; ``edit`` changes one of them.
USER_MODULE = """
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
"""


def _env(**extra):
    """The test's environment with this tree importable, no bytecode written (an edited module of
    the same size and second would be read from a stale .pyc) and ``extra``."""
    root = str(Path(__file__).resolve().parents[1])
    path = os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])
    return {**os.environ, "PYTHONPATH": path, "PYTHONDONTWRITEBYTECODE": "1", **extra}


def _jaxsmc(*args, cwd=None, env=None, file_size=None, **kw):
    """``jaxsmc ARGS`` as a user types it (the installed entry point's ``main``); ``file_size``:
    the child's files cannot grow past it (RLIMIT_FSIZE, set by the child itself, as a preexec_fn
    would fork this multithreaded JAX process; Python ignores SIGXFSZ, so a write past it fails
    with EFBIG, as a full disk fails one with ENOSPC)."""
    code = "import sys; from jaxsmc.cli import main; sys.exit(main())"
    if file_size is not None:
        code = f"import resource as r; r.setrlimit(r.RLIMIT_FSIZE, ({file_size},) * 2); {code}"
    return subprocess.run(
        [sys.executable, "-c", code, *args],
        capture_output=True, text=True, timeout=600, cwd=cwd, env=env or _env(), **kw,
    )  # fmt: skip


def _one_line(r, rc, match):
    lines = r.stderr.strip().splitlines()
    assert r.returncode == rc, (r.returncode, r.stderr[-3000:])
    assert lines and lines[-1].startswith("jaxsmc: error:") and match in lines[-1], r.stderr[-3000:]
    assert "Traceback" not in r.stderr, r.stderr[-3000:]
    return lines[-1]


# -- item 7: the program is fingerprinted -------------------------------------------------------
@pytest.mark.slow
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


# -- item 16: one line, naming what is wrong ---------------------------------------------------
#: A user's law whose state is built by ``init`` and changed by ``step``: (init, new state).
STATES = {
    "shape": ("jnp.zeros(2)", "jnp.concatenate([state, y[:1]])"),
    "structure": ("jnp.zeros(2)", "(state, state)"),
    "dtype": ("jnp.zeros(2, jnp.int32)", "state + y[0]"),
}


@pytest.mark.parametrize(
    "kind,command", [("shape", "simulate"), ("structure", "montecarlo"), ("dtype", "simulate")]
)
def test_a_controller_state_that_changes_is_one_line(tmp_path, kind, command):
    init, new = STATES[kind]
    law = f"""
def step2(gains, model, state, t, y, ref, dt):
    return step(gains, model, (), t, y, ref, dt)[0], {new}


LAW = Controller("smc", lambda g, m, t, y, r: {init}, step2, G, lambda task="": G())
"""
    text = USER_MODULE.replace("PLANT = Plant(", law + "PLANT = Plant(")
    (tmp_path / "user_plant.py").write_text(text)
    extra = ["--samples", "2"] if command == "montecarlo" else []
    r = _jaxsmc("--import", "user_plant", command, "my-toy", *extra, cwd=tmp_path)
    line = _one_line(r, 2, "controller 'smc': its step")
    assert {"shape": "float32[3]", "structure": "PyTreeDef((*, *))", "dtype": "int32[2]"}[
        kind
    ] in line, line


@pytest.mark.parametrize(
    "code,match",
    [
        ("x = 1\nraise RuntimeError('no licence')\n", "raised RuntimeError: no licence (at "),
        ("def f(:\n    pass\n", "a syntax error at "),
    ],
)
def test_an_import_module_that_fails_is_one_line(tmp_path, code, match):
    (tmp_path / "broken.py").write_text(code)
    line = _one_line(_jaxsmc("--import", "broken", "list", cwd=tmp_path), 2, "--import broken")
    assert match in line and "broken.py:" in line, line


def test_control_dt_not_dividing_the_horizon_says_so(tmp_path):
    r = _jaxsmc("simulate", "flexarm-regulation", "--set", "t_final=0.2", "--set",
                "control_dt=0.003", cwd=tmp_path)  # fmt: skip
    line = _one_line(r, 2, "must be a whole number of control periods control_dt=0.003")
    assert "log_every" not in line and "t_final=0.198 or 0.201" in line, line


@pytest.mark.parametrize(
    "setting,field",
    [("params.Ks1=1e39", "params.Ks1 = 1e+39"), ("x0=[0,-1e39,0,0,0,0,0,0]", "x0[1] = -1e+39")],
)
def test_a_value_past_float32_is_refused_naming_it(tmp_path, setting, field):
    r = _jaxsmc("montecarlo", "flexarm-regulation", "--samples", "2", "--set", setting,
                cwd=tmp_path)  # fmt: skip
    assert field + " overflows float32" in _one_line(r, 2, field)


def test_a_plot_format_matplotlib_cannot_write_is_refused_before_the_run(tmp_path):
    r = _jaxsmc("simulate", "flexarm-regulation", "--plot", "arm.txt", cwd=tmp_path)
    _one_line(r, 2, "--plot arm.txt: matplotlib writes no .txt figure")
    assert r.stdout == "" and not (tmp_path / "arm.txt").exists()  # nothing ran


@pytest.mark.slow
def test_a_file_that_is_not_utf8_is_named(tmp_path):
    (tmp_path / "g.json").write_bytes(b'{"format": "jaxsmc-gains/1", "controller": "caf\xe9"}')
    (tmp_path / "d.toml").write_bytes(b'[entries."params.Ks1"]\nlow = 0.7  # caf\xe9\n')
    r = _jaxsmc("simulate", "flexarm-regulation", "--gains", "g.json", cwd=tmp_path)
    _one_line(r, 2, "gains file g.json is not UTF-8 text (byte 0xe9")
    r = _jaxsmc("montecarlo", "flexarm-regulation", "--samples", "2", "--dispersion", "d.toml",
                cwd=tmp_path)  # fmt: skip
    _one_line(r, 2, "dispersion file d.toml is not UTF-8 text (byte 0xe9")


@pytest.mark.slow
def test_a_folder_missing_only_its_manifest_is_described_and_files_are_0644(tmp_path):
    """Every file of a study (atomically written ones included) gets the mode the umask gives
    (0644, 0640 under umask 027), not mkstemp's 0600; a study folder missing only its manifest
    (or its study.json) is described as such, not as a foreign folder."""
    cmd = ["montecarlo", "flexarm-regulation", "--samples", "4", "--chunk-size", "2", "--set",
           "t_final=0.1", "--envelope", "2", "--quiet", "--out", "mc"]  # fmt: skip
    for mask, mode in ((0o022, 0o644), (0o027, 0o640)):
        out = tmp_path / f"{mask:o}"
        out.mkdir()
        r = _jaxsmc(*cmd, cwd=out, umask=mask)
        assert r.returncode == 0, r.stderr[-3000:]
        r = _jaxsmc("simulate", "flexarm-regulation", "--set", "t_final=0.1", "--json", "a.json",
                    "--plot", "a.png", cwd=out, umask=mask)  # fmt: skip
        assert r.returncode == 0, r.stderr[-3000:]
        files = [p for p in out.rglob("*") if p.is_file() and p.name != ".lock"]
        assert len(files) > 10
        modes = {str(p.relative_to(out)): oct(p.stat().st_mode & 0o777) for p in files}
        assert set(modes.values()) == {oct(mode)}, modes
    mc = tmp_path / "22" / "mc"
    (mc / "runs" / "asosmc" / "manifest.json").rename(tmp_path / "manifest.json")
    line = _one_line(_jaxsmc(*cmd, "--resume", cwd=mc.parent), 2, "mc/runs/asosmc holds")
    assert "2 chunk(s), result.npz) but not its manifest.json" in line, line
    assert "not a jaxsmc results folder" not in line, line
    (tmp_path / "manifest.json").rename(mc / "runs" / "asosmc" / "manifest.json")
    (mc / "study.json").unlink()
    line = _one_line(_jaxsmc(*cmd, "--resume", cwd=mc.parent), 2, "mc holds a study's runs")
    assert "(of asosmc) but not its study.json" in line, line


# -- item 14: a full disk ---------------------------------------------------------------------
def _whole(folder: Path) -> list[str]:
    """Every file under ``folder`` read back whole (JSON parses, .npz loads, a PNG ends in its
    IEND chunk, a CSV's rows have the header's columns); no temporary left. The files' names."""
    import numpy as np

    names = []
    for p in sorted(folder.rglob("*")):
        if not p.is_file():
            continue
        names.append(str(p.relative_to(folder)))
        assert not p.name.endswith(".tmp"), p
        if p.suffix == ".json":
            json.loads(p.read_text())
        elif p.suffix == ".npz":
            with np.load(p) as z:
                [z[k] for k in z.files]
        elif p.suffix == ".png":
            assert p.read_bytes()[-8:-4] == b"IEND", p
        elif p.suffix == ".csv":
            rows = [r.split(",") for r in p.read_text().splitlines()]
            assert rows and {len(r) for r in rows} == {len(rows[0])}, p
    return names


def _plan_bytes(stderr: str) -> float:
    import re

    m = re.search(r"~([\d.]+) (B|kB|MB|GB) on disk", stderr)
    assert m, stderr
    return float(m[1]) * 1024 ** ("B", "kB", "MB", "GB").index(m[2])


@pytest.mark.slow
def test_the_disk_estimate_counts_every_file_the_study_writes(tmp_path):
    """The plan's "~X on disk" is at least what the study writes, figures and tables included
    (as the disk counts it, in whole blocks), and not wildly more."""
    cmd = ["montecarlo", "flexarm-tracking", "--samples", "64", "--chunk-size", "16", "--set",
           "t_final=0.05", "--controllers", "smc,asosmc", "--envelope", "4",
           "--out", "mc"]  # fmt: skip
    r = _jaxsmc(*cmd, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    block = os.statvfs(tmp_path).f_frsize
    files = [p for p in (tmp_path / "mc").rglob("*") if p.is_file()]
    written = sum(-(-p.stat().st_size // block) * block for p in files)
    estimate = _plan_bytes(r.stderr)
    assert written <= estimate <= 10 * written, (written, estimate)


@pytest.mark.slow
def test_a_full_disk_leaves_every_file_whole_and_names_the_file(tmp_path):
    """A study whose files cannot grow past 40 kB (its figures can't): exit 1, one line naming
    the figure that could not be written, every file left whole (no truncated summary, table or
    0-byte PNG), and the same command with --resume finishes the study once there is room.
    ``simulate --json/--plot`` the same: no truncated JSON or PNG, an older file kept whole."""
    cmd = ["montecarlo", "flexarm-regulation", "--samples", "8", "--chunk-size", "4", "--set",
           "t_final=0.1", "--envelope", "2", "--quiet", "--out", "mc"]  # fmt: skip
    r = _jaxsmc(*cmd, cwd=tmp_path, file_size=40_000)
    line = _one_line(r, 1, "cannot write mc/")
    assert line.endswith(".png: File too large"), line
    names = _whole(tmp_path / "mc")
    assert "summary.json" in names and "runs/asosmc/result.npz" in names, names
    assert line.split("cannot write mc/")[1].split(":")[0] not in names
    r = _jaxsmc(*cmd, "--resume", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "report.md" in _whole(tmp_path / "mc")

    sim = ["simulate", "flexarm-regulation", "--set", "t_final=0.5", "--log-every", "1"]
    (tmp_path / "old.json").write_text('{"old": 1}')
    for flag, path in (("--json", "old.json"), ("--plot", "a.png")):
        r = _jaxsmc(*sim, flag, path, cwd=tmp_path, file_size=20_000)
        assert _one_line(r, 1, f"cannot write {path}").endswith(": File too large")
    assert json.loads((tmp_path / "old.json").read_text()) == {"old": 1}
    assert not (tmp_path / "a.png").exists()
    assert not list(tmp_path.glob(".*.tmp"))


# -- item 15: Ctrl-C in every phase ------------------------------------------------------------
def _interrupt(args, cwd, ready, delay=0.0, timeout=300):
    """Run ``jaxsmc ARGS``, send it SIGINT (Ctrl-C) ``delay`` s after ``ready(stderr so far)``
    holds; (exit code, stderr, seconds from the signal to the exit)."""
    import signal
    import threading
    import time

    p = subprocess.Popen(
        [sys.executable, "-c", "import sys; from jaxsmc.cli import main; sys.exit(main())", *args],
        cwd=cwd, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    got = []
    reader = threading.Thread(
        target=lambda: got.extend(iter(lambda: p.stderr.read1(4096), b"")), daemon=True
    )
    reader.start()
    text = lambda: b"".join(got).decode(errors="replace")  # noqa: E731
    deadline = time.monotonic() + timeout
    try:
        while not ready(text()):
            assert p.poll() is None, f"ended (rc {p.returncode}) before the phase: {text()}"
            assert time.monotonic() < deadline, text()
            time.sleep(0.02)
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        sent = time.monotonic()
        rc = p.wait(timeout=60)
    finally:
        p.kill()
    reader.join(5)
    return rc, text(), time.monotonic() - sent


#: Users' modules that take their time to import (they read a large table, say); the stubborn
#: one swallows Ctrl-C, as a library's ``except BaseException`` or a callback on XLA's threads
#: does, so that only the command's own watcher can end it.
SLOW_MODULES = {
    "slow": "import pathlib, time\npathlib.Path('ready').touch()\ntime.sleep(60)\n",
    "stubborn": "import pathlib, time\npathlib.Path('ready').touch()\nfor _ in range(600):\n"
    "    try:\n        time.sleep(0.1)\n    except KeyboardInterrupt:\n        pass\n",
    # a garbage-collector callback that takes its time, as XLA's does: a Ctrl-C raised in it
    # is swallowed by Python, with a traceback printed
    "collecting": "import gc, pathlib, time\ngc.callbacks.append(lambda *a: time.sleep(0.05))\n"
    "pathlib.Path('ready').touch()\nfor _ in range(1200):\n    gc.collect()\n",
}

MC = ["montecarlo", "flexarm-regulation", "--set", "t_final=1", "--envelope", "4"]
PHASES = {
    # phase: (arguments, when to send Ctrl-C (stderr, cwd), delay)
    "importing": (["--import", "slow", *MC, "--samples", "8", "--out", "mc"],
                  lambda err, cwd: (cwd / "ready").exists(), 0.5),
    "importing, Ctrl-C swallowed": (["--import", "stubborn", *MC, "--samples", "8"],
                                    lambda err, cwd: (cwd / "ready").exists(), 0.5),
    "importing, Ctrl-C swallowed by a gc callback": (
        ["--import", "collecting", *MC, "--samples", "8"],
        lambda err, cwd: (cwd / "ready").exists(), 0.5),
    "compiling": ([*MC, "--samples", "16", "--chunk-size", "1", "--out", "mc"],
                  lambda err, cwd: "plan:" in err, 0.5),
    "compiling, no --out": ([*MC[:-2], "--samples", "16", "--chunk-size", "1"],
                            lambda err, cwd: "plan:" in err, 1.0),
    "comparing": ([*MC, "--controllers", "smc,asosmc", "--samples", "16", "--chunk-size", "1",
                   "--out", "mc"], lambda err, cwd: any(cwd.glob("mc/runs/*/chunks/*.npz")), 0),
    "reporting": ([*MC, "--samples", "8", "--out", "mc"],
                  lambda err, cwd: (cwd / "mc" / "summary.json").exists(), 0),
    "simulate, compiling": (["simulate", "flexarm-regulation", "--set", "t_final=300",
                             "--log-every", "1000"], lambda err, cwd: "compiling" in err, 0.3),
    "simulate, running": (["simulate", "flexarm-regulation", "--set", "t_final=300",
                           "--log-every", "1000", "--json", "a.json"],
                          lambda err, cwd: re.search(r"[1-9]\d*%\|", err), 0),
}  # fmt: skip


def _kept(cwd: Path, args) -> str:
    """The line an interrupted command must end with, from what it left on disk."""
    if args[0] == "simulate":
        return "jaxsmc: interrupted; no file is left half-written"
    if "--out" not in args:
        return (
            "jaxsmc: interrupted; nothing is kept (give --out DIR to keep the finished chunks "
            "and --resume them)"
        )
    if not (cwd / "mc" / "study.json").exists():
        return "jaxsmc: interrupted; nothing was written to mc"
    done = len(list(cwd.glob("mc/runs/*/chunks/chunk_*.npz")))
    kept = f"{done} finished chunk(s) are kept in mc" if done else "no chunk had finished"
    return f"jaxsmc: interrupted; {kept}; rerun the same command with --resume to continue"


@pytest.mark.slow
@pytest.mark.parametrize("phase", list(PHASES))
def test_ctrl_c_in_every_phase_exits_130_with_what_is_kept(tmp_path, phase):
    """Ctrl-C while a user's module imports (one that swallows it too), while the batch
    compiles (with --out and without), while a comparison runs its chunks, while the report is
    written, while a simulation compiles and while it runs: exit code 130 within seconds (no
    SIGSEGV, no traceback), a last line that says what is kept, as the folder shows it, and
    every file whole; an interrupted comparison resumes."""
    args, ready, delay = PHASES[phase]
    for name, code in SLOW_MODULES.items():
        (tmp_path / f"{name}.py").write_text(code)
    rc, err, took = _interrupt(args, tmp_path, lambda err: ready(err, tmp_path), delay)
    assert rc == 130, (rc, err[-3000:])
    assert err.rstrip().splitlines()[-1] == _kept(tmp_path, args), err[-3000:]
    assert "Traceback" not in err and took < 15, (took, err[-3000:])
    if "swallowed" in phase:  # the watcher ended it, once the main thread had its chance
        from jaxsmc.cli import GRACE_S

        assert took >= GRACE_S, took
    if (tmp_path / "mc").exists():
        _whole(tmp_path / "mc")
    assert not (tmp_path / "a.json").exists()
    if phase == "comparing":
        r = _jaxsmc(*args, "--resume", "--quiet", cwd=tmp_path)
        assert r.returncode == 0, r.stderr[-3000:]
        assert "report.md" in _whole(tmp_path / "mc")
