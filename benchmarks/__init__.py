"""Benchmarks of jaxsmc against the usual alternatives: the ``jaxsmc bench`` command and study.

They live beside the package, not in it (as diffrax and gymnax keep theirs): ``harness`` holds the
measurements, ``reference_lv``/``reference_flexarm``/``reference_hsv``/``reference_reentry`` the
NumPy and Numba versions of the four closed loops. This package imports jaxsmc, never the other
way round: ``jaxsmc bench ARGS`` runs ``python -m benchmarks ARGS`` of the source checkout it
was installed from (an installed wheel has no references and says so), and the options are this
package's (``build_parser``). Benchmarks only: the tests check that the references agree and that
``--quick`` runs, never a speed.
"""

from __future__ import annotations

import json

from benchmarks import harness
from jaxsmc import cli
from jaxsmc.storage import check_writable, write_atomic

__all__ = ["main", "run", "check", "build_parser", "DESCRIPTION"]

DESCRIPTION = (
    "Throughput of jaxsmc's batched rollout against a per-sample NumPy loop, vectorised NumPy and "
    "Numba on the launch-vehicle (heavy), flexible-arm (light), hypersonic (FANNC) and RLV "
    "reentry (guidance + TV-HOSM) closed loops (needs a source checkout: the references live in "
    "benchmarks/)."
)


def build_parser():
    """The options of ``jaxsmc bench`` (``python -m benchmarks``): a bad one is refused as one
    line, exit code 2, before any measurement."""
    p = cli._Parser(prog="jaxsmc bench", description=DESCRIPTION)
    p.add_argument(
        "--cpu-devices",
        type=cli._positive,
        default=None,
        metavar="N",
        help="CPU host devices of this process, as `jaxsmc --cpu-devices N bench` (default: one "
        "per core, or what JAX_NUM_CPU_DEVICES / XLA_FLAGS ask for)",
    )
    p.add_argument("--quick", action="store_true", help="fewer sizes and shorter runs (~2-4 min)")
    p.add_argument(
        "--json", metavar="OUT", help="write the results to this JSON file (default: none)"
    )
    p.add_argument(
        "--loops",
        default="lv,flexarm,hsv,reentry",
        help="comma-separated: lv, flexarm, hsv, reentry (default: all four)",
    )
    p.add_argument(
        "--devices",
        type=cli._positive,
        default=None,
        metavar="N",
        help="host devices of the jaxsmc runs on CPU, an integer (default: --cpu-devices if "
        "given, else one per core)",
    )
    p.add_argument(
        "--rounds",
        type=cli._positive,
        default=1,
        metavar="R",
        help="time jaxsmc at N=8192 and the references R times, alternating; the ratios are the "
        "medians of the rounds' paired ratios (default: 1)",
    )
    p.set_defaults(fn=run, command="bench", imports=None)
    return p


def check(args) -> list[str]:
    """The loops to run; ValueError for a bad option (before any measurement)."""
    loops = [s.strip() for s in args.loops.split(",") if s.strip()]
    unknown = sorted(set(loops) - set(harness.LOOPS))
    if unknown or not loops:
        raise ValueError(
            f"--loops: unknown loop {unknown[0] if unknown else args.loops!r}; "
            f"choose from {', '.join(harness.LOOPS)}"
        )
    if len(set(loops)) != len(loops):
        raise ValueError(f"--loops names a loop twice: {args.loops!r}")
    if args.devices is not None and args.devices < 1:
        raise ValueError(f"--devices must be >= 1, got {args.devices}")
    if args.json:
        check_writable(args.json, "--json", folder=False)
    return loops


def run(args) -> int:
    """Run the benchmark of parsed ``args``; exit code 0, or 1 when a reference disagrees with
    jaxsmc (it is then not timed)."""
    if args.devices is None and args.cpu_devices is not None:
        args.devices = args.cpu_devices  # `jaxsmc --cpu-devices N bench`: the plan's count too
    loops = check(args)
    p = harness.plan(quick=args.quick, devices=args.devices, rounds=args.rounds)
    results = harness.run(p, loops=loops)
    print(harness.format_table(results))
    if args.json:
        write_atomic(args.json, json.dumps(results, indent=2))
        print(f"wrote {args.json}")
    checks = [
        c
        for r in results["loops"].values()
        for c in r.get("references", {}).get("check", {}).values()
        if "ok" in c
    ]
    return 0 if all(c["ok"] for c in checks) else 1


def main(argv=None) -> int:
    """``python -m benchmarks [--quick] [--json out.json] ...``, which ``jaxsmc bench`` runs: the
    command line's handling of bad input (one line, exit 2), of Ctrl-C (exit 130) and of
    ``--cpu-devices``."""
    return cli.run_command(build_parser().parse_args(argv), command=argv is None)
