"""The ``jaxsmc`` command: list scenarios, simulate one, run a Monte-Carlo study.

Bad input (unknown scenario, controller or setting; a non-positive step; a foreign results folder)
is reported as one line on stderr with exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EPILOG = """examples:
  jaxsmc list
  jaxsmc simulate flexarm-regulation --controller asosmc --plot arm.png
  jaxsmc simulate flexarm-tracking --set t_final=5 --set gains.k11=150 --json out.json
  jaxsmc montecarlo flexarm-regulation --samples 1024 --seed 0 --out runs/arm
  jaxsmc montecarlo flexarm-regulation --samples 1024 --seed 0 --out runs/arm --resume
  jaxsmc montecarlo flexarm-tracking --samples 4096 --controllers all --out runs/cmp \
      --disp params.Ks1.low=0.7 --sensitivity 256 --worst-case 16
"""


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
        if not sep or not key:
            raise ValueError(f"--set expects key=value, got {item!r}")
        out[key.strip()] = _value(val.strip())
    return out


def _scenario(args):
    from jaxsmc import scenarios

    sc = scenarios.get(args.scenario, controller=args.controller)
    for key, value in _settings(args.set).items():
        sc = scenarios.override(sc, key, value)
    return sc.validate()


def _jsonable(tree):
    import numpy as np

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
            f"{'':24s} controllers: {ctrls} (default {sc.controller.name}); "
            f"t_final={sc.t_final:g} s, dt={sc.dt:g} s"
        )
    return 0


def cmd_simulate(args) -> int:
    import jaxsmc as js

    sc = _scenario(args)
    tr = js.simulate(sc, log_every=args.log_every)
    print(
        f"{sc.name} / {sc.controller.name}: {sc.n_steps} steps of {sc.dt:g} s"
        + (f"; DIVERGED at step {tr.fail_step}" if tr.failed else "")
    )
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
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {
                    "scenario": sc.name,
                    "controller": sc.controller.name,
                    "fail_step": tr.fail_step,
                    "metrics": _jsonable(tr.metrics),
                    "t": tr.t.tolist(),
                    "x": tr.x.tolist(),
                    "u": tr.u.tolist(),
                    "e": tr.e.tolist(),
                },
                indent=1,
            )
        )
        print(f"wrote {args.json}")
    if args.plot:
        from jaxsmc.plotting import plot_trajectory

        plot_trajectory(tr, args.plot)
        print(f"wrote {args.plot}")
    return 0


def _dispersion(args, sc):
    """The scenario's registered dispersion with --dispersion FILE and --disp overrides applied."""
    from jaxsmc import scenarios
    from jaxsmc.dispersion import apply_overrides, load_overrides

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


def cmd_montecarlo(args) -> int:
    import jaxsmc as js
    from jaxsmc.report import write_report

    sc = _scenario(args)
    sampler = _dispersion(args, sc)
    names = (
        [c for c, _ in sc.controllers]
        if args.controllers == "all"
        else [c.strip() for c in args.controllers.split(",")]
        if args.controllers
        else [sc.controller.name]
    )
    if sc.controller.name in names:  # the scenario's (the paper's) controller is the baseline
        names.remove(sc.controller.name)
        names.insert(0, sc.controller.name)
    results = []
    for name in names:
        scc = sc.replace(controller=name)
        out = None if not args.out else (Path(args.out) / "runs" / name)
        mc = js.monte_carlo(
            scc,
            n=args.samples,
            seed=args.seed,
            sampler=sampler,
            chunk_size=args.chunk_size,
            out=out,
            resume=args.resume,
            progress=not args.quiet,
        )
        results.append(mc)
        summary = mc.summary()
        s = summary["success"]
        print(
            f"{sc.name} / {name}: {mc.n} samples, seed {mc.seed}, {summary['n_failed']} diverged; "
            f"success {s['count']}/{mc.n} = {s['rate']:.4f} "
            f"(Wilson 95 % [{s['wilson95'][0]:.4f}, {s['wilson95'][1]:.4f}])"
        )
        d = summary["metrics"].get(args.metric, {})
        rows = [("", d)] if "mean" in d else list(d.items())
        for label, st in rows:
            if st.get("count", 0):
                print(
                    f"  {args.metric + ('.' + label if label else ''):18s} mean {st['mean']:.4g}  "
                    f"p50 {st['p50']:.4g}  p95 {st['p95']:.4g}  p99 {st['p99']:.4g}  "
                    f"worst {st['worst']:.4g}"
                )
    print(f"  criterion: {results[0].success_text}")
    if args.out:
        sens = worst = None
        if args.sensitivity:
            from jaxsmc.sensitivity import sensitivity

            sens = sensitivity(
                sc.replace(controller=names[0]),
                sampler,
                n=args.sensitivity,
                seed=args.seed,
                metric=args.metric,
            )
        if args.worst_case:
            from jaxsmc.worstcase import worst_case

            worst = worst_case(
                sc.replace(controller=names[0]),
                sampler,
                metric=args.metric,
                n_starts=args.worst_case,
                steps=20,
                seed=args.seed,
            )
        report = write_report(
            results,
            args.out,
            metric=args.metric,
            scenario=sc,
            sampler=sampler,
            sensitivity=sens,
            worst=worst,
        )
        print(f"report: {report}")
    return 0


def cmd_bench(args) -> int:
    from jaxsmc.bench import main as bench_main

    return bench_main(args.bench_args)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jaxsmc",
        description="Batch simulation of sliding-mode controllers for Monte-Carlo studies.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--cpu-devices",
        type=int,
        default=None,
        metavar="N",
        help="CPU host devices the batches are sharded over (default: one per core, or what "
        "JAX_NUM_CPU_DEVICES / XLA_FLAGS ask for); results do not depend on it",
    )
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sub.add_parser("list", help="list the scenarios and their controllers").set_defaults(
        fn=cmd_list
    )

    def common(sp):
        sp.add_argument("scenario", help="scenario name (see `jaxsmc list`)")
        sp.add_argument("--controller", help="controller name (default: the scenario's)")
        sp.add_argument(
            "--set",
            action="append",
            metavar="KEY=VALUE",
            help="override a setting: t_final=5, dt=1e-4, gains.k1=50, params.<name>=..., "
            "x0=[...] (repeatable; values are JSON)",
        )

    sp = sub.add_parser("simulate", help="one closed-loop run: metrics, optional plot and JSON")
    common(sp)
    sp.add_argument("--plot", metavar="PNG", help="write a figure of the run")
    sp.add_argument("--json", metavar="FILE", help="write metrics and the logged trajectory")
    sp.add_argument(
        "--log-every",
        type=int,
        default=10,
        metavar="K",
        help="log every K integration steps (default 10)",
    )
    sp.set_defaults(fn=cmd_simulate)

    sp = sub.add_parser(
        "montecarlo", help="dispersed samples of a scenario with summary statistics"
    )
    common(sp)
    sp.add_argument("--samples", type=int, required=True, metavar="N", help="number of samples")
    sp.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sp.add_argument(
        "--chunk-size",
        type=int,
        default=None,
        metavar="M",
        help="samples per chunk (default min(N, 1024)); one progress step and file per chunk",
    )
    sp.add_argument(
        "--controllers",
        metavar="A,B|all",
        help="compare several controllers on the same samples (default: the scenario's)",
    )
    sp.add_argument("--metric", default="iae", help="metric the report ranks by (default iae)")
    sp.add_argument("--dispersion", metavar="TOML", help="dispersion overrides and correlations")
    sp.add_argument(
        "--disp",
        action="append",
        metavar="PATH.FIELD=VALUE",
        help="override one dispersion entry, e.g. params.Ks1.high=1.3 (repeatable)",
    )
    sp.add_argument(
        "--sensitivity",
        type=int,
        default=0,
        metavar="N",
        help="add gradient + rank sensitivity over N samples to the report",
    )
    sp.add_argument(
        "--worst-case",
        type=int,
        default=0,
        metavar="STARTS",
        help="add a worst-case search (projected gradient ascent) to the report",
    )
    sp.add_argument(
        "--out",
        metavar="DIR",
        help="write report.md, summary.json, per-sample tables and chunk files here",
    )
    sp.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(fn=cmd_montecarlo)

    sp = sub.add_parser(
        "bench",
        add_help=False,
        help="throughput against NumPy and Numba references (--quick, --json FILE)",
    )
    sp.add_argument("bench_args", nargs=argparse.REMAINDER)
    sp.set_defaults(fn=cmd_bench)
    return p


def _use_cpu_cores(n):
    from jaxsmc.cpu import use_cpu_cores

    try:
        use_cpu_cores(n)
    except RuntimeError as err:  # called in-process after JAX started (a notebook)
        if n is not None:
            raise ValueError(str(err)) from None


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "resume", False) and not args.out:
        print("jaxsmc: error: --resume needs --out DIR", file=sys.stderr)
        return 2
    if args.cpu_devices is not None and args.cpu_devices < 1:
        print(f"jaxsmc: error: --cpu-devices must be >= 1, got {args.cpu_devices}", file=sys.stderr)
        return 2
    try:
        _use_cpu_cores(args.cpu_devices)
        return args.fn(args)
    except ValueError as err:  # bad input: one line, exit 2
        print(f"jaxsmc: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxsmc: interrupted; finished chunks are kept, rerun with --resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
