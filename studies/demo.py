"""`make demo`: a Monte-Carlo robustness comparison, written as a report.

    python studies/demo.py [--out DIR] [--samples N] [--smoke]

Runs every controller of the flexible-arm regulation scenario on the same dispersed samples
(common random numbers: sample i is the same plant for every controller) and writes report.md.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import parse_args  # noqa: E402

import jaxsmc as js  # noqa: E402
from jaxsmc.report import write_report  # noqa: E402

SCENARIO = "flexarm-regulation"


def main():
    args = parse_args(__doc__.splitlines()[0], "out/demo",
                      lambda p: p.add_argument("--samples", type=int, default=512))
    n = 16 if args.smoke else args.samples
    base = js.scenarios.get(SCENARIO)
    if args.smoke:
        base = base.replace(t_final=1.0)
    results = []
    for name, _ in base.controllers:
        t0 = time.perf_counter()
        mc = js.monte_carlo(base.replace(controller=name), n=n, seed=0, progress=not args.smoke)
        s = mc.summary()["success"]
        print(f"{name:8s} success {s['rate']:.3f}  ({time.perf_counter() - t0:.1f} s)")
        results.append(mc)
    report = write_report(results, args.out, metric="iae",
                          title=f"{SCENARIO}: {n} dispersed samples, all controllers")
    print(f"report: {report}")


if __name__ == "__main__":
    main()
