"""The report folder of a failure probability: report.md, the levels figure (subset simulation),
the failure point's inputs beside their nominal values, and its closed loop beside the nominal."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from jaxsmc.reporting.plotting import new_figure, save
from jaxsmc.sim.rollout import simulate
from jaxsmc.storage import write_atomic

__all__ = ["write_reliability_report", "plot_levels", "plot_failure_trajectory"]


def plot_levels(res, path) -> Path:
    """Threshold and conditional probability of each level of a subset simulation."""
    lv = res.levels
    fig, axes = new_figure(1, 2, row_height=3.0, sharex=False)
    i = np.arange(len(lv))
    axes[0, 0].plot(i, [x["threshold"] for x in lv], "o-")
    axes[0, 0].axhline(0.0, color="k", lw=0.8, ls="--")
    axes[0, 0].set_xlabel("level")
    axes[0, 0].set_ylabel("threshold of the margin")
    axes[0, 0].set_title("levels: margin threshold (failure at 0)", fontsize=9)
    cum = np.cumprod([x["probability"] for x in lv])
    axes[0, 1].semilogy(i, [x["probability"] for x in lv], "o-", label="conditional")
    axes[0, 1].semilogy(i, cum, "s--", label="P(margin ≤ threshold)")
    axes[0, 1].set_xlabel("level")
    axes[0, 1].set_ylabel("probability")
    axes[0, 1].legend(fontsize=7)
    axes[0, 1].set_title(f"P_f = {res.p:.3g}", fontsize=9)
    return save(fig, path)


def plot_failure_trajectory(failure, nominal, path, title: str) -> Path:
    """The tracking errors of the failure point's closed loop beside the nominal's."""
    names = nominal.scenario.plant.error_names or tuple(f"e{j}" for j in range(nominal.e.shape[1]))
    k = nominal.e.shape[1]
    fig, axes = new_figure(k, 1, row_height=1.8)
    for j in range(k):
        ax = axes[j, 0]
        ax.plot(nominal.t, nominal.e[:, j], lw=1, label="nominal")
        ax.plot(failure.t, failure.e[:, j], lw=1, label="failure point")
        ax.set_ylabel(names[j] if j < len(names) else f"e{j}", fontsize=8)
    axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[0, 0].set_title(title, fontsize=9)
    axes[k - 1, 0].set_xlabel("t [s]")
    return save(fig, path)


def _inputs_table(res, top: int = 12) -> list[str]:
    u = np.asarray(res.failure_point, float)
    if not (u.size and len(res.inputs) == u.size):
        return []
    order = np.argsort(-np.abs(u), kind="stable")[:top]
    rows = ["| input | at the failure point | nominal | u (standard normal) |", "|---|---|---|---|"]
    for j in order:
        rows.append(
            f"| {res.inputs[j]} | {res.failure_values[j]:.5g} | {res.nominal[j]:.5g} | "
            f"{u[j]:+.3f} |"
        )
    return rows


def write_reliability_report(res, out, *, command: str = "", replay: bool = True) -> Path:
    """report.md (and the figures) of a scenario's ``FailureProbability`` in ``out``."""
    out = Path(out)
    lines = [f"# Failure probability: {res.scenario} / {res.controller}", ""]
    if command:
        lines += [f"Command: `{command}`", ""]
    lines += [f"- {x}" for x in res.describe()] + [""]
    lo, hi = res.ci
    head = f"**P_f = {res.p:.4g}**"
    if math.isfinite(lo):
        head += f", 95 % interval [{lo:.4g}, {hi:.4g}]"
    lines += [
        head + f" by {res.method} in {res.calls} rollouts (a diverged sample counts as a failure).",
        "",
    ]
    if res.levels:
        plot_levels(res, out / "levels.png")
        lines += ["## Levels", "", "![levels](levels.png)", ""]
        lines += [
            "| level | threshold | conditional probability | acceptance |",
            "|---|---|---|---|",
        ]
        for i, lv in enumerate(res.levels):
            acc = "direct" if not math.isfinite(lv["acceptance"]) else f"{lv['acceptance']:.2f}"
            lines.append(f"| {i} | {lv['threshold']:.4g} | {lv['probability']:.4g} | {acc} |")
        lines.append("")
    table = _inputs_table(res)
    if table:
        lines += [
            "## The failure point",
            "",
            "The most probable failing inputs found (FORM, importance sampling: the nearest "
            "design point; subset simulation: the last level's failing sample nearest the "
            "origin), the inputs farthest from their nominal (in standard-normal units) first:",
            "",
            *table,
            "",
        ]
        if replay and res.source is not None:
            failure = res.replay("failure")
            nominal = simulate(res.source[0])
            plot_failure_trajectory(
                failure, nominal, out / "failure_trajectory.png",
                f"{res.scenario}: the failure point's closed loop and the nominal",
            )  # fmt: skip
            lines += ["![failure trajectory](failure_trajectory.png)", ""]
    lines += ["## Files", "", "- `result.json`: every number above (`FailureProbability.load`)"]
    path = out / "report.md"
    write_atomic(path, "\n".join(lines) + "\n")
    return path
