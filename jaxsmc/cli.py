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
        print(f"{'':24s} controllers: {ctrls} (default {sc.controller.name}); "
              f"t_final={sc.t_final:g} s, dt={sc.dt:g} s")
    return 0


def cmd_simulate(args) -> int:
    import jaxsmc as js

    sc = _scenario(args)
    tr = js.simulate(sc, log_every=args.log_every)
    print(f"{sc.name} / {sc.controller.name}: {sc.n_steps} steps of {sc.dt:g} s"
          + (f"; DIVERGED at step {tr.fail_step}" if tr.failed else ""))
    names = list(sc.plant.error_names)
    for key in ("iae", "ise", "itae", "itse", "mse", "mae", "peak"):
        if key in tr.metrics:
            vals = [f"{v:.4g}" for v in tr.metrics[key].ravel()]
            label = ", ".join(f"{n}={v}" for n, v in zip(names, vals)) if len(names) == len(vals) else ", ".join(vals)
            print(f"  {key:5s} {label}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "scenario": sc.name, "controller": sc.controller.name, "fail_step": tr.fail_step,
            "metrics": _jsonable(tr.metrics), "t": tr.t.tolist(), "x": tr.x.tolist(),
            "u": tr.u.tolist(), "e": tr.e.tolist()}, indent=1))
        print(f"wrote {args.json}")
    if args.plot:
        from jaxsmc.plotting import plot_trajectory

        plot_trajectory(tr, args.plot)
        print(f"wrote {args.plot}")
    return 0


def cmd_montecarlo(args) -> int:
    import jaxsmc as js

    sc = _scenario(args)
    mc = js.monte_carlo(sc, n=args.samples, seed=args.seed, chunk_size=args.chunk_size,
                        out=args.out, resume=args.resume, progress=not args.quiet)
    summary = mc.summary()
    s = summary["success"]
    print(f"{sc.name} / {sc.controller.name}: {mc.n} samples, seed {mc.seed}, "
          f"{summary['n_failed']} diverged")
    print(f"  success {s['count']}/{mc.n} = {s['rate']:.3f} "
          f"(Wilson 95 % [{s['wilson95'][0]:.3f}, {s['wilson95'][1]:.3f}]); {s['criterion']}")
    for name, st in summary["metrics"].items():
        rows = st.items() if "mean" not in st else [("", st)]
        for label, d in rows:
            if d.get("count", 0):
                print(f"  {name + ('.' + label if label else ''):16s} mean {d['mean']:.4g}  "
                      f"p50 {d['p50']:.4g}  p95 {d['p95']:.4g}  p99 {d['p99']:.4g}  worst {d['worst']:.4g}")
    if args.out:
        out = Path(args.out)
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
        print(f"wrote {out / 'summary.json'} and {out / 'result.npz'}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="jaxsmc",
        description="Batch simulation of sliding-mode controllers for Monte-Carlo robustness studies.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    sub.add_parser("list", help="list the scenarios and their controllers").set_defaults(fn=cmd_list)

    def common(sp):
        sp.add_argument("scenario", help="scenario name (see `jaxsmc list`)")
        sp.add_argument("--controller", help="controller name (default: the scenario's)")
        sp.add_argument("--set", action="append", metavar="KEY=VALUE",
                        help="override a setting: t_final=5, dt=1e-4, gains.k1=50, params.<name>=..., "
                             "x0=[...] (repeatable; values are JSON)")

    sp = sub.add_parser("simulate", help="one closed-loop run: metrics, optional plot and JSON")
    common(sp)
    sp.add_argument("--plot", metavar="PNG", help="write a figure of the run")
    sp.add_argument("--json", metavar="FILE", help="write metrics and the logged trajectory")
    sp.add_argument("--log-every", type=int, default=10, metavar="K",
                    help="log every K integration steps (default 10)")
    sp.set_defaults(fn=cmd_simulate)

    sp = sub.add_parser("montecarlo", help="dispersed samples of a scenario with summary statistics")
    common(sp)
    sp.add_argument("--samples", type=int, required=True, metavar="N", help="number of samples")
    sp.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sp.add_argument("--chunk-size", type=int, default=None, metavar="M",
                    help="samples per chunk (default min(N, 1024)); one progress step and file per chunk")
    sp.add_argument("--out", metavar="DIR", help="write chunks, result.npz and summary.json here")
    sp.add_argument("--resume", action="store_true", help="continue an interrupted run in --out")
    sp.add_argument("--quiet", action="store_true", help="no progress bar")
    sp.set_defaults(fn=cmd_montecarlo)
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    if getattr(args, "resume", False) and not args.out:
        print("jaxsmc: error: --resume needs --out DIR", file=sys.stderr)
        return 2
    try:
        return args.fn(args)
    except ValueError as err:  # bad input: one line, exit 2
        print(f"jaxsmc: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jaxsmc: interrupted; finished chunks are kept, rerun with --resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
