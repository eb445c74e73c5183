"""Issue 9: no silent wrong result, no lost data, one clear line for every bad input.

One test (or a few) per class of defect, through the command line as a user types it where the
defect was found there. Runs are tiny (a few samples, a fraction of a second of simulated time).
"""

import json
import re
import subprocess
import sys
import threading

import jax
import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.analysis.montecarlo import ResultsFolderError
from jaxsmc.sim.keys import seed_key
from jaxsmc.storage import folder_lock, write_atomic

ARM = "flexarm-tracking"
SHORT = ["--set", "t_final=0.2"]


def _run(*args, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "jaxsmc.cli", *args], capture_output=True, text=True, timeout=timeout
    )


def _ok(*args):
    r = _run(*args)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def _refused(*args, match):
    """Exit code 2 and one line on stderr, `jaxsmc: error: ...`, that says `match`."""
    r = _run(*args)
    assert r.returncode == 2, (r.returncode, r.stderr[-3000:])
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("jaxsmc: error:"), r.stderr[-3000:]
    assert match in lines[0], lines[0]
    return lines[0]


def _arm(**kw):
    return js.scenarios.get(ARM, t_final=0.2, **kw)


# -- 1. gain overrides reach every path --------------------------------------------------------
@pytest.mark.slow
def test_gain_override_reaches_montecarlo_compare_sensitivity_worst_case_and_envelopes():
    from jaxsmc.reporting.report import envelopes

    base = _arm()
    tuned = base.replace(gains=base.gains.replace(k11=base.gains.k11 * 3.0))
    samp = js.scenarios.sampler(ARM)
    a = js.monte_carlo(base, n=4, seed=1, progress=False)
    b = js.monte_carlo(tuned, n=4, seed=1, progress=False)
    assert not np.array_equal(a.metrics["iae"], b.metrics["iae"])
    # compare runs the scenario's own controller with the scenario's gains
    cmp = js.compare(tuned, ["asosmc", "smc"], n=4, seed=1, progress=False)
    np.testing.assert_array_equal(cmp.results["asosmc"].metrics["iae"], b.metrics["iae"])
    # naming the current controller keeps its gains; another controller gets its defaults
    assert tuned.replace(controller="asosmc").gains.k11 == tuned.gains.k11
    assert type(tuned.replace(controller="smc").gains).__name__ != type(tuned.gains).__name__
    s_a = js.sensitivity(base, samp, n=2, seed=1, chunk_size=2)
    s_b = js.sensitivity(tuned, samp, n=2, seed=1, chunk_size=2)
    assert not np.array_equal(s_a.metric, s_b.metric)
    e_a, e_b = envelopes(base, samp, 1, n_traj=2), envelopes(tuned, samp, 1, n_traj=2)
    assert not np.array_equal(e_a["p50"], e_b["p50"])


@pytest.mark.slow
def test_a_setting_the_dispersion_replaces_is_refused_not_ignored():
    """A 'set' entry (the disturbance amplitude) or the finish hook (sensor noise, the launch
    vehicle's fault schedule) replaces what the user set: refused, naming the setting."""
    samp = js.scenarios.sampler(ARM)
    for key, value, match in (
        ("params.dist_amp", [0.5, 0.5], "params.dist_amp[0] = 0.5 (nominal 0.05)"),
        ("sensor_noise", [0.01] * 8, "finish hook builds it from its entries noise.angle"),
    ):
        sc = _arm(**{key: value})
        with pytest.raises(ValueError, match=re.escape(match)):
            js.monte_carlo(sc, n=2, seed=0, progress=False)
        with pytest.raises(ValueError, match=re.escape(match)):
            js.compare(sc, ["asosmc", "smc"], n=2, seed=0, progress=False)
        with pytest.raises(ValueError, match=re.escape(match)):
            js.sensitivity(sc, samp, n=2, seed=0, chunk_size=2)
    lv = js.scenarios.get("lv-multi-fault", **{"params.faults.onset[1]": 12.0})  # refused: no run
    with pytest.raises(ValueError, match=re.escape("params.faults.onset[1] = 12 (nominal 40)")):
        js.monte_carlo(lv, n=2, seed=0, progress=False)
    # a scenario built in float32 and cast to float64 has set nothing
    from jaxsmc.analysis.montecarlo import prepare

    with jax.enable_x64(True):
        assert prepare(_arm().astype(jax.numpy.float64), samp) == []
    # a setting that reaches the samples (a scaled, an added, an undispersed one) passes
    for key, value in (("params.Ks1", 1.2), ("x0[0]", 0.01), ("gains.k11", 120.0)):
        assert prepare(_arm(**{key: value}), samp) == []
    # ... and so does the dispersed field once its entry holds the value, which the draws carry
    from jaxsmc.sim.batch import draw

    held = samp.replace_entry("params.dist_amp[0]", dist="choice", choices=(0.5,))
    sc = _arm(**{"params.dist_amp[0]": 0.5})
    assert all("constant" in w for w in prepare(sc, held))  # passes, with the law's own note
    for i in range(4):
        assert float(draw(sc, held, seed_key(0), i).params.dist_amp[0]) == np.float32(0.5)


@pytest.mark.slow
def test_compare_refuses_scenarios_that_differ_beyond_controller_and_gains():
    sc = _arm()
    smc = sc.replace(controller="smc")
    for other, match in (
        (smc.replace(t_final=0.3), r"horizon.t_final \(0.2 there, 0.3 here\)"),
        (smc.replace(params=smc.params.replace(J11=0.2)), "params"),
    ):
        with pytest.raises(ValueError, match=f"not the baseline 'asosmc'.*{match}"):
            js.compare(sc, ["asosmc", "smc"], n=2, scenarios={"smc": other}, progress=False)
    # its own gains are what scenarios= is for
    tuned = smc.replace(gains=smc.gains.replace(k1=smc.gains.k1 * 2))
    cmp = js.compare(sc, ["asosmc", "smc"], n=2, scenarios={"smc": tuned}, progress=False)
    np.testing.assert_array_equal(
        cmp.results["smc"].inputs["params.J11"], cmp.results["asosmc"].inputs["params.J11"]
    )


@pytest.mark.slow
def test_cli_setting_the_dispersion_replaces_is_one_line():
    _refused(
        "montecarlo",
        ARM,
        "--samples",
        "4",
        *SHORT,
        "--set",
        "params.dist_amp=[0.5,0.5]",
        match="no sample of flexarm-tracking's dispersion sees this setting",
    )


@pytest.mark.slow
def test_cli_gains_change_results_and_fingerprint(tmp_path):
    out = tmp_path / "mc"
    common = ["montecarlo", ARM, "--samples", "3", *SHORT, "--quiet", "--out", str(out)]
    default = _ok("montecarlo", ARM, "--samples", "3", *SHORT, "--quiet").stdout
    tuned = _ok(*common, "--set", "gains.k11=450").stdout
    assert default.splitlines()[1] != tuned.splitlines()[1]  # the metric line differs
    manifest = json.loads((out / "runs" / "asosmc" / "manifest.json").read_text())
    assert manifest["study"]["gains"]["k11"] == 450.0
    # Resuming with other gains is refused, saying which gain differs.
    line = _refused(*common, "--set", "gains.k11=451", "--resume", match="different study")
    assert "gains.k11" in line or "set" in line
    # A gain that the compared controller does not have is refused, naming the controller.
    _refused(
        "montecarlo", ARM, "--samples", "3", *SHORT, "--controllers", "asosmc,smc",
        "--set", "gains.k11=450", match="'smc'",
    )  # fmt: skip


# -- 2. seeds ------------------------------------------------------------------------------------
def test_seeds_are_one_to_one_and_compatible_below_2_32():
    for s in (0, 5, 2**32 - 1):
        np.testing.assert_array_equal(
            jax.random.key_data(seed_key(s)), jax.random.key_data(jax.random.key(s))
        )
    draws = {
        s: np.asarray(jax.random.uniform(seed_key(s), (4,)))
        for s in (0, 1, 2**32, 2**32 + 1, 2**63, 2**64 - 1)
    }
    vals = [tuple(v) for v in draws.values()]
    assert len(set(vals)) == len(vals)
    a = js.monte_carlo(_arm(), n=2, seed=0, progress=False)
    b = js.monte_carlo(_arm(), n=2, seed=2**32, progress=False)
    assert not np.array_equal(a.inputs["params.Ks1"], b.inputs["params.Ks1"])
    with pytest.raises(ValueError, match="seed"):
        js.monte_carlo(_arm(), n=2, seed=2**64, progress=False)


def test_cli_seed_out_of_range():
    _refused("montecarlo", ARM, "--samples", "2", "--seed", str(2**64), match="seed")


# -- 6. bit-identity at every chunk size --------------------------------------------------------
def test_every_sample_identical_at_every_chunk_size():
    """Samples in the last lanes of a block used to round differently when an unaligned chunk
    put them in another lane (found on samples 248-255); compare all samples, all metrics."""
    sc = js.scenarios.get("flexarm-regulation", t_final=0.3)
    ref = js.monte_carlo(sc, n=264, seed=3, progress=False)
    for chunk in (33, 100):
        got = js.monte_carlo(sc, n=264, seed=3, chunk_size=chunk, progress=False)
        for k in ref.metrics:
            np.testing.assert_array_equal(ref.metrics[k], got.metrics[k], err_msg=k)
        for k in ref.inputs:
            np.testing.assert_array_equal(ref.inputs[k], got.inputs[k], err_msg=k)
        np.testing.assert_array_equal(ref.fail_step, got.fail_step)


# -- 7. a study in which every sample diverges --------------------------------------------------
@pytest.mark.slow
def test_all_diverged_study_keeps_its_summary_and_report(tmp_path):
    out = tmp_path / "div"
    r = _ok(
        "montecarlo", ARM, "--samples", "3", *SHORT, "--set", "gains.k11=1e30", "--quiet",
        "--out", str(out),
    )  # fmt: skip
    assert "every sample diverged" in r.stdout
    summary = json.loads((out / "summary.json").read_text())["asosmc"]
    assert summary["diverged"]["all"] and summary["diverged"]["count"] == 3
    assert "every sample diverged" in (out / "report.md").read_text()


# -- 8, 9. folders: foreign, other study, one writer, unique temporary names --------------------
@pytest.mark.slow
def test_foreign_folder_and_other_controllers_refused(tmp_path):
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "report.md").write_text("my notes")
    _refused("montecarlo", ARM, "--samples", "2", *SHORT, "--out", str(foreign), match="not empty")
    assert (foreign / "report.md").read_text() == "my notes"
    out = tmp_path / "mc"
    _ok("montecarlo", ARM, "--samples", "2", *SHORT, "--quiet", "--out", str(out))
    before = (out / "summary.json").read_text()
    line = _refused(
        "montecarlo", ARM, "--samples", "2", *SHORT, "--quiet", "--out", str(out),
        "--controller", "smc", "--resume", match="different study",
    )  # fmt: skip
    assert "controllers" in line and "--resume" not in line.split("(differs")[1]
    assert (out / "summary.json").read_text() == before
    _refused("montecarlo", ARM, "--samples", "2", *SHORT, "--out", str(out), match="pass --resume")


def test_second_writer_refused_naming_the_holder(tmp_path):
    out = tmp_path / "mc"
    with folder_lock(out):
        line = _refused(
            "montecarlo", ARM, "--samples", "2", *SHORT, "--out", str(out), "--resume",
            match="being written by",
        )  # fmt: skip
        assert "jaxsmc process" in line
        with pytest.raises(ResultsFolderError, match="being written"):
            js.monte_carlo(_arm(), n=2, progress=False, out=out, resume=True)


def test_concurrent_atomic_writes_do_not_collide(tmp_path):
    target = tmp_path / "file.bin"
    errors = []

    def writer(tag):
        try:
            for _ in range(50):
                write_atomic(target, tag * 4096)
        except Exception as err:  # noqa: BLE001
            errors.append(err)

    threads = [threading.Thread(target=writer, args=(t,)) for t in (b"a", b"b", b"c")]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors
    data = target.read_bytes()
    assert len(data) == 4096 and len(set(data)) == 1
    assert [p.name for p in tmp_path.iterdir()] == ["file.bin"]  # no temporary left behind


# -- 10. corrupted chunks, output paths, log interval -------------------------------------------
@pytest.mark.slow
def test_corrupted_chunk_on_resume_names_it(tmp_path):
    out = tmp_path / "mc"
    args = ["montecarlo", ARM, "--samples", "4", "--chunk-size", "2", *SHORT, "--quiet"]
    _ok(*args, "--out", str(out))
    chunk = out / "runs" / "asosmc" / "chunks" / "chunk_000001.npz"
    chunk.write_bytes(chunk.read_bytes()[:100])  # truncated
    (out / "runs" / "asosmc" / "result.npz").unlink()
    line = _refused(*args, "--out", str(out), "--resume", match="chunk_000001.npz")
    assert "corrupted" in line and "rm " in line


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--json", "/nonexistent-dir/run.json"], "does not exist"),
        (["--plot", "/proc/jaxsmc.png"], "cannot write"),
        (["--json", "/tmp"], "is a folder"),
        (["--log-every", "0"], "positive integer"),
        (["--log-every", "7"], "nearest that fit"),
        (["--sample", "4294967296"], "--sample must be below 2146435072"),
        (["--set", "controller=smc"], "controller is not a setting"),
        (["--set", "dt=1e-9", "--set", "control_dt=1e-9"], "more than the 5e+06 a trajectory"),
        (["--set", "sensor_noise=[0.1,0.1,0.1]"], "measured output's shape (8,)"),
    ],
)
def test_simulate_bad_outputs_refused_before_running(extra, match):
    _refused("simulate", ARM, *SHORT, *extra, match=match)


@pytest.mark.slow
def test_default_log_interval_fits_any_horizon():
    r = _ok("simulate", ARM, "--set", "t_final=0.105")
    assert "105 steps" in r.stdout


# -- 11, 13. everything checked before the first rollout ----------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize(
    "extra, match",
    [
        (["--controllers", "asosmc,nope"], "nope"),
        (["--metric", "iea"], "unknown metric 'iea'"),
        (["--sensitivity", "-3"], "--sensitivity"),
        (["--worst-case", "4"], "give --out"),
        (["--envelope", "1"], "give --out"),
        (["--envelope", "-1"], "--envelope"),
        (["--chunk-size", "0"], "--chunk-size"),
        (["--out", "/proc/jaxsmc-out"], "cannot write"),
        (["--controller", "mpc", "--controllers", "smc,asmc"], "--controller mpc is not among"),
        (["--sensitivity", "1"], "at least 2 samples"),
    ],
)
def test_montecarlo_arguments_checked_before_any_rollout(tmp_path, extra, match):
    _refused("montecarlo", ARM, "--samples", "2", *SHORT, *extra, match=match)


@pytest.mark.slow
def test_envelope_over_the_study_refused_before_any_rollout(tmp_path):
    out = str(tmp_path / "x")
    _refused(
        "montecarlo", ARM, "--samples", "2", *SHORT, "--envelope", "3", "--out", out,
        match="--envelope 3 is more than the study's --samples 2",
    )  # fmt: skip
    assert not (tmp_path / "x").exists()


def test_report_envelopes_show_only_samples_of_the_study(tmp_path, monkeypatch):
    """n_envelope is clipped to the study's n (the figure said "the first 64" and ran samples
    the study never had); a negative or non-integer one is refused before anything is written."""
    import jaxsmc.reporting.report as report

    sc, samp = _arm(), js.scenarios.sampler(ARM)
    mc = js.monte_carlo(sc, n=3, seed=0, progress=False)
    asked = []

    def envelopes(sc, sampler, seed, n_traj):  # what was asked for, not a re-run
        asked.append(n_traj)
        t, band = np.linspace(0.0, 0.2, 5), np.ones((5, 2))
        return {"t": t, "p5": band, "p50": band, "p95": band, "max": band, "n": n_traj}

    monkeypatch.setattr(report, "envelopes", envelopes)
    report.write_report(mc, tmp_path / "r", scenario=sc, sampler=samp)
    assert asked == [3]
    for bad in (-1, 2.5, True):
        with pytest.raises(ValueError, match="n_envelope"):
            report.write_report(
                mc, tmp_path / f"bad{bad}", scenario=sc, sampler=samp, n_envelope=bad
            )
        assert not (tmp_path / f"bad{bad}").exists()
    devices = jax.local_devices()
    assert (
        report.envelope_lanes(1) == report.envelope_lanes(256 * len(devices)) == 256 * len(devices)
    )
    assert report.envelope_lanes(0) == 0


@pytest.mark.slow
def test_huge_runs_refused_without_force(tmp_path):
    line = _refused(
        "montecarlo", "lv-multi-fault", "--samples", str(10**9), "--out", str(tmp_path / "x"),
        match="--force",
    )  # fmt: skip
    assert "sample-steps" in line and "on disk" in line
    assert not (tmp_path / "x").exists()


def test_different_study_message_says_what_differs(tmp_path):
    sc = _arm()
    js.monte_carlo(sc, n=2, seed=0, progress=False, out=tmp_path / "a")
    with pytest.raises(ResultsFolderError) as err:
        js.monte_carlo(sc, n=3, seed=4, progress=False, out=tmp_path / "a", resume=True)
    msg = str(err.value)
    assert "n (2 there, 3 here)" in msg and "seed (0 there, 4 here)" in msg
    assert "--resume" not in msg


@pytest.mark.slow
def test_resume_with_a_sampler_of_the_same_name_that_draws_otherwise_is_refused(tmp_path):
    """Two closures of one factory share a name but not a program: the study's fingerprint
    digests the lowered block program, which holds the closure's value."""

    def spread(width):
        def sampler(key, sc):
            factor = 1.0 + width * jax.random.uniform(key, minval=-1.0, maxval=1.0)
            return sc.replace(params=sc.params.replace(Ks1=sc.params.Ks1 * factor))

        return sampler

    sc, out = _arm(), tmp_path / "mc"

    def run(width):
        return js.monte_carlo(
            sc, n=4, seed=0, sampler=spread(width), chunk_size=2, out=out, resume=True
        )

    first = js.monte_carlo(sc, n=4, seed=0, sampler=spread(0.05), chunk_size=2, out=out)
    with pytest.raises(ResultsFolderError, match="the program"):
        run(0.5)
    # the refusal lost nothing: the same sampler resumes to the same study
    np.testing.assert_array_equal(run(0.05).metrics["iae"], first.metrics["iae"])


# -- 12. every subcommand as typed ---------------------------------------------------------------
@pytest.mark.parametrize("cmd", [[], ["list"], ["simulate"], ["montecarlo"], ["bench"]])
def test_help_of_every_subcommand(cmd):
    out = _ok(*cmd, "--help").stdout
    assert "usage: jaxsmc" in out
    if cmd:
        assert "default" in out or cmd == ["list"]


def test_cpu_devices_before_bench_sets_its_plan(monkeypatch):
    """`jaxsmc [--cpu-devices N] bench ARGS` runs `python -m benchmarks [--cpu-devices N] ARGS`
    (the options as typed), whose plan takes the global count unless --devices is given."""
    import benchmarks
    from jaxsmc import cli

    class Planned(Exception):
        pass

    seen = []

    def check(a):  # what the plan would get, not a measurement
        seen.append(a.devices)
        raise Planned

    monkeypatch.setattr(benchmarks, "check", check)
    for argv, want in (
        (["--cpu-devices", "1", "bench"], 1),
        (["--cpu-devices", "1", "bench", "--devices", "2"], 2),
        (["bench"], None),
    ):
        cmd = cli.bench_command(cli.parse(argv))
        assert cmd[:3] == [sys.executable, "-m", "benchmarks"], cmd
        assert cmd[3:] == [a for a in argv if a != "bench"], cmd  # passed on exactly
        with pytest.raises(Planned):
            benchmarks.run(benchmarks.build_parser().parse_args(cmd[3:]))
        assert seen[-1] == want, argv


@pytest.mark.slow
def test_bench_bad_option_is_one_line():
    r = _run("bench", "--loops", "nope")
    assert r.returncode == 2 and "unknown loop" in r.stderr
    r = _run("bench", "--loops", "lv,lv")
    assert r.returncode == 2 and "names a loop twice" in r.stderr


def test_static_gain_settings_change_the_fingerprint(tmp_path):
    """A resume across switching kinds or discretisations must not reuse the other law's chunks."""
    sc = _arm()
    js.monte_carlo(sc, n=2, seed=0, progress=False, out=tmp_path / "a")
    for other in (
        js.scenarios.get(ARM, t_final=0.2, switching="tanh"),
        js.scenarios.get(ARM, t_final=0.2, discretization="implicit"),
    ):
        with pytest.raises(ResultsFolderError, match="gains settings"):
            js.monte_carlo(other, n=2, seed=0, progress=False, out=tmp_path / "a", resume=True)
