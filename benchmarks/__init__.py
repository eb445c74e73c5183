"""Benchmarks of jaxsmc against the usual alternatives: the ``jaxsmc bench`` command and study.

They live beside the package, not in it (as diffrax and gymnax keep theirs): ``harness`` holds the
measurements, ``reference_lv``/``reference_flexarm``/``reference_hsv``/``reference_reentry`` the
NumPy and Numba versions of the four closed loops. ``jaxsmc bench`` runs them from a source
checkout; an installed wheel has no references and says so. Benchmarks only: the tests check that
the references agree and that ``--quick`` runs, never a speed.
"""

from __future__ import annotations

import json
import sys

__all__ = ["main", "run", "check"]


def check(args) -> list[str]:
    """The loops to run; ValueError for a bad option (before any measurement)."""
    from benchmarks import harness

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
        from jaxsmc.storage import check_writable

        check_writable(args.json, "--json", folder=False)
    return loops


def run(args) -> int:
    """Run the benchmark of parsed ``args``; exit code 0, or 1 when a reference disagrees with
    jaxsmc (it is then not timed)."""
    from benchmarks import harness

    loops = check(args)
    p = harness.plan(quick=args.quick, devices=args.devices, rounds=args.rounds)
    results = harness.run(p, loops=loops)
    print(harness.format_table(results))
    if args.json:
        from jaxsmc.storage import write_atomic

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
    """``python -m benchmarks [--quick] [--json out.json]``: the same as ``jaxsmc bench``."""
    from jaxsmc import cli

    return cli.main(["bench", *(sys.argv[1:] if argv is None else argv)])
