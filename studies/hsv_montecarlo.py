"""Monte-Carlo robustness of paper B's hypersonic attitude controllers (FANNC, ANNC, MRAC).

    python studies/hsv_montecarlo.py [--smoke] [--samples N] [--scenario NAME] [--out DIR]

By default 2 048 samples of ``hsv-case3`` over its registered dispersion (every aerodynamic
coefficient that acts, the case's structural terms, mass and inertias, altitude / dynamic pressure,
sensor noise, d1 and d2), the same samples for every controller (common random numbers). Writes
DIR/report.md with success rates and their intervals, paired differences, distributions, error
envelopes, the inputs that drive the error, and DIR/results.json. Besides the scenario's success
criterion (which includes the initial 3.6° bank offset) it reports the max error after the
transient, max |η − η_d| over t ∈ [2 s, t_final] (``PeakError`` window), per channel.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import command, md_table, parse_args, write_json  # noqa: E402

import jaxsmc as js  # noqa: E402
from jaxsmc.metrics import DEFAULT_METRICS, PeakError  # noqa: E402
from jaxsmc.reporting.report import input_table, write_report  # noqa: E402
from jaxsmc.stats import clopper_pearson_interval, spearman, wilson_interval  # noqa: E402

CONTROLLERS = ("fannc", "annc", "mrac")
CHANNELS = ("alpha", "beta", "bank")
T_SETTLE = 2.0
#: Thresholds (deg) on the max error after T_SETTLE at which the share of samples is reported.
THRESHOLDS = (0.1, 0.2, 0.5, 1.0)


def extra(p):
    p.add_argument("--samples", type=int, default=2048)
    p.add_argument("--scenario", default="hsv-case3")
    p.add_argument("--seed", type=int, default=0)


def metric_set(t_final: float) -> tuple:
    """The default metrics with the peak also taken over [T_SETTLE, t_final]."""
    window = PeakError(windows=((T_SETTLE, t_final),))
    return tuple(window if isinstance(m, PeakError) else m for m in DEFAULT_METRICS)


def drivers(mc, inputs, value) -> list[dict]:
    """Spearman ρ of each sampled input with ``value`` (per sample), strongest first."""
    ok = ~mc.failed
    rows = [
        {"input": k, "rho": spearman(np.asarray(v)[ok], value[ok])}
        for k, v in inputs.items()
        if np.ptp(np.asarray(v)[ok]) > 0
    ]
    return sorted(rows, key=lambda r: -abs(r["rho"]))


def main():
    args = parse_args(__doc__.splitlines()[0], "out/hsv_montecarlo", extra, smoke_sets=("samples",))
    n = 16 if args.smoke else args.samples
    sc = js.scenarios.get(args.scenario)
    if args.smoke:
        sc = sc.replace(t_final=3.0)
    metrics = metric_set(sc.t_final)
    sampler = js.scenarios.sampler(args.scenario)
    results, seconds = [], {}
    for c in CONTROLLERS:
        t0 = time.perf_counter()
        mc = js.monte_carlo(
            sc.replace(controller=c),
            n=n,
            seed=args.seed,
            sampler=sampler,
            out=args.out / "runs" / c,
            resume=True,
            progress=not args.smoke,
            metrics=metrics,
        )
        seconds[c] = time.perf_counter() - t0
        s = mc.summary()["success"]
        print(
            f"{c:6s} success {s['rate']:.4f} [{s['wilson95'][0]:.4f}, {s['wilson95'][1]:.4f}] "
            f"diverged {int(mc.failed.sum())}  ({seconds[c]:.0f} s)",
            flush=True,
        )
        results.append(mc)
    report = write_report(
        results,
        args.out,
        metric="iae",
        scenario=sc,
        sampler=sampler,
        title=f"{args.scenario}, {n} samples",
    )
    inputs = input_table(results[0])
    late = {
        mc.controller: np.rad2deg(np.asarray(mc.metrics["peak_windows"])[:, 0, :]) for mc in results
    }
    summary, driving = {}, {}
    for mc in results:
        k = int(mc.success.sum())
        ok = ~mc.failed
        v = late[mc.controller][ok]
        worst = v.max(axis=1) if v.size else np.zeros(0)
        summary[mc.controller] = {
            "success_rate": k / mc.n,
            "successes": k,
            "wilson95": wilson_interval(k, mc.n),
            "clopper_pearson95": clopper_pearson_interval(k, mc.n),
            "diverged": int(mc.failed.sum()),
            "late_max_error_deg": {
                ch: {q: float(np.percentile(v[:, j], q)) for q in (50, 95, 99, 100)}
                for j, ch in enumerate(CHANNELS)
            }
            if v.size
            else {},
            "share_late_max_error_below_deg": {
                f"{th:g}": float(np.mean(worst < th)) if v.size else 0.0 for th in THRESHOLDS
            },
            "iae_mean": float(mc.total("iae")[ok].mean()) if ok.any() else None,
            "seconds": seconds[mc.controller],
        }
        full = np.full(mc.n, np.nan)
        full[ok] = worst
        driving[mc.controller] = drivers(mc, inputs, np.nan_to_num(full))[:8]
    write_json(
        args.out / "results.json",
        {
            "scenario": args.scenario,
            "samples": n,
            "seed": args.seed,
            "smoke": args.smoke,
            "t_final": sc.t_final,
            "criterion": results[0].success_text,
            "late_window_s": [T_SETTLE, sc.t_final],
            "summary": summary,
            "late_error_drivers": driving,
        },
    )

    from jaxsmc.reporting.plotting import new_figure, save

    fig, ax = new_figure(1, 1, width=8, row_height=3.4, sharex=False)
    for mc in results:
        w = np.sort(late[mc.controller][~mc.failed].max(axis=1))
        if w.size:
            ax[0, 0].plot(w, np.arange(1, w.size + 1) / w.size, label=mc.controller.upper())
    ax[0, 0].set_xscale("log")
    ax[0, 0].set_xlabel(
        f"max |η − η_d| over t ∈ [{T_SETTLE:g}, {sc.t_final:g}] s, worst channel [deg]"
    )
    ax[0, 0].set_ylabel("empirical CDF")
    ax[0, 0].set_title(f"{args.scenario}: tracking error after the transient, {n} samples")
    ax[0, 0].grid(alpha=0.3)
    ax[0, 0].legend(fontsize=8)
    cdf = save(fig, args.out / "late_error_cdf.png").name
    rows = []
    for c, s in summary.items():
        p = s["late_max_error_deg"]
        rows.append(
            [
                c.upper(),
                *[f"{p[ch][50]:.3g} / {p[ch][99]:.3g}" if p else "-" for ch in CHANNELS],
                *[f"{s['share_late_max_error_below_deg'][f'{th:g}']:.3f}" for th in THRESHOLDS],
            ]
        )
    lines = [
        report.read_text(),
        "",
        f"## Tracking error after the transient (t ∈ [{T_SETTLE:g}, {sc.t_final:g}] s)",
        "",
        "Max |η − η_d| per channel, median / 99th percentile over the samples that did not "
        "diverge, and the share of samples whose worst channel stays below each threshold:",
        "",
        md_table(
            ["controller", "α [°]", "β [°]", "γv [°]", *[f"< {th:g}°" for th in THRESHOLDS]], rows
        ),
        "",
        f"![late error]({cdf})",
        "",
        "## What drives the error after the transient",
        "",
        "Spearman ρ of each sampled input with the worst channel's max error after the "
        "transient, per controller; the strongest eight:",
        "",
    ]
    for c, rows_ in driving.items():
        lines += [
            f"**{c}**: " + ", ".join(f"{r['input']} ({r['rho']:+.2f})" for r in rows_),
            "",
        ]
    report.write_text("\n".join(lines))
    print(f"report: {report}")


if __name__ == "__main__":
    command(main)
