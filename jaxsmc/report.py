"""Monte-Carlo reports: per-sample table, summary JSON, figures and a Markdown page."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from jaxsmc.montecarlo import MonteCarloResult

__all__ = ["write_report", "sample_table"]


def _columns(mc: MonteCarloResult, source: dict, prefix: str, labels=None) -> dict:
    cols = {}
    for name, v in source.items():
        v = np.asarray(v).reshape(mc.n, -1)
        if v.shape[1] == 1:
            cols[prefix + name] = v[:, 0]
        else:
            names = labels if labels is not None and len(labels) == v.shape[1] else range(v.shape[1])
            for j, lab in enumerate(names):
                cols[f"{prefix}{name}.{lab}"] = v[:, j]
    return cols


def sample_table(mc: MonteCarloResult, varying_inputs_only: bool = True) -> dict:
    """One row per sample: index, success, fail_step, every metric component and sampled input."""
    inputs = _columns(mc, mc.inputs, "input.")
    if varying_inputs_only:
        inputs = {k: v for k, v in inputs.items() if np.ptp(v) > 0}
    return {"sample": np.arange(mc.n), "success": mc.success.astype(int), "fail_step": mc.fail_step,
            **_columns(mc, mc.metrics, "", list(mc.error_names)), **inputs}


def _write_csv(path: Path, table: dict) -> None:
    keys = list(table)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(keys)
        for row in zip(*(table[k] for k in keys)):
            w.writerow([f"{v:.9g}" if isinstance(v, (float, np.floating)) else v for v in row])


def write_report(results, out, metric: str = "iae", title: str | None = None) -> Path:
    """Write ``summary.json``, ``samples_<controller>.csv``, a histogram/CDF figure and ``report.md``.

    ``results``: one MonteCarloResult or several (one per controller, same samples).
    """
    from jaxsmc.plotting import new_figure, save

    results = [results] if isinstance(results, MonteCarloResult) else list(results)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summaries = {mc.controller: mc.summary() for mc in results}
    (out / "summary.json").write_text(json.dumps(summaries, indent=2))
    for mc in results:
        _write_csv(out / f"samples_{mc.controller}.csv", sample_table(mc))
    first = results[0]
    fig, axes = new_figure(1, 2, width=11, row_height=3.2, sharex=False)
    for mc in results:
        v = np.asarray(mc.metrics[metric]).reshape(mc.n, -1).sum(axis=1)[~mc.failed]
        if v.size:
            axes[0, 0].hist(v, bins=40, histtype="step", label=mc.controller)
            axes[0, 1].plot(np.sort(v), np.linspace(0, 1, v.size), label=mc.controller)
    axes[0, 0].set_xlabel(f"{metric} (sum over components)")
    axes[0, 0].set_ylabel("samples")
    axes[0, 1].set_xlabel(f"{metric} (sum over components)")
    axes[0, 1].set_ylabel("empirical CDF")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title or f"{first.scenario}: {first.n} samples, seed {first.seed}")
    fig_name = save(fig, out / f"{metric}_distribution.png").name
    lines = [f"# Monte-Carlo report: {first.scenario}", "",
             f"{first.n} samples, seed {first.seed}. Success criterion: {first.success_text}.", "",
             "| controller | success | Wilson 95 % | diverged | " + f"{metric} mean | p50 | p95 | p99 | worst |",
             "|---|---|---|---|---|---|---|---|---|"]
    for mc in results:
        s = summaries[mc.controller]
        v = np.asarray(mc.metrics[metric]).reshape(mc.n, -1).sum(axis=1)[~mc.failed]
        q = np.percentile(v, [50, 95, 99]) if v.size else [np.nan] * 3
        lo, hi = s["success"]["wilson95"]
        lines.append(f"| {mc.controller} | {s['success']['rate']:.3f} | [{lo:.3f}, {hi:.3f}] | "
                     f"{s['n_failed']} | {v.mean() if v.size else np.nan:.4g} | {q[0]:.4g} | "
                     f"{q[1]:.4g} | {q[2]:.4g} | {v.max() if v.size else np.nan:.4g} |")
    lines += ["", f"![{metric} distribution]({fig_name})", ""]
    failures = [(mc.controller, i, int(mc.fail_step[i])) for mc in results
                for i in np.flatnonzero(mc.failed)[:20]]
    if failures:
        lines += ["## Diverged samples (first 20 per controller)", "",
                  "| controller | sample | failed at step |", "|---|---|---|"]
        lines += [f"| {c} | {i} | {k} |" for c, i, k in failures]
        lines += ["", "Replay one with `js.monte_carlo` on that index or from its inputs in the CSV.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
