"""Rare-event estimators side by side with OpenTURNS on limit states of known failure probability.

    python studies/rare_events_references.py [--smoke] [--out DIR] [--repeats R] [--n N]

On the linear limit state g(u) = β − a·u/|a| (50 and 200 dimensions, P_f = 1e-4, 1e-6, 1e-8:
P_f = Φ(−β) exactly) and on the four-branch series system (k = 7, P_f = 2.2228e-3 by quadrature),
each estimator is run R times with N samples (per level for subset simulation): jaxsmc's subset
simulation and FORM + importance sampling (``jaxsmc.analysis.reliability``) and OpenTURNS's
``SubsetSampling`` and ``FORM`` (Abdo–Rackwitz, finite-difference gradients: OpenTURNS sees a
black box) + importance sampling at its one design point (``MultiFORM`` finds no design point
of the four-branch system here). Per estimator: the mean estimate and its error, the CoV of the
R estimates and the mean CoV each run reports, the limit-state calls, and the wall time of one run
(after a first, compiling run for jaxsmc). Writes DIR/results.json. Needs ``openturns`` (the dev
extra). ``references()`` is the function a study can call.
"""

from __future__ import annotations

import functools
import math
import sys
import time
from pathlib import Path
from statistics import NormalDist

sys.path.insert(0, str(Path(__file__).parent))
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import command, out_folder, parse_args, write_json  # noqa: E402

from jaxsmc.analysis.reliability import failure_probability  # noqa: E402

FOUR_BRANCH_P = 2.2227950661677376e-3  # k = 7, Gauss–Legendre (tests/test_failure_probability.py)


def linear_case(dim, p):
    beta = -NormalDist().inv_cdf(p)
    a = np.arange(1.0, dim + 1.0)
    a = a / np.linalg.norm(a)
    aj = jnp.asarray(a)
    return {
        "name": f"linear-{dim}d-{p:g}", "dim": dim, "truth": p,
        "g": lambda u: beta - aj.astype(u.dtype) @ u,
        "g_np": lambda U: beta - np.asarray(U) @ a,
    }  # fmt: skip


def _four_np(U):
    U = np.asarray(U)
    x1, x2 = U[:, 0], U[:, 1]
    s, k = math.sqrt(2.0), 7.0
    return np.min(np.stack([3 + 0.1 * (x1 - x2) ** 2 - (x1 + x2) / s,
                            3 + 0.1 * (x1 - x2) ** 2 + (x1 + x2) / s,
                            (x1 - x2) + k / s, (x2 - x1) + k / s]), axis=0)  # fmt: skip


def _four(u):
    x1, x2 = u[0], u[1]
    s, k = math.sqrt(2.0), 7.0
    return functools.reduce(jnp.minimum, [3 + 0.1 * (x1 - x2) ** 2 - (x1 + x2) / s,
                              3 + 0.1 * (x1 - x2) ** 2 + (x1 + x2) / s,
                              (x1 - x2) + k / s, (x2 - x1) + k / s])  # fmt: skip


def four_branch_case():
    return {"name": "four-branch", "dim": 2, "truth": FOUR_BRANCH_P, "g": _four, "g_np": _four_np}


def _summary(ps, covs, calls, walls, truth):
    ps = np.asarray(ps, float)
    mean = float(ps.mean())
    return {
        "mean": mean, "error": mean / truth - 1,
        "cov_of_estimates": float(ps.std(ddof=1) / mean) if len(ps) > 1 and mean > 0 else None,
        "reported_cov": float(np.mean(covs)), "calls": float(np.mean(calls)),
        "wall_s": float(np.median(walls)),
    }  # fmt: skip


def _jaxsmc(case, method, n, repeats, starts):
    kw = {"dim": case["dim"], "method": method, "n": n}
    if method == "importance":
        kw["starts"] = starts
    failure_probability(case["g"], seed=10_000, **kw)  # compile
    ps, covs, calls, walls = [], [], [], []
    for r in range(repeats):
        t0 = time.perf_counter()
        res = failure_probability(case["g"], seed=r, **kw)
        walls.append(time.perf_counter() - t0)
        ps.append(res.p), covs.append(res.cov), calls.append(res.calls)
    return _summary(ps, covs, calls, walls, case["truth"])


def _ot_model(ot, case, counter):
    def f(X):
        X = np.asarray(X)
        counter[0] += len(X)
        return case["g_np"](X).reshape(-1, 1)

    model = ot.PythonFunction(case["dim"], 1, func_sample=f)
    X = ot.RandomVector(ot.Normal(case["dim"]))
    return ot.ThresholdEvent(ot.CompositeRandomVector(model, X), ot.LessOrEqual(), 0.0)


def _ot_repeats(case, repeats, estimate):
    """``estimate(ot, event) -> (result, design points)`` over seeds 0..repeats−1, timed, its
    limit-state calls counted: the summary of the estimates."""
    import openturns as ot

    ps, covs, calls, walls = [], [], [], []
    for r in range(repeats):
        ot.RandomGenerator.SetSeed(r)
        counter = [0]
        event = _ot_model(ot, case, counter)
        t0 = time.perf_counter()
        res, points = estimate(ot, event)
        walls.append(time.perf_counter() - t0)
        ps.append(res.getProbabilityEstimate())
        covs.append(res.getCoefficientOfVariation())
        calls.append(counter[0])
    out = _summary(ps, covs, calls, walls, case["truth"])
    if points is not None:
        out["design_points"] = points
    return out


def _ot_subset(case, n, repeats):
    def estimate(ot, event):
        algo = ot.SubsetSampling(event)
        algo.setConditionalProbability(0.1)
        algo.setMaximumOuterSampling(1)
        algo.setBlockSize(n)
        algo.run()
        return algo.getResult(), None

    return _ot_repeats(case, repeats, estimate)


def _ot_importance(case, n, repeats):
    dim = case["dim"]

    def estimate(ot, event):
        solver = ot.AbdoRackwitz()
        solver.setMaximumIterationNumber(100)
        solver.setStartingPoint(ot.Point(dim, 0.1))  # the four-branch g has no gradient at 0
        # one design point: OpenTURNS's MultiFORM finds none on the four-branch system from the
        # origin (and stops on a Cholesky error from 0.1), so its importance sampling there
        # sees the nearest failure region only
        form = ot.FORM(solver, event)
        form.run()
        results = [form.getResult()]
        points = [np.asarray(fr.getStandardSpaceDesignPoint()) for fr in results]
        betas = [fr.getHasoferReliabilityIndex() for fr in results]
        comps = [ot.Normal(ot.Point(p), ot.CovarianceMatrix(dim)) for p in points]
        weights = [NormalDist().cdf(-b) for b in betas]
        instrumental = comps[0] if len(comps) == 1 else ot.Mixture(comps, weights)
        algo = ot.ProbabilitySimulationAlgorithm(
            ot.StandardEvent(event), ot.ImportanceSamplingExperiment(instrumental)
        )
        algo.setMaximumOuterSampling(1)
        algo.setBlockSize(n)
        algo.setMaximumCoefficientOfVariation(-1.0)
        algo.run()
        return algo.getResult(), len(points)

    return _ot_repeats(case, repeats, estimate)


def references(cases=None, n=1000, repeats=20, starts=16) -> dict:
    """The side-by-side table: per case, per estimator (jaxsmc and OpenTURNS, subset simulation
    and FORM + importance sampling), mean, error, CoV of the estimates, reported CoV, calls and
    the median wall time of one run (s)."""
    import openturns as ot

    if cases is None:
        cases = [linear_case(d, p) for d in (50, 200) for p in (1e-4, 1e-6, 1e-8)]
        cases.append(four_branch_case())
    rows = {}
    for case in cases:
        rows[case["name"]] = {
            "truth": case["truth"], "dim": case["dim"],
            "jaxsmc_subset": _jaxsmc(case, "subset", n, repeats, starts),
            "openturns_subset": _ot_subset(case, n, repeats),
            "jaxsmc_importance": _jaxsmc(case, "importance", n, repeats, starts),
            "openturns_importance": _ot_importance(case, n, repeats),
        }  # fmt: skip
    return {
        "n": n, "repeats": repeats, "openturns": ot.__version__, "jax": jax.__version__,
        "dtype": str(jnp.zeros(()).dtype), "cases": rows,
    }  # fmt: skip


def extra(p):
    p.add_argument("--repeats", type=int, default=20, help="runs per estimator (default 20)")
    p.add_argument("--n", type=int, default=1000, help="samples (per level), default 1000")


def main():
    args = parse_args(__doc__.splitlines()[0], "out/rare_events_references", extra,
                      smoke_sets=("repeats", "n"))  # fmt: skip
    if args.repeats < 2:
        raise ValueError(f"--repeats must be at least 2, got {args.repeats}")
    cases = None
    if args.smoke:
        args.repeats, args.n = 3, 500
        cases = [linear_case(50, 1e-4), four_branch_case()]
    out = out_folder(args.out, "out/rare_events_references", args.smoke)
    res = references(cases, n=args.n, repeats=args.repeats)
    write_json(out / "results.json", res)
    for name, row in res["cases"].items():
        for est in ("jaxsmc_subset", "openturns_subset", "jaxsmc_importance",
                    "openturns_importance"):  # fmt: skip
            r = row[est]
            print(f"{name:20s} {est:22s} mean {r['mean']:.4g} ({r['error']:+.1%}) "
                  f"CoV {r['cov_of_estimates']:.3f} (reported {r['reported_cov']:.3f}) "
                  f"calls {r['calls']:.0f} wall {r['wall_s'] * 1e3:.1f} ms")  # fmt: skip


if __name__ == "__main__":
    command(main)
