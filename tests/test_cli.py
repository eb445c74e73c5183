"""The command line end to end: list, simulate with plot and JSON, montecarlo with a report."""

import json
import subprocess
import sys

import numpy as np
import pytest


def _cli(*args, timeout=600):
    r = subprocess.run(
        [sys.executable, "-m", "jaxsmc.cli", *args], capture_output=True, text=True, timeout=timeout
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


@pytest.mark.slow
def test_help_and_list():
    out = _cli("--help")
    for cmd in ("list", "simulate", "montecarlo", "bench"):
        assert cmd in out
    out = _cli("list")
    for name in (
        "flexarm-regulation",
        "flexarm-tracking",
        "lv-multi-fault",
        "lv-timevarying-fault",
    ):
        assert name in out
    assert "adaptive-sta" in out and "asosmc" in out
    assert "plant: reentry; controllers: tvhosm" in out
    assert _cli("--version").startswith("jaxsmc ")
    r = subprocess.run([sys.executable, "-m", "jaxsmc", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "montecarlo" in r.stdout  # python -m jaxsmc works too


@pytest.mark.slow
def test_simulate_writes_json_and_plot(tmp_path):
    j, png = tmp_path / "run.json", tmp_path / "run.png"
    out = _cli(
        "simulate",
        "flexarm-regulation",
        "--controller",
        "smc",
        "--set",
        "t_final=0.5",
        "--set",
        "gains.k1=80",
        "--json",
        str(j),
        "--plot",
        str(png),
    )
    assert "iae" in out and "  success: " in out  # the scenario's criterion, in words
    data = json.loads(j.read_text())
    assert data["controller"] == "smc" and len(data["t"]) == 51
    assert np.all(np.isfinite(data["metrics"]["iae"]))
    assert png.stat().st_size > 10_000


@pytest.mark.slow
def test_long_simulate_shows_its_steps_unless_quiet():
    args = [sys.executable, "-m", "jaxsmc.cli", "simulate", "flexarm-regulation"]
    args += ["--set", "t_final=20", "--log-every", "1000"]
    shown = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert shown.returncode == 0, shown.stderr[-3000:]
    assert "flexarm-regulation/asosmc: 100%" in shown.stderr and "20.0k/20.0k [" in shown.stderr
    quiet = subprocess.run([*args, "--quiet"], capture_output=True, text=True, timeout=600)
    assert quiet.returncode == 0 and quiet.stderr == ""
    assert quiet.stdout == shown.stdout  # the same run


@pytest.mark.slow
def test_montecarlo_report_and_resume(tmp_path):
    out = tmp_path / "mc"
    args = [
        "montecarlo",
        "flexarm-tracking",
        "--samples",
        "6",
        "--set",
        "t_final=0.3",
        "--controllers",
        "smc,asosmc",
        "--out",
        str(out),
        "--quiet",
        "--disp",
        "params.Ks1.low=0.5",
    ]
    first = _cli(*args, "--resume", "--sensitivity", "2")
    report = (out / "report.md").read_text()
    assert "## Sensitivity of" in report
    assert "Settings: `--set t_final=0.3 --disp params.Ks1.low=0.5`." in report
    readme = (out / "README.txt").read_text()  # says what each file of the folder is
    for f in out.iterdir():
        if f.name != "README.txt":
            line = next(x for x in readme.splitlines() if x.startswith(f.name + " "))
            assert len(line.split(None, 1)[1]) > 10, line
    assert "Paired comparison against asosmc" in report
    conclusion = report.split("\n")[2]  # the report opens with its conclusion
    assert conclusion.startswith("**Conclusion.** Success rate (Wilson 95 %): ")
    assert "asosmc 1.000 [" in conclusion and "; smc " in conclusion
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary) == {"smc", "asosmc"}
    assert (out / "inputs.csv").exists() or (out / "inputs.parquet").exists()
    files = ("summary.json", "samples_smc.csv", "samples_asosmc.csv", "inputs.csv")
    if not (out / "inputs.csv").exists():  # the parquet extra is installed
        files = ("summary.json",)
    before = {f: (out / f).read_bytes() for f in files}
    (out / "runs" / "smc" / "result.npz").unlink()  # as if interrupted before the merge
    (out / "runs" / "smc" / "chunks" / "chunk_000000.npz").unlink()
    assert "## Error envelopes" in report and (out / "error_envelopes.png").exists()
    # Recomputes the missing chunk: the same result files; --envelope 0 draws no envelopes.
    again = _cli(*args, "--resume", "--envelope", "0")
    assert first == again
    assert "Error envelopes" not in (out / "report.md").read_text()
    assert not (out / "error_envelopes.png").exists()  # not left over from the first report
    # the resume keeps the first report's sensitivity section (nothing computed is lost)
    assert "## Sensitivity of" in (out / "report.md").read_text()
    for f in files:
        assert (out / f).read_bytes() == before[f], f
    a = np.load(out / "runs" / "smc" / "result.npz")
    assert a["fail_step"].shape == (6,)


@pytest.mark.slow
def test_montecarlo_progress_and_envelopes_as_typed(tmp_path):
    """The bar moves within a chunk (1/3, 2/3 before 3/3: the rollout's ticks); --envelope N: the
    plan line and stderr say what the report runs again, and its bar moves too (the logged
    path's ticks). --envelope 0: test_montecarlo_report_and_resume."""
    out = str(tmp_path / "a")
    cmd = [sys.executable, "-m", "jaxsmc.cli", "montecarlo", "flexarm-regulation", "--samples", "3"]
    cmd += ["--set", "t_final=20", "--envelope", "2", "--out", out]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    study, report = r.stderr.split("report: error envelopes of asosmc: ")
    assert "then the report's envelopes run 2 samples again" in study
    assert "1/3 [" in study and "2/3 [" in study and "3/3 [" in study
    assert report.startswith("running samples 0-1 again with logging")
    assert "envelopes/asosmc:  50%" in report and "2/2 [" in report
    assert "## Error envelopes" in (tmp_path / "a" / "report.md").read_text()
    assert (tmp_path / "a" / "error_envelopes.png").exists()


@pytest.mark.slow
def test_import_makes_a_users_scenarios_visible(tmp_path):
    """`jaxsmc --import MODULE ...`: a scenario registered in the user's own module (found in the
    folder the command is typed in) runs like a built-in one; an unknown module is one line, 2."""
    (tmp_path / "my_scenarios.py").write_text(
        "import jaxsmc as js\n"
        "from jaxsmc.scenarios import register\n"
        "register('my-arm', lambda: js.scenarios.get('flexarm-regulation').replace(name='my-arm'),"
        " js.scenarios.sampler('flexarm-regulation'), 'a copy of flexarm-regulation')\n"
    )
    cmd = [sys.executable, "-m", "jaxsmc", "--import", "my_scenarios"]
    r = subprocess.run(
        [*cmd, "simulate", "my-arm", "--set", "t_final=0.2"],
        capture_output=True, text=True, cwd=tmp_path, timeout=600,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.startswith("my-arm / asosmc")
    r = subprocess.run(
        [sys.executable, "-m", "jaxsmc", "--import", "no_such_module", "list"],
        capture_output=True, text=True, cwd=tmp_path, timeout=600,
    )  # fmt: skip
    assert r.returncode == 2 and "--import no_such_module: cannot import it" in r.stderr
