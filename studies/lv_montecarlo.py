"""Monte-Carlo robustness of the launch vehicle's fault-tolerant control (paper A's plant).

    python studies/lv_montecarlo.py [--smoke] [--samples N] [--scenario NAME] [--out DIR]

By default 4 096 samples over fault kind, engine(s), onset and size, inertia (±10 % and fuel-use
rate), sloshing and aerodynamic disturbance (the scenario's registered dispersion), the same samples
for every controller (common random numbers), each controller in both discretisations of its
switching: explicit (the paper's sample and hold) and implicit (backward Euler; results labelled
``<controller>-implicit``). Writes DIR/report.md with success rates and their intervals, paired
differences, explicit vs implicit per controller (success, IAE, peak error, stuck-engine failures),
distributions of peak error and IAE, error envelopes explicit vs implicit (not in a smoke run),
the inputs that drive failures, and DIR/results.json (``summary``: the explicit laws, as before;
``implicit``: the same for the implicit laws; ``explicit_vs_implicit``: the paired differences).
"""

from __future__ import annotations

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import command, md_table, parse_args, write_json  # noqa: E402

import jaxsmc as js  # noqa: E402
from jaxsmc.reporting.report import envelopes, input_table, write_report  # noqa: E402
from jaxsmc.stats import (  # noqa: E402
    clopper_pearson_interval,
    paired_difference,
    spearman,
    wilson_interval,
)

CONTROLLERS = ("adaptive-sta", "sta", "smc", "smc-bl")
DISCRETIZATIONS = ("explicit", "implicit")
KIND = {1: "bias", 2: "loss", 3: "stuck", 4: "float"}


def label(controller: str, discretization: str) -> str:
    """The name a result carries: the controller's for the paper's explicit law, else
    ``<controller>-implicit`` (also its run folder and its samples_<label> table)."""
    return controller if discretization == "explicit" else f"{controller}-{discretization}"


def extra(p):
    p.add_argument("--samples", type=int, default=4096)
    p.add_argument("--scenario", default="lv-multi-fault")
    p.add_argument("--seed", type=int, default=0)


def failure_drivers(mc, inputs) -> list[dict]:
    """Rank correlation of each input with failure (1 = failed the criterion), strongest first."""
    fail = (~mc.success).astype(float)
    if fail.min() == fail.max():
        return []
    rows = [{"input": k, "rho_with_failure": spearman(v, fail)} for k, v in inputs.items()]
    return sorted(rows, key=lambda r: -abs(r["rho_with_failure"]))


def by_fault_kind(mc, inputs) -> dict:
    """Failure rate per kind of the first faulty engine."""
    kinds = inputs.get("fault.kind1")
    if kinds is None:
        return {}
    out = {}
    for code, name in KIND.items():
        sel = kinds == code
        k = int((~mc.success[sel]).sum())
        out[name] = {
            "samples": int(sel.sum()),
            "failed": k,
            "rate": k / max(1, int(sel.sum())),
            "wilson95": list(wilson_interval(k, int(sel.sum()))),
        }
    return out


def summary_of(mc, peak_deg) -> dict:
    k = int(mc.success.sum())
    ok = ~mc.failed
    return {
        "success_rate": k / mc.n,
        "wilson95": wilson_interval(k, mc.n),
        "clopper_pearson95": clopper_pearson_interval(k, mc.n),
        "diverged": int(mc.failed.sum()),
        "peak_error_deg": {q: float(np.percentile(peak_deg[ok], q)) for q in (50, 95, 99)}
        if ok.any()
        else {},
        "iae_mean": float(mc.metrics["iae"].sum(axis=1)[ok].mean()) if ok.any() else None,
    }


def explicit_vs_implicit(exp, imp, peak_deg, inputs) -> dict:
    """Paired differences implicit − explicit on the same samples: success (per-sample 0/1, so
    the interval is a paired one), IAE and peak error (over samples where neither diverged), the
    discordant pairs and the stuck-engine failures."""
    both = ~exp.failed & ~imp.failed
    out = {
        "success": {
            "explicit": exp.success.mean(),
            "implicit": imp.success.mean(),
            "difference": paired_difference(imp.success.astype(float), exp.success.astype(float)),
            "explicit_only": int((exp.success & ~imp.success).sum()),
            "implicit_only": int((imp.success & ~exp.success).sum()),
        },
        "iae": paired_difference(imp.total("iae")[both], exp.total("iae")[both]),
        "peak_error_deg": paired_difference(
            peak_deg[imp.controller][both], peak_deg[exp.controller][both]
        ),
    }
    kinds = inputs.get("fault.kind1")
    if kinds is not None:
        stuck = kinds == 3
        out["stuck"] = {
            "samples": int(stuck.sum()),
            "failed_explicit": int((~exp.success[stuck]).sum()),
            "failed_implicit": int((~imp.success[stuck]).sum()),
        }
    return out


def envelope_figure(results, runs, sampler, args, n) -> str:
    """Median and 5-95 % band of |e| per axis over the first min(64, n) samples, each controller
    explicit (solid) and implicit (dashed) in one colour (``reporting.report.envelopes``)."""
    from jaxsmc.reporting.plotting import new_figure, save

    n_env = min(64, n)
    env = {
        mc.controller: envelopes(runs[mc.controller], sampler, args.seed, n_env) for mc in results
    }
    fig, axes = new_figure(3, 1, width=10, row_height=2.4)
    for k, c in enumerate(CONTROLLERS):
        for d, ls in zip(DISCRETIZATIONS, ("-", "--")):
            ev = env.get(label(c, d))
            if ev is None:
                continue
            for j, ax in enumerate(axes[:, 0]):
                ax.plot(ev["t"], ev["p50"][:, j], ls, color=f"C{k}", lw=1, label=label(c, d))
                if d == "explicit":
                    ax.fill_between(
                        ev["t"], ev["p5"][:, j], ev["p95"][:, j], color=f"C{k}", alpha=0.12
                    )
    for j, ax in enumerate(axes[:, 0]):
        ax.set_yscale("log")
        ax.set_ylabel(f"|{('roll', 'yaw', 'pitch')[j]} error| [rad]")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=4)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(
        f"Error envelopes over the first {n_env} samples: median (explicit solid with its 5-95 % "
        "band, implicit dashed)"
    )
    return save(fig, args.out / "error_envelopes_explicit_implicit.png").name


def main():
    args = parse_args(__doc__.splitlines()[0], "out/lv_montecarlo", extra, smoke_sets=("samples",))
    n = 16 if args.smoke else args.samples
    sc = js.scenarios.get(args.scenario)
    if args.smoke:
        sc = sc.replace(t_final=6.0)
    sampler = js.scenarios.sampler(args.scenario)
    # A smoke run compiles one Monte-Carlo program per (controller, discretisation), ~5 s each:
    # it runs the implicit law of adaptive-sta only.
    implicit = CONTROLLERS[:1] if args.smoke else CONTROLLERS
    results, runs = [], {}
    for d in DISCRETIZATIONS:
        for c in CONTROLLERS if d == "explicit" else implicit:
            name = label(c, d)
            run_sc = js.scenarios.override(sc.replace(controller=c), "discretization", d)
            t0 = time.perf_counter()
            mc = js.monte_carlo(
                run_sc,
                n=n,
                seed=args.seed,
                sampler=sampler,
                # One folder per discretisation: the folder's fingerprint holds the gains' leaves,
                # not their static switching settings, so a shared folder would resume the wrong
                # law.
                out=args.out / "runs" / name,
                resume=True,
                progress=not args.smoke,
            )
            mc = dataclasses.replace(mc, controller=name)
            s = mc.summary()["success"]
            print(
                f"{name:22s} success {s['rate']:.4f} [{s['wilson95'][0]:.4f}, "
                f"{s['wilson95'][1]:.4f}] diverged {int(mc.failed.sum())}  "
                f"({time.perf_counter() - t0:.0f} s)",
                flush=True,
            )
            results.append(mc)
            runs[name] = run_sc
    # The report's own envelopes look each result's scenario up by controller name, which the
    # implicit labels are not: they are drawn below (envelope_figure), not in a smoke run (one
    # more compiled program per result).
    report = write_report(results, args.out, metric="iae", title=f"{args.scenario}, {n} samples")
    inputs = input_table(results[0])
    drivers = {mc.controller: failure_drivers(mc, inputs)[:8] for mc in results}
    kinds = {mc.controller: by_fault_kind(mc, inputs) for mc in results}
    peak_deg = {mc.controller: np.rad2deg(mc.metrics["peak"].max(axis=1)) for mc in results}
    by_label = {mc.controller: mc for mc in results}
    summary = {c: summary_of(by_label[c], peak_deg[c]) for c in CONTROLLERS}
    summary_implicit = {
        c: summary_of(by_label[label(c, "implicit")], peak_deg[label(c, "implicit")])
        for c in implicit
    }
    versus = {
        c: explicit_vs_implicit(by_label[c], by_label[label(c, "implicit")], peak_deg, inputs)
        for c in implicit
    }
    write_json(
        args.out / "results.json",
        {
            "scenario": args.scenario,
            "samples": n,
            "seed": args.seed,
            "smoke": args.smoke,
            "criterion": results[0].success_text,
            "summary": summary,
            "failure_drivers": {c: drivers[c] for c in CONTROLLERS},
            "failure_by_fault_kind": {c: kinds[c] for c in CONTROLLERS},
            "implicit": {
                "summary": summary_implicit,
                "failure_drivers": {c: drivers[label(c, "implicit")] for c in implicit},
                "failure_by_fault_kind": {c: kinds[label(c, "implicit")] for c in implicit},
            },
            "explicit_vs_implicit": versus,
        },
    )

    from jaxsmc.reporting.plotting import new_figure, save

    fig, ax = new_figure(1, 1, width=8, row_height=3.4, sharex=False)
    for k, mc in enumerate(results):
        v = np.sort(peak_deg[mc.controller][~mc.failed])
        if v.size:
            ls = "-" if mc.controller in CONTROLLERS else "--"
            ax[0, 0].plot(
                v, np.arange(1, v.size + 1) / v.size, ls, color=f"C{k % 4}", label=mc.controller
            )
    ax[0, 0].set_xscale("log")
    ax[0, 0].set_xlabel("peak |attitude error| over the flight, worst axis [deg]")
    ax[0, 0].set_ylabel("empirical CDF")
    ax[0, 0].grid(alpha=0.3)
    ax[0, 0].legend(fontsize=7, ncol=2)
    peak_fig = save(fig, args.out / "peak_error_cdf.png").name
    env_fig = None if args.smoke else envelope_figure(results, runs, sampler, args, n)

    def ci(d, fmt="+.4f"):
        return f"{d['mean']:{fmt}} [{d['ci'][0]:{fmt}}, {d['ci'][1]:{fmt}}]" if d["n"] else "—"

    rows = []
    for c in implicit:
        v, e, i = versus[c], summary[c], summary_implicit[c]
        stuck = v.get("stuck", {})
        rows.append(
            [
                c,
                f"{e['success_rate']:.4f} [{e['wilson95'][0]:.4f}, {e['wilson95'][1]:.4f}]",
                f"{i['success_rate']:.4f} [{i['wilson95'][0]:.4f}, {i['wilson95'][1]:.4f}]",
                ci(v["success"]["difference"]),
                f"{v['success']['explicit_only']} / {v['success']['implicit_only']}",
                f"{e['diverged']} / {i['diverged']}",
                ci(v["iae"], "+.4g"),
                ci(v["peak_error_deg"], "+.4g"),
                f"{stuck.get('failed_explicit', '—')} → {stuck.get('failed_implicit', '—')} "
                f"of {stuck.get('samples', '—')}",
            ]
        )
    lines = [
        report.read_text(),
        "",
        "## Explicit vs implicit discretisation",
        "",
        "Each controller in the paper's explicit (sample-and-hold) discretisation and in the "
        "implicit (backward Euler) one, on the same samples. Success with its Wilson 95 % "
        "interval; Δ = implicit − explicit per sample with a paired 95 % interval (success as "
        "0/1; IAE and peak error over the samples where neither diverged); discordant pairs: "
        "samples only the explicit / only the implicit law passes; stuck: failures among the "
        "samples whose first faulty engine is locked in place.",
        "",
        md_table(
            [
                "controller",
                "success explicit",
                "success implicit",
                "Δ success",
                "discordant (expl. only / impl. only)",
                "diverged (expl. / impl.)",
                "Δ IAE",
                "Δ peak error [deg]",
                "stuck-engine failures",
            ],
            rows,
        ),
        "",
        "## Peak attitude error",
        "",
        f"![peak]({peak_fig})",
        "",
        *(
            ["## Error envelopes", "", f"![envelopes]({env_fig})", ""]
            if env_fig is not None
            else []
        ),
        "## What drives failures",
        "",
        "Spearman ρ of each sampled input with failure (1 = the criterion failed), per "
        "controller; the strongest eight:",
        "",
    ]
    for c, rows_c in drivers.items():
        if rows_c:
            lines += [
                f"**{c}**: "
                + ", ".join(f"{r['input']} ({r['rho_with_failure']:+.2f})" for r in rows_c),
                "",
            ]
        else:
            lines += [f"**{c}**: no failures.", ""]
    if any(kinds.values()):
        lines += [
            "Failure rate by the kind of the first faulty engine:",
            "",
            md_table(
                ["controller", *KIND.values()],
                [
                    [c, *[f"{d[k]['failed']}/{d[k]['samples']}" for k in KIND.values()]]
                    for c, d in kinds.items()
                ],
            ),
            "",
        ]
    report.write_text("\n".join(lines))
    print(f"report: {report}")


if __name__ == "__main__":
    command(main)
