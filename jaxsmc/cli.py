"""The ``jaxsmc`` command: list scenarios, simulate one, run a Monte-Carlo study, tune gains,
benchmark.

Bad input (unknown scenario, controller, setting or metric; a non-positive count or step; an
output path that cannot be written; a foreign, locked or different results folder) is reported as
one line on stderr with exit code 2, never a traceback, and always before the first rollout.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import hashlib
import json
import math
import os
import shutil
import signal
import socket
import sys
import threading
import time
from pathlib import Path

from jaxsmc.version import __version__

EPILOG = """examples:
  jaxsmc list
  jaxsmc simulate flexarm-regulation --controller asosmc --plot arm.png
  jaxsmc simulate flexarm-tracking --set t_final=5 --set gains.k11=150 --json out.json
  jaxsmc montecarlo flexarm-regulation --samples 1024 --seed 0 --out runs/arm
  jaxsmc montecarlo flexarm-regulation --samples 1024 --seed 0 --out runs/arm --resume
  jaxsmc montecarlo flexarm-tracking --samples 4096 --controllers all --out runs/cmp \\
      --disp params.Ks1.low=0.7 --sensitivity 256 --worst-case 16
  jaxsmc tune lv-multi-fault --samples 32 --steps 20 --out runs/tune-lv
  jaxsmc montecarlo lv-multi-fault --gains runs/tune-lv/gains.json --samples 1024 --seed 7
  jaxsmc bench --quick
"""

STUDY = "study.json"
STUDY_FORMAT = "jaxsmc-study/1"
#: The most rows `jaxsmc simulate` logs (about 0.5 GB for a 12-state plant): beyond, refused.
MAX_LOG_ROWS = 5_000_000
#: The report's optional sections of a study folder's last report: a resume keeps them.
REPORT_SECTIONS = "report_sections.json"
#: Past these a run is refused unless --force (stated in --help).
LIMIT_SAMPLE_STEPS = 10**12  # ~2 days at the 5-6 M sample-steps/s measured here on 2 cores
LIMIT_DISK_BYTES = 100 * 2**30


def _value(text: str):
    """--set values: JSON (numbers, lists, true/false/null) or a bare string."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _settings(items) -> dict:
    out = {}
    for item in items or []:
        key, sep, val = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--set expects key=value, got {item!r}")
        out[key.strip()] = _value(val.strip())
    return out


def _scenario(name: str, controller: str | None, sets: dict, gains=None):
    """The registered scenario with ``controller``, the ``--gains`` file's gains (when they are
    for this controller; without ``controller`` the file's controller runs) and every ``--set``
    applied, validated.

    Gains set with ``--set gains.*`` belong to the controller they are set on: each controller of a
    comparison gets the same settings, and one that lacks a named gain is refused.
    """
    from jaxsmc import scenarios
    from jaxsmc.gains import apply_gains

    # the file's gains before the settings, which are checked against the law they make (below)
    sc = scenarios.get(name, controller=controller or (gains.controller if gains else None))
    if gains is not None:
        sc = apply_gains(sc, gains)
    for key, value in sets.items():
        try:
            sc = scenarios.override(sc, key, value)
        except ValueError as err:
            if key.startswith(("gains.", "switching", "discretization")):
                raise ValueError(
                    f"--set {key} for controller {sc.controller.name!r}: {err}"
                ) from None
            raise
    try:
        scenarios.check_read(sc, sets, gains)
    except ValueError as err:
        text = str(err)  # "setting K=V has no effect: ..." reads "--set K=V ..." here
        if text.startswith("setting "):
            text = "--set " + text[len("setting ") :]
        raise ValueError(text) from None
    return sc.validate()


def _gains_file(args):
    """The ``--gains FILE`` of ``args`` read and checked against the scenario and --controller
    (None when not given)."""
    path = getattr(args, "gains", None)
    if not path:
        if getattr(args, "gains_any_task", False):
            raise ValueError(
                "--gains-any-task allows a --gains FILE of another scenario or task: give "
                "--gains FILE too"
            )
        return None
    from jaxsmc import scenarios
    from jaxsmc.gains import apply_gains

    tuned = scenarios.load_gains(path, any_task=args.gains_any_task)
    sc = scenarios.get(args.scenario)
    if tuned.plant != sc.plant.name or (args.controller and args.controller != tuned.controller):
        apply_gains(scenarios.get(args.scenario, controller=args.controller), tuned)  # refuses
    return tuned


def _foreign_gains(tuned, sc) -> str | None:
    """The line that says a --gains file of another scenario or task runs (--gains-any-task)."""
    line = tuned.foreign(sc) if tuned is not None else None
    return None if line is None else f"{line}; run here by --gains-any-task"


def _jsonable(tree):
    import dataclasses

    import numpy as np

    if dataclasses.is_dataclass(tree):
        tree = {f.name: getattr(tree, f.name) for f in dataclasses.fields(tree)}
    if isinstance(tree, dict):
        return {k: _jsonable(v) for k, v in tree.items()}
    arr = np.asarray(tree)
    return arr.tolist() if arr.ndim else arr.item()


def cmd_list(args) -> int:
    from jaxsmc import scenarios

    for name in scenarios.names():
        sc = scenarios.get(name)
        ctrls = ", ".join(n for n, _ in sc.controllers)
        print(f"{name:24s} {scenarios.describe(name)}")
        print(
            f"{'':24s} plant: {sc.plant.name}; controllers: {ctrls} "
            f"(default {sc.controller.name}); t_final={sc.t_final:g} s, dt={sc.dt:g} s"
        )
    return 0


def _steps_bar(enabled: bool, sc, sweeps: int = 1):
    """A bar over the steps of one long simulation (``sim.progress``: runs that tick), or of
    ``sweeps`` of them one after another (a replay: the logged run, then the study's block)."""
    from jaxsmc.sim import progress

    if not enabled or sc.n_steps < progress.TICK_MIN_STEPS:
        return contextlib.nullcontext()
    name = f"{sc.name}/{sc.controller.name}"
    total = sweeps * sc.n_steps
    return progress.bar(name, total, sc.n_steps, sweeps, "step", "compiling", unit_scale=True)


def cmd_simulate(args) -> int:
    import numpy as np

    import jaxsmc as js
    from jaxsmc.sim.rollout import check_log_every, log_interval
    from jaxsmc.storage import check_writable, write_atomic

    tuned = _gains_file(args)
    sc = _scenario(args.scenario, args.controller, _settings(args.set), tuned)
    nominal = sc
    foreign = _foreign_gains(tuned, sc)
    if args.sample is None:
        for flag, given in (
            ("--seed", args.seed),
            ("--disp", args.disp),
            ("--dispersion", args.dispersion),
        ):
            if given is not None:
                raise ValueError(f"{flag} needs --sample I (which Monte-Carlo sample to replay)")
    else:
        from jaxsmc.analysis.montecarlo import MAX_SAMPLES, prepare
        from jaxsmc.sim.batch import draw
        from jaxsmc.sim.keys import check_seed, seed_key

        seed = check_seed(0 if args.seed is None else args.seed)
        if args.sample >= MAX_SAMPLES:
            raise ValueError(
                f"--sample must be below {MAX_SAMPLES} (the largest Monte-Carlo study), "
                f"got {args.sample}"
            )
        sampler = _dispersion(args, sc)
        for w in prepare(sc, sampler):
            print(f"jaxsmc: warning: {w}", file=sys.stderr)
        key = seed_key(seed)
        sc = draw(sc, sampler, key, args.sample)
    if args.log_every is None:  # the default: about every 10 steps, on an interval that fits
        log_every = log_interval(sc, 10)
    else:
        log_every = check_log_every(sc, args.log_every)
    rows = sc.n_steps // log_every + 1
    if rows > MAX_LOG_ROWS:
        raise ValueError(
            f"this run would log {rows:.3g} rows ({sc.n_steps:.3g} steps, every {log_every}), more "
            f"than the {MAX_LOG_ROWS:.0e} a trajectory holds in memory: pass a larger --log-every "
            "or a coarser --set dt"
        )
    for what, path in (("--json", args.json), ("--plot", args.plot)):
        if path:
            check_writable(path, what, folder=False)
    if args.plot:
        from jaxsmc.reporting.plotting import check_format

        check_format(args.plot, "--plot")
    for w in js.scenarios.check(sc):  # legal but probably not meant, e.g. a fault past t_final
        print(f"jaxsmc: warning: {w}", file=sys.stderr)
    if args.sample is None:
        with _steps_bar(not args.quiet, sc):
            tr = js.simulate(sc, log_every=log_every)
    else:  # the study's metrics: sample I in its lane of the study's block program
        from jaxsmc.sim.batch import replay

        with _steps_bar(not args.quiet, sc, sweeps=2):
            tr = replay(nominal, sampler, key, args.sample, log_every=log_every)
    which = "" if args.sample is None else f", Monte-Carlo sample {args.sample} of seed {seed}"
    print(
        f"{nominal.name} / {sc.controller.name}{which}: {sc.n_steps} steps of {sc.dt:g} s"
        + (f"; DIVERGED at step {tr.fail_step}" if tr.failed else "")
    )
    if foreign:
        print(f"  gains: {foreign}")
    names = list(sc.plant.error_names)
    for key in ("iae", "ise", "itae", "itse", "mse", "mae", "peak"):
        if key in tr.metrics:
            vals = [f"{v:.4g}" for v in tr.metrics[key].ravel()]
            label = (
                ", ".join(f"{n}={v}" for n, v in zip(names, vals))
                if len(names) == len(vals)
                else ", ".join(vals)
            )
            print(f"  {key:5s} {label}")
    if sc.success is not None:
        ok = (not tr.failed) and bool(all(np.ravel(sc.success(tr.metrics))))
        print(f"  success: {'yes' if ok else 'no'} ({sc.success_text})")
    if tr.log_metrics is not None:
        from jaxsmc.sim.batch import metrics_difference

        gap = metrics_difference(tr.metrics, tr.log_metrics)
        own = {-1: "did not diverge"}.get(tr.log_fail_step, f"diverged at step {tr.log_fail_step}")
        print(
            f"  metrics: the study's for sample {args.sample}, bit for bit (its lane of the "
            "study's block program); the logged trajectory ran as a program of its own, its "
            f"metrics within {gap:.1e} (relative) of these"
            + ("" if tr.log_fail_step == tr.fail_step else f", and it {own}")
        )
    if args.json:
        write_atomic(
            args.json,
            json.dumps(
                {
                    "scenario": sc.name,
                    "controller": sc.controller.name,
                    # what was run, so that the file can be traced back to its command
                    "run": {
                        "sample": args.sample,
                        "seed": None if args.sample is None else seed,
                        "set": list(args.set or []),
                        "disp": list(args.disp or []),
                        "dispersion_file": args.dispersion,
                        "gains_file": getattr(args, "gains", None),
                        "gains_foreign": foreign,
                        "t_final": sc.t_final,
                        "dt": sc.dt,
                        "versions": js.versions(),
                    },
                    "fail_step": tr.fail_step,
                    "metrics": _jsonable(tr.metrics),
                    # --sample: `metrics` are the study's; those of the logged run, its own program
                    "log_metrics": None if tr.log_metrics is None else _jsonable(tr.log_metrics),
                    "log_fail_step": tr.log_fail_step,
                    "t": tr.t.tolist(),
                    "x": _jsonable(tr.x),
                    "u": tr.u.tolist(),
                    "e": tr.e.tolist(),
                    "signals": _jsonable(tr.signals),
                },
                indent=1,
            ),
        )
        print(f"wrote {args.json}")
    if args.plot:
        from jaxsmc.reporting.plotting import plot_trajectory

        plot_trajectory(tr, args.plot)
        print(f"wrote {args.plot}")
    return 0


def _dispersion(args, sc):
    """The scenario's registered dispersion with --dispersion FILE and --disp overrides applied."""
    from jaxsmc import scenarios
    from jaxsmc.sim.dispersion import apply_overrides, load_overrides

    disp = scenarios.sampler(sc.name)
    changes, corr = {}, {}
    if args.dispersion:
        changes, corr = load_overrides(args.dispersion)
    for item in args.disp or []:
        key, sep, val = item.partition("=")
        path, dot, field = key.strip().rpartition(".")
        if not sep or not dot:
            raise ValueError(
                f"--disp expects PATH.FIELD=VALUE (e.g. params.Ks1.high=1.3), got {item!r}"
            )
        changes.setdefault(path, {})[field] = _value(val.strip())
    return apply_overrides(disp, changes, corr) if (changes or corr) else disp


def _controller_names(args, sc) -> list[str]:
    if args.controllers == "all":
        names = [c for c, _ in sc.controllers]
    elif args.controllers:
        names = [c.strip() for c in args.controllers.split(",") if c.strip()]
        if not names:
            raise ValueError(f"--controllers: no controller named in {args.controllers!r}")
        for c in names:
            sc.controller_named(c)
        if len(set(names)) != len(names):
            raise ValueError(f"--controllers names a controller twice: {args.controllers!r}")
        if getattr(args, "controller", None) and args.controller not in names:
            raise ValueError(
                f"--controller {args.controller} is not among --controllers {args.controllers}: "
                "name it there too (it is the baseline), or leave --controller out"
            )
    else:
        names = [sc.controller.name]
    if sc.controller.name in names:  # the scenario's (the paper's) controller is the baseline
        names.remove(sc.controller.name)
        names.insert(0, sc.controller.name)
    return names


def _output_shapes(sc, sampler):
    """Per-lane output shapes of a Monte-Carlo block, from its lowered program (traced, not run:
    the study's fingerprint and its first block reuse this trace)."""
    from jaxsmc.sim.batch import block_program
    from jaxsmc.sim.keys import seed_key

    return block_program(sc, sampler, seed_key(0)).out_info


#: Bytes an .npz file spends per array beyond its data (zip entries, .npy header), at most.
NPZ_ARRAY_BYTES = 512


def _estimate(runs, sampler, n: int, out, chunk_size: int, seed: int, envelope: bool) -> dict:
    """What a study costs: sample-steps, and the bytes it writes to ``out``, an estimate that errs
    high (every file rounded up to the filesystem's blocks): the chunk files and result.npz of
    each controller (binary, with the study record), their manifests, and the report (figures
    and tables, ``report.report_bytes``)."""
    import jax
    import numpy as np

    from jaxsmc.analysis.montecarlo import study
    from jaxsmc.reporting.report import report_bytes

    res, inputs = _output_shapes(runs[0], sampler)
    arrays = jax.tree_util.tree_leaves((res.metrics, res.fail_step, inputs))
    per_sample = sum(int(np.prod(a.shape[1:])) * a.dtype.itemsize for a in arrays)

    def width(tree) -> int:  # numbers per sample
        return sum(int(np.prod(a.shape[1:])) for a in jax.tree_util.tree_leaves(tree))

    steps = sum(sc.n_steps for sc in runs) * n
    files = []
    for sc in runs:
        record = len(json.dumps(study(sc, sampler, n, seed, chunk_size, None, program=False)))
        manifest = 2 * record + 4096  # indented, with the program's digests and sources
        overhead = NPZ_ARRAY_BYTES * (len(arrays) + 1)
        files += [chunk_size * per_sample + overhead] * -(-n // chunk_size)
        files += [n * per_sample + overhead + manifest, manifest]  # result.npz, manifest.json
    files += report_bytes(
        n,
        len(runs),
        len(runs[0].plant.error_names) or width(res.metrics),  # unnamed: at most the metrics'
        width(res.metrics),
        width(inputs),
        envelope,
    )
    block = os.statvfs(_existing(Path(out))).f_frsize if out else 4096
    disk = sum(-(-b // block) * block for b in files)
    free = shutil.disk_usage(_existing(Path(out))).free if out else None
    return {"sample_steps": steps, "disk": disk, "free": free, "metrics": sorted(res.metrics)}


def _existing(path: Path) -> Path:
    while not path.exists():
        path = path.parent
    return path


def _human(b: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if b < 1024 or unit == "PB":
            return f"{b:.3g} {unit}"
        b /= 1024


def _study_record(args, names) -> dict:
    disp_file = None
    if args.dispersion:
        disp_file = hashlib.sha256(Path(args.dispersion).read_bytes()).hexdigest()[:16]
    return {
        "format": STUDY_FORMAT,
        "scenario": args.scenario,
        "controllers": names,
        "samples": args.samples,
        "seed": args.seed,
        "chunk_size": args.chunk_size,
        "set": list(args.set or []),
        "disp": list(args.disp or []),
        "dispersion_file": disp_file,
        "gains_file": (
            hashlib.sha256(Path(args.gains).read_bytes()).hexdigest()[:16]
            if getattr(args, "gains", None)
            else None
        ),
    }


def _check_study_folder(out: Path, record: dict, resume: bool) -> None:
    """Refuse a foreign folder, a different study, or this study without --resume."""
    from jaxsmc.storage import LOCK, ResultsFolderError, check_writable, read_json

    check_writable(out, "--out", folder=True)
    marker = out / STUDY
    if marker.exists():
        have = read_json(marker, "study record")
        if have.get("format") != STUDY_FORMAT:
            raise ResultsFolderError(f"{out} is not a jaxsmc study folder; use another --out")
        diff = [
            f"{k} ({have.get(k)!r} there, {record[k]!r} here)"
            for k in record
            if have.get(k) != record[k]
        ]
        if diff:
            raise ResultsFolderError(
                f"{out} holds a different study (differs in: {'; '.join(diff)}); use another --out"
            )
        if not resume:
            raise ResultsFolderError(
                f"{out} already holds this study; pass --resume to continue it or choose another "
                "--out"
            )
    elif out.exists() and any(p.name != LOCK for p in out.iterdir()):
        runs = sorted(p.parent.name for p in out.glob("runs/*/manifest.json"))
        if runs:
            raise ResultsFolderError(
                f"{out} holds a study's runs (of {', '.join(runs)}) but not its {STUDY}, which "
                "records the command's settings, so they cannot be checked against this command "
                f"nor resumed; restore {out / STUDY} to resume, or use another --out (the files "
                "stay as they are)"
            )
        raise ResultsFolderError(
            f"{out} exists, is not empty and is not a jaxsmc results folder; use another --out"
        )


def cmd_montecarlo(args) -> int:
    import contextlib

    import jaxsmc as js
    from jaxsmc.analysis.montecarlo import check_run_size, prepare
    from jaxsmc.reporting.report import envelope_lanes, write_report
    from jaxsmc.sim.keys import check_seed
    from jaxsmc.storage import check_writable, folder_lock, write_atomic

    # -- every argument is checked before the first rollout ----------------------------------
    check_run_size(args.samples, args.chunk_size)
    check_seed(args.seed, "--seed")
    if args.out:
        check_writable(args.out, "--out", folder=True)
    sets = _settings(args.set)
    tuned = _gains_file(args)
    base = _scenario(args.scenario, args.controller, sets, tuned)
    names = _controller_names(args, base)
    if tuned is not None and tuned.controller not in names:
        raise ValueError(
            f"--gains {args.gains} holds gains for controller {tuned.controller!r}, which "
            f"--controllers does not run ({', '.join(names)})"
        )
    runs = [
        _scenario(args.scenario, c, sets, tuned if tuned and c == tuned.controller else None)
        for c in names
    ]
    sampler = _dispersion(args, base)
    warnings = []
    for sc in runs:
        warnings += [w for w in prepare(sc, sampler) if w not in warnings]
    n_chunk = check_run_size(args.samples, args.chunk_size)[1]
    envelope = args.envelope is None or args.envelope > 0
    est = _estimate(runs, sampler, args.samples, args.out, n_chunk, args.seed, envelope)
    if args.metric not in est["metrics"]:
        raise ValueError(
            f"--metric: unknown metric {args.metric!r}; this scenario has "
            f"{', '.join(est['metrics'])}"
        )
    if args.sensitivity == 1:
        raise ValueError(
            "--sensitivity needs at least 2 samples (a rank correlation over one sample is "
            "meaningless), got 1"
        )
    for what, v in (("--sensitivity", args.sensitivity), ("--worst-case", args.worst_case)):
        if v and not args.out:
            raise ValueError(f"{what} adds a section to the report: give --out DIR too")
    if args.envelope is not None and not args.out:
        raise ValueError("--envelope sets the report's envelope figure: give --out DIR too")
    if args.envelope is not None and args.envelope > args.samples:
        raise ValueError(
            f"--envelope {args.envelope} is more than the study's --samples {args.samples}: "
            "the envelopes show samples of the study"
        )
    n_envelope = min(64, args.samples) if args.envelope is None else args.envelope
    too_big = []
    if est["sample_steps"] > LIMIT_SAMPLE_STEPS:
        too_big.append(f"{est['sample_steps']:.3g} sample-steps (limit {LIMIT_SAMPLE_STEPS:.0e})")
    if est["disk"] > LIMIT_DISK_BYTES:
        too_big.append(f"~{_human(est['disk'])} on disk (limit {_human(LIMIT_DISK_BYTES)})")
    if est["free"] is not None and est["disk"] > est["free"]:
        too_big.append(f"~{_human(est['disk'])} on disk, {_human(est['free'])} free")
    if too_big and not args.force:
        raise ValueError(
            f"this run needs {'; '.join(too_big)}; lower --samples or pass --force to run it anyway"
        )
    out = Path(args.out) if args.out else None
    with contextlib.ExitStack() as stack:
        if out is not None:
            record = _study_record(args, names)
            _check_study_folder(out, record, args.resume)
            stack.enter_context(folder_lock(out))
            if not (out / STUDY).exists():
                write_atomic(out / STUDY, json.dumps(record, indent=2))
        if not args.quiet:
            again = ""
            if out is not None and n_envelope:
                lanes = envelope_lanes(n_envelope)
                again = (
                    f"; then the report's envelopes run {n_envelope} samples again "
                    f"({lanes} lanes × {len(runs)}, {lanes * sum(sc.n_steps for sc in runs):.3g} "
                    "sample-steps; --envelope 0 skips them)"
                )
            print(
                f"plan: {args.samples} samples × {len(runs)} controller(s), "
                f"{est['sample_steps']:.3g} sample-steps"
                + (f", ~{_human(est['disk'])} on disk" if out else "")
                + again,
                file=sys.stderr,
            )
        for w in warnings:
            print(f"jaxsmc: warning: {w}", file=sys.stderr)
        comparison = js.compare(
            runs[0],
            names,
            n=args.samples,
            seed=args.seed,
            scenarios={sc.controller.name: sc for sc in runs},
            sampler=sampler,
            chunk_size=args.chunk_size,
            out=None if out is None else out / "runs",
            resume=args.resume,
            progress=not args.quiet,
            on_result=lambda mc: _print_summary(mc, args.metric),
        )
        results = [comparison.results[c] for c in names]
        print(f"  criterion: {results[0].success_text}")
        foreign = _foreign_gains(tuned, base)
        if foreign:
            print(f"  gains: {foreign}")
        if out is not None:
            _keep_report_sections(args, out)
            sens = worst = None
            if args.sensitivity:
                from jaxsmc.analysis.sensitivity import sensitivity

                sens = sensitivity(
                    runs[0], sampler, n=args.sensitivity, seed=args.seed, metric=args.metric
                )
            if args.worst_case:
                from jaxsmc.analysis.worstcase import worst_case

                worst = worst_case(
                    runs[0],
                    sampler,
                    metric=args.metric,
                    n_starts=args.worst_case,
                    steps=20,
                    seed=args.seed,
                )
            write_atomic(
                out / REPORT_SECTIONS,
                json.dumps({"sensitivity": args.sensitivity, "worst_case": args.worst_case}),
            )
            report = write_report(
                results,
                out,
                metric=args.metric,
                scenario=runs[0],
                scenarios={sc.controller.name: sc for sc in runs},  # each with the user's --set
                sampler=sampler,
                n_envelope=n_envelope,
                sensitivity=sens,
                worst=worst,
                progress=not args.quiet,
                settings=_settings_text(args),
            )
            print(f"report: {report}")
    return 0


def _settings_text(args) -> str:
    """The run's settings as command-line flags (for the report and its replay command)."""
    import shlex

    flags = [("--set", v) for v in args.set or []] + [("--disp", v) for v in args.disp or []]
    flags += [(f, v) for f, v in (("--dispersion", args.dispersion), ("--gains", args.gains)) if v]
    text = " ".join(f"{f} {shlex.quote(str(v))}" for f, v in flags)
    return text + (" --gains-any-task" if args.gains_any_task else "")


def _keep_report_sections(args, out: Path) -> None:
    """A resumed study keeps its report's sensitivity and worst-case sections unless the command
    says otherwise (``--sensitivity 0`` drops one): a resume must not lose them."""
    from jaxsmc.storage import read_json

    path = out / REPORT_SECTIONS
    before = read_json(path, "report sections") if args.resume and path.exists() else {}
    for flag, attr in (("--sensitivity", "sensitivity"), ("--worst-case", "worst_case")):
        if getattr(args, attr) is None:
            setattr(args, attr, int(before.get(attr) or 0))
            if getattr(args, attr):
                print(
                    f"jaxsmc: note: {flag} {getattr(args, attr)}, as in this study's last report "
                    f"({flag} 0 leaves the section out)",
                    file=sys.stderr,
                )


def _print_summary(mc, metric: str) -> None:
    summary = mc.summary()
    s, d = summary["success"], summary["diverged"]
    print(
        f"{mc.scenario} / {mc.controller}: {mc.n} samples, seed {mc.seed}, {d['count']} diverged; "
        f"success {s['count']}/{mc.n} = {s['rate']:.4f} "
        f"(Wilson 95 % [{s['wilson95'][0]:.4f}, {s['wilson95'][1]:.4f}])"
    )
    if d["all"]:
        when = d.get("time_s", d["step"])
        print(
            f"  every sample diverged, first at {when['first']:.4g}, last at {when['last']:.4g}"
            + (" s" if "time_s" in d else " (step)")
        )
    m = summary["metrics"].get(metric, {})
    rows = [("", m)] if "count" in m else list(m.items())
    for label, st in rows:
        if st.get("count", 0):
            print(
                f"  {metric + ('.' + label if label else ''):18s} mean {st['mean']:.4g}  "
                f"p50 {st['p50']:.4g}  p95 {st['p95']:.4g}  p99 {st['p99']:.4g}  "
                f"worst {st['worst']:.4g}"
            )


def _pair(text: str, what: str) -> tuple[float, float]:
    parts = [p.strip() for p in str(text).split(",")]
    try:
        lo, hi = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"{what} expects two numbers LOW,HIGH, got {text!r}") from None
    return lo, hi


def cmd_tune(args) -> int:
    import jaxsmc as js
    from jaxsmc.analysis.objectives import tune_objective
    from jaxsmc.analysis.tune import TuneInterrupted
    from jaxsmc.sim.keys import check_seed

    # -- every argument is checked (by tune, before its first rollout) -------------------------
    check_seed(args.seed, "--seed")
    sc = _scenario(args.scenario, args.controller, _settings(args.set))
    eps = None
    if args.eps:
        start, end = _pair(args.eps, "--eps")
        if not (start > 0 and end > 0):
            raise ValueError(f"--eps widths must be > 0, got {args.eps!r}")
        eps = (start, end)
    bounds = {}
    for item in args.bound or []:
        name, sep, val = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--bound expects NAME=LOW,HIGH (e.g. lam=1,200), got {item!r}")
        bounds[name.strip()] = _pair(val, f"--bound {name.strip()}")
    frozen = [f.strip() for f in (args.freeze or "").split(",") if f.strip()]
    penalty = {}
    if args.failure_penalty is not None:
        if not (math.isfinite(args.failure_penalty) and args.failure_penalty > 0):
            raise ValueError(f"--failure-penalty must be a finite number > 0, got "
                             f"{args.failure_penalty!r}")  # fmt: skip
        penalty["failure"] = args.failure_penalty
    try:
        result = js.tune(
            sc,
            n_train=args.samples,
            n_val=args.val_samples,
            steps=args.steps,
            seed=args.seed,
            objective=tune_objective(args.objective, **penalty),
            learning_rate=args.lr,
            frozen=frozen,
            bounds=bounds or None,
            eps=eps,
            fresh=args.fresh,
            eval_every=args.eval_every,
            baseline=None if args.no_baseline else "cma",
            progress=not args.quiet,
            out=args.out,
            selection=args.select,
            resume=args.resume,
        )
    except TuneInterrupted as err:  # tune's own line (it keeps steps, no chunks), said by main
        args.interrupt_note = str(err)
        raise
    print(result.headline())
    if args.out:
        print(f"gains: {Path(args.out) / 'gains.json'}")
        print(f"results: {Path(args.out) / 'results.json'}")
    return 0


def _benchmarks():
    """The ``benchmarks`` package of the source checkout this jaxsmc was installed from."""
    import importlib

    root = Path(__file__).resolve().parents[1]
    if not (root / "benchmarks" / "__init__.py").exists():
        raise ValueError(
            "jaxsmc bench runs from a source checkout: its NumPy and Numba references live in "
            "benchmarks/ beside the jaxsmc package, which an installed wheel does not ship; "
            "clone the repository and `pip install -e '.[dev]'` there"
        )
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    return importlib.import_module("benchmarks")


def cmd_bench(args) -> int:
    if args.devices is None and args.cpu_devices is not None:
        args.devices = args.cpu_devices  # `jaxsmc --cpu-devices N bench`: the plan's count too
    return _benchmarks().run(args)


DISP_FIELDS = "FIELD: dist, low, high, mean, std, choices or mode"

BENCH_DESCRIPTION = (
    "Throughput of jaxsmc's batched rollout against a per-sample NumPy loop, vectorised NumPy and "
    "Numba on the launch-vehicle (heavy), flexible-arm (light), hypersonic (FANNC) and RLV "
    "reentry (guidance + TV-HOSM) closed loops (needs a source checkout: the references live in "
    "benchmarks/)."
)


def _bench_arguments(sp) -> None:
    sp.add_argument("--quick", action="store_true", help="fewer sizes and shorter runs (~2-4 min)")
    sp.add_argument(
        "--json", metavar="OUT", help="write the results to this JSON file (default: none)"
    )
    sp.add_argument(
        "--loops",
        default="lv,flexarm,hsv,reentry",
        help="comma-separated: lv, flexarm, hsv, reentry (default: all four)",
    )
    sp.add_argument(
        "--devices",
        type=_positive,
        default=None,
        metavar="N",
        help="host devices of the jaxsmc runs on CPU, an integer (default: --cpu-devices if "
        "given, else one per core)",
    )
    sp.add_argument(
        "--rounds",
        type=_positive,
        default=1,
        metavar="R",
        help="time jaxsmc at N=8192 and the references R times, alternating; the ratios are the "
        "medians of the rounds' paired ratios (default: 1)",
    )


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {v}")
    return v


def _nonnegative(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {v}")
    return v


class _Parser(argparse.ArgumentParser):
    """Usage errors as one line, like every other bad input."""

    def error(self, message):
        self.exit(2, f"jaxsmc: error: {message} (see `{self.prog} --help`)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="jaxsmc",
        description="Batch simulation of sliding-mode controllers for Monte-Carlo studies.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--cpu-devices",
        type=_positive,
        default=None,
        metavar="N",
        help="CPU host devices the batches are sharded over (default: one per core, or what "
        "JAX_NUM_CPU_DEVICES / XLA_FLAGS ask for); results do not depend on it. Give it before "
        "the command: jaxsmc --cpu-devices 1 montecarlo ...",
    )
    p.add_argument("--version", action="version", version=f"jaxsmc {__version__}")
    p.add_argument(
        "--import",
        dest="imports",
        action="append",
        metavar="MODULE",
        help="import MODULE first (repeatable), e.g. your module that registers scenarios of "
        "your own plant (docs/extending.md); default: the built-in scenarios only",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sub.add_parser(
        "list",
        help="list the scenarios and their controllers",
        description="List the scenarios: name, paper and description, plant, controllers (the "
        "default one marked), horizon t_final and integration step dt.",
    ).set_defaults(fn=cmd_list)

    def common(sp):
        sp.add_argument("scenario", help="scenario name (see `jaxsmc list`)")
        sp.add_argument("--controller", help="controller name (default: the scenario's)")
        sp.add_argument(
            "--set",
            action="append",
            metavar="KEY=VALUE",
            help="override a setting: t_final=5, dt=1e-4, gains.k11=150, params.<name>=..., "
            "x0=[...], switching=tanh (repeatable; values are JSON; default: none). An unknown "
            "key is refused with the valid ones. With --controllers every controller gets the "
            "same settings",
        )

    def gains_option(sp):
        sp.add_argument(
            "--gains",
            metavar="FILE",
            help="run with the gains of this file (e.g. DIR/gains.json of `jaxsmc tune`); it "
            "names its controller, which runs unless --controller names it too, and the scenario "
            "and task it was made on: another scenario's or task's file is refused unless "
            "--gains-any-task",
        )
        sp.add_argument(
            "--gains-any-task",
            action="store_true",
            help="run a --gains file made on another scenario or task of the same plant (the "
            "output says so; default: refused)",
        )

    sp = sub.add_parser(
        "simulate",
        help="one closed-loop run: metrics, optional plot and JSON",
        description="Simulate one closed-loop run and print its metrics.",
    )
    common(sp)
    gains_option(sp)
    sp.add_argument("--plot", metavar="PNG", help="write a figure of the run (default: none)")
    sp.add_argument(
        "--json", metavar="FILE", help="write metrics and the logged trajectory (default: none)"
    )
    sp.add_argument(
        "--log-every",
        type=_positive,
        default=None,
        metavar="K",
        help="log every K integration steps (default: about 10, adjusted to fit the run)",
    )
    sp.add_argument(
        "--sample",
        type=_nonnegative,
        default=None,
        metavar="I",
        help="replay Monte-Carlo sample I of the scenario's dispersion instead of the nominal: "
        "the same draw as sample I of `jaxsmc montecarlo` with the same --seed, its metrics the "
        "study's bit for bit (its block of the study is run: a chunk's time); the logged "
        "trajectory is a run of its own, within the printed relative difference (default: nominal)",
    )
    sp.add_argument(
        "--seed",
        type=_nonnegative,
        default=None,
        help="the Monte-Carlo seed of --sample, in [0, 2**64) (default 0)",
    )
    sp.add_argument(
        "--dispersion",
        metavar="TOML",
        help="dispersion overrides for --sample, the file format of docs/robustness.md "
        "(default none)",
    )
    sp.add_argument(
        "--disp",
        action="append",
        metavar="PATH.FIELD=VALUE",
        help="override one dispersion entry for --sample, e.g. params.Ks1.high=1.3 (repeatable; "
        f"{DISP_FIELDS}; default none)",
    )
    sp.add_argument(
        "--quiet",
        action="store_true",
        help="no progress bar (shown on stderr for runs of 20 000 steps or more)",
    )
    sp.set_defaults(fn=cmd_simulate)

    sp = sub.add_parser(
        "montecarlo",
        help="dispersed samples of a scenario with summary statistics",
        description="Run a Monte-Carlo study: dispersed samples, statistics, optional report. "
        f"Runs past {LIMIT_SAMPLE_STEPS:.0e} sample-steps or {_human(LIMIT_DISK_BYTES)} on disk "
        "(or more than the free space) are refused unless --force.",
    )
    common(sp)
    gains_option(sp)
    sp.add_argument(
        "--samples", type=_positive, required=True, metavar="N", help="number of samples (required)"
    )
    sp.add_argument(
        "--seed", type=_nonnegative, default=0, help="random seed in [0, 2**64) (default 0)"
    )
    sp.add_argument(
        "--chunk-size",
        type=_positive,
        default=None,
        metavar="M",
        help="samples per chunk (default min(N, 1024)); one progress step and file per chunk",
    )
    sp.add_argument(
        "--controllers",
        metavar="A,B|all",
        help="compare several controllers on the same samples (default: --controller, else the "
        "scenario's); the baseline of the paired comparison is the scenario's own controller "
        "(--controller's) when it is among them, else the first",
    )
    sp.add_argument(
        "--metric",
        default="iae",
        help="metric the report ranks by: iae, ise, itae, itse, mse, mae, peak, ... (the "
        "scenario's metric keys; an unknown one is refused with the list; default iae)",
    )
    sp.add_argument(
        "--dispersion",
        metavar="TOML",
        help="dispersion overrides and correlations, the file format of docs/robustness.md "
        "(default none)",
    )
    sp.add_argument(
        "--disp",
        action="append",
        metavar="PATH.FIELD=VALUE",
        help=f"override one dispersion entry, e.g. params.Ks1.high=1.3 (repeatable; {DISP_FIELDS}; "
        "default none)",
    )
    sp.add_argument(
        "--sensitivity",
        type=_nonnegative,
        default=None,
        metavar="N",
        help="add gradient + rank sensitivity over N >= 2 samples to the report (default: none, "
        "or with --resume the study's last report's N; 0: none)",
    )
    sp.add_argument(
        "--worst-case",
        type=_nonnegative,
        default=None,
        metavar="STARTS",
        help="add a worst-case search to the report: projected gradient ascent from STARTS "
        "Monte-Carlo samples against a random search of the same cost (default: none, or with "
        "--resume the study's last report's STARTS; 0: none)",
    )
    sp.add_argument(
        "--envelope",
        type=_nonnegative,
        metavar="N",
        help="the report's error-envelope figure runs the first N samples again with logging, "
        "in whole blocks: 64 samples cost as long as 256 per device (default min(64, --samples); "
        "0: no envelope figure, no re-run)",
    )
    sp.add_argument(
        "--out",
        metavar="DIR",
        help="write report.md, summary.json, per-sample tables and chunk files here "
        "(default: print only)",
    )
    sp.add_argument(
        "--resume", action="store_true", help="continue an interrupted run in --out (needs --out)"
    )
    sp.add_argument("--force", action="store_true", help="run past the size limits above")
    sp.add_argument("--quiet", action="store_true", help="no plan line and no progress bar")
    sp.set_defaults(fn=cmd_montecarlo)

    sp = sub.add_parser(
        "tune",
        help="tune a controller's gains by gradient over dispersed samples; held-out check",
        description="Tune the controller's gains with optax through the closed loop (a sign "
        "law on an annealed smooth surrogate, a tanh or sat law as deployed) on training samples "
        "of the scenario's dispersion, then compare the paper's, the tuned and a CMA-ES "
        "baseline's gains on validation samples the tuner never saw (true controller). Every "
        "diverged sample costs one fixed penalty; the summary gives each gain set's divergence "
        "and success rate with its interval, and tuned gains that diverge more often than the "
        "paper's are reported as a regression. Writes DIR/results.json and DIR/gains.json (read "
        "by `simulate`/`montecarlo --gains`); with --out, Ctrl-C keeps the finished steps for "
        "--resume. See docs/tuning.md.",
    )
    common(sp)
    sp.add_argument(
        "--samples", type=_positive, default=64, metavar="N", help="training samples (default 64)"
    )
    sp.add_argument(
        "--val-samples",
        type=_positive,
        default=256,
        metavar="M",
        help="validation samples: Monte-Carlo samples 0..M-1 of --seed (default 256)",
    )
    sp.add_argument(
        "--steps", type=_positive, default=30, metavar="K", help="gradient steps (default 30)"
    )
    sp.add_argument(
        "--seed", type=_nonnegative, default=0, help="random seed in [0, 2**64) (default 0)"
    )
    sp.add_argument(
        "--objective",
        default="cvar95:iae",
        metavar="SPEC",
        help="RISK:TERMS, RISK mean or cvarNN, TERMS metrics with weights, e.g. "
        "cvar95:iae+0.1*tv_rate (default cvar95:iae)",
    )
    sp.add_argument(
        "--lr",
        type=float,
        default=0.1,
        help="Adam learning rate on θ: each gain's log-magnitude, a bounded one's sigmoid argument "
        "(default 0.1)",
    )
    sp.add_argument(
        "--eps",
        metavar="START,END",
        help="surrogate width annealed from START to END (default: for a sign law the "
        "controller's own width down to 1/100 of it; a sat or tanh law trains as deployed)",
    )
    sp.add_argument(
        "--freeze",
        metavar="NAMES",
        help="gains held at their value, e.g. c,lam[2] (the structure a gains class declares, "
        "such as an approximator's rules, is always held; the summary names every held field)",
    )
    sp.add_argument(
        "--bound",
        action="append",
        metavar="NAME=LOW,HIGH",
        help="keep a gain inside (LOW, HIGH) by a sigmoid (repeatable; LOW <= 0: linearly, the way "
        "to tune a 0 entry or let a gain change sign); others keep their sign, tuned in log "
        "magnitude",
    )
    sp.add_argument(
        "--fresh", action="store_true", help="a fresh training batch each step (default: fixed)"
    )
    sp.add_argument(
        "--eval-every",
        type=_positive,
        default=None,
        metavar="E",
        help="score the true controller every E steps (default: steps/10)",
    )
    sp.add_argument(
        "--no-baseline", action="store_true", help="skip the CMA-ES baseline at equal rollouts"
    )
    sp.add_argument(
        "--failure-penalty",
        type=float,
        metavar="V",
        help="what a diverged sample counts as, in objective units (each term over its mean "
        "under the starting gains; default: 10 × the worst healthy value of the starting gains' "
        "training batch, fixed for the whole tuning)",
    )
    sp.add_argument(
        "--select",
        choices=("fewest-failures", "objective"),
        default="fewest-failures",
        help="the best iterate, and the baseline's pick: fewest diverged training samples "
        "first, then the objective (default), or the objective alone (may trade healthy samples "
        "for failures)",
    )
    sp.add_argument(
        "--out",
        metavar="DIR",
        help="write results.json and gains.json here, and keep the finished steps in "
        "DIR/tune_state.json while tuning (default: print only)",
    )
    sp.add_argument(
        "--resume",
        action="store_true",
        help="continue the interrupted tuning kept in --out (the same arguments; another "
        "tuning is refused, naming what differs)",
    )
    sp.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    sp.set_defaults(fn=cmd_tune)

    sp = sub.add_parser(
        "bench",
        help="throughput against NumPy and Numba references (--quick, --json FILE)",
        description=BENCH_DESCRIPTION,
    )
    _bench_arguments(sp)
    sp.set_defaults(fn=cmd_bench)
    return p


def _use_cpu_cores(n):
    from jaxsmc.cpu import use_cpu_cores

    try:
        use_cpu_cores(n)
    except RuntimeError as err:  # called in-process after JAX started (a notebook)
        if n is not None:
            raise ValueError(str(err)) from None


def _import_modules(names) -> None:
    import importlib

    sys.path.insert(0, str(Path.cwd()))  # a module next to where the user types the command
    for name in names:
        try:
            importlib.import_module(name)
        except ImportError as err:
            raise ValueError(f"--import {name}: cannot import it ({err})") from err
        except SyntaxError as err:
            raise ValueError(
                f"--import {name}: a syntax error at {err.filename}:{err.lineno}: {err.msg}"
            ) from err
        except Exception as err:  # noqa: BLE001 - whatever the user's module raises
            raise ValueError(
                f"--import {name}: importing it raised {type(err).__name__}: {err} "
                f"(at {_user_line(err)})"
            ) from err


def _user_line(err: BaseException) -> str:
    """FILE:LINE of the deepest frame of an exception in the user's code (not Python's import
    machinery, nor jaxsmc or a library it calls)."""
    import traceback

    frames = traceback.extract_tb(err.__traceback__)
    own = [
        f
        for f in frames
        if not f.filename.startswith("<") and "site-packages" not in f.filename
        and not f.filename.startswith(str(Path(__file__).parent))
    ]  # fmt: skip
    f = (own or frames)[-1]
    return f"{f.filename}:{f.lineno}"


@contextlib.contextmanager
def _one_line_warnings():
    """An ``InputWarning`` (legal but noteworthy input) as one ``jaxsmc: warning:`` line, once
    (each path that validates the scenario raises it again)."""
    import warnings

    from jaxsmc.pytree import InputWarning

    shown, seen = warnings.showwarning, set()

    def show(message, category, *args, **kwargs):
        if issubclass(category, InputWarning):
            if str(message) not in seen:
                seen.add(str(message))
                print(f"jaxsmc: warning: {message}", file=sys.stderr)
        else:
            shown(message, category, *args, **kwargs)

    warnings.showwarning = show
    try:
        yield
    finally:
        warnings.showwarning = shown


def main(argv=None) -> int:
    command = argv is None  # the `jaxsmc` process itself, not a call from Python (a notebook)
    args = build_parser().parse_args(argv)
    if getattr(args, "resume", False) and not args.out:
        print("jaxsmc: error: --resume needs --out DIR", file=sys.stderr)
        return 2
    if command:
        _watch_interrupts(args)
    try:
        _use_cpu_cores(args.cpu_devices)
        _import_modules(args.imports or [])
        with _one_line_warnings():
            return args.fn(args)
    except ValueError as err:  # bad input: one line, exit 2
        print(f"jaxsmc: error: {err}", file=sys.stderr)
        return 2
    except OSError as err:  # a full disk or a vanished folder mid-run: one line, exit 1
        where = f"{err.filename}: " if err.filename else ""
        print(f"jaxsmc: error: {where}{err.strerror or err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        if command:
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # a second Ctrl-C changes nothing
            _exit(130, args)
        print(f"jaxsmc: interrupted; {_interrupt_note(args)}", file=sys.stderr)
        return 130


#: After Ctrl-C, how long the main thread has to stop by itself before the command is ended.
GRACE_S = 1.0
_EXITING = threading.Lock()


def _watch_interrupts(args) -> None:
    """End the command within ``GRACE_S`` of a Ctrl-C, in every phase, with exit code 130.

    Python raises KeyboardInterrupt in the main thread only between bytecodes, so not while XLA
    compiles or runs a chunk (minutes for a long reentry); a thread woken by the signal itself
    (``signal.set_wakeup_fd``) gives the main thread ``GRACE_S`` to stop by itself, then ends the
    process: between two file writes (every file is written atomically under
    ``storage.WRITING``), so each is whole, and with ``os._exit``, as the main thread does too,
    because the interpreter's teardown while XLA's threads still run crashed (SIGSEGV)."""
    r, w = socket.socketpair()
    w.setblocking(False)
    signal.set_wakeup_fd(w.fileno(), warn_on_full_buffer=False)

    def watch(r, w):  # holds w too: the wakeup socket lives as long as the process
        while signal.SIGINT not in r.recv(64):
            pass
        time.sleep(GRACE_S)
        _exit(130, args)

    threading.Thread(target=watch, args=(r, w), name="jaxsmc-interrupt", daemon=True).start()
    sys.unraisablehook = functools.partial(_unraisable, sys.unraisablehook)


def _unraisable(shown, unraisable) -> None:
    """A Ctrl-C that lands in a finalizer or a garbage-collector callback (XLA has one) cannot
    be raised there: Python would print its traceback and carry on; the watcher ends the command
    instead, so it is not printed."""
    if not isinstance(unraisable.exc_value, KeyboardInterrupt):
        shown(unraisable)


def _exit(rc: int, args) -> None:
    """Say what the interrupted command keeps and end the process now: once (the main thread
    and the watcher may both get here), on a line of its own (a progress bar may be open),
    output flushed, never in the middle of writing a file."""
    from jaxsmc.storage import WRITING

    with _EXITING, WRITING:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
            bars = getattr(sys.modules.get("tqdm.std"), "tqdm", None)
            before = "\n" if bars is not None and len(getattr(bars, "_instances", ())) else ""
            print(f"{before}jaxsmc: interrupted; {_interrupt_note(args)}", file=sys.stderr)
            sys.stderr.flush()
        os._exit(rc)


def _interrupt_note(args) -> str:
    """What an interrupted command keeps, in words."""
    if getattr(args, "interrupt_note", None):  # the command said it itself
        return args.interrupt_note
    out = getattr(args, "out", None)
    if args.command == "tune":  # the watcher ended it before tune could say
        from jaxsmc.analysis.tune import _interrupted

        return _interrupted(out, args.steps)
    if args.command != "montecarlo":
        return "no file is left half-written"
    if not out:
        return "nothing is kept (give --out DIR to keep the finished chunks and --resume them)"
    if not (Path(out) / STUDY).exists():
        return f"nothing was written to {out}"
    done = len(list(Path(out).glob("runs/*/chunks/chunk_*.npz")))
    kept = f"{done} finished chunk(s) are kept in {out}" if done else "no chunk had finished"
    return f"{kept}; rerun the same command with --resume to continue"


if __name__ == "__main__":
    sys.exit(main())
