"""Paper D reproduction: regulation and tracking of the two-link flexible arm, five controllers.

    python studies/flexarm.py [--smoke] [--out DIR]

The four sliding-mode laws also run in the implicit (backward Euler) discretisation of their
switching (``--set discretization=implicit``; the paper's explicit sample and hold is the default).
Writes DIR/results.json (indices[task][controller][index], improvement_pct[...]: the paper's
explicit laws, as before; ``implicit.indices``, ``peak_error``, ``chattering`` and ``comparison``:
both discretisations side by side; ``sweep``: chattering against the control period), DIR/report.md
and figures like the paper's Figs. 2-10 (positions, deflections, sliding surfaces, control inputs),
the motor-current commands explicit vs implicit and ASOSMC's estimates b̂ against the nominal b's.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import command, md_table, parse_args, period_axes, period_run, ratio, write_json  # noqa: E402

import jaxsmc as js  # noqa: E402
from jaxsmc.reporting.plotting import new_figure, save  # noqa: E402
from jaxsmc.systems.flexible_arm.controllers import ESTIMATED  # noqa: E402
from jaxsmc.systems.flexible_arm.plant import b_coefficients  # noqa: E402

TASKS = ("regulation", "tracking")
CONTROLLERS = ("smc", "sosmc", "asmc", "mpc", "asosmc")
#: The sliding-mode laws, run in both discretisations (the MPC has no switching).
SLIDING = ("smc", "sosmc", "asmc", "asosmc")
DISCRETIZATIONS = ("explicit", "implicit")
COLORS = {c: f"C{k}" for k, c in enumerate(CONTROLLERS)}
INDICES = ("iae", "ise", "itse", "itae", "mse", "mae")
#: Peak drive-angle error and chattering are measured after the initial transient.
SETTLED = 1.0
#: The control-period sweep (flexarm-tracking, SWEEP_T s, TV over [SETTLED, SWEEP_T] s).
SWEEP_MS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
SWEEP_T = 3.0
#: Explicit chattering "appears" where the explicit command varies ≥ this many times as much as the
#: implicit one at the same period.
CHATTER_RATIO = 10.0
PAPER = (
    "ASOSMC best on every index in both tasks; improvement of ASOSMC over the others from "
    "31.4127 % (over ASMC) to 99.8490 % (over SMC). The paper prints no index table."
)


NOTES = """\
- The paper gives no index table, no tracking trajectory, no disturbance and no MPC sampling time;
  all four are our choices (docs/assumptions.md), and the ranking against MPC depends on them.
- MPC runs at 10 ms on the nominal linear model with a 10-step horizon (100 ms of preview): a
  well-damped linear controller for a linear plant, which the paper's MPC (whose settings are
  unknown) evidently was not. Among the four sliding-mode laws the comparison is like for like.
- In regulation the paper's surface (a1 = 0.1) leaves a lightly damped link-1 deflection mode
  (−0.054 ± 16.1j, time constant ≈ 18 s) under SMC and SOSMC, which dominates their indices.
- In tracking ASOSMC starts its parameter estimates at b̂ = 0 (the paper's "no model information");
  its drive-2 error grows while the estimates adapt, so SOSMC, which uses the nominal b's, is
  better; with `estimate_init="model"` ASOSMC equals SOSMC to four digits. The estimates never
  approach the b's: after 10 s every b̂ is below 1 % of its nominal value (figure
  *_asosmc_estimates). Eq. (38) drives s to zero; it does not identify b.
- The implicit discretisation (docs/discretization.md) cuts the total variation of the current
  commands 350-3 300× in tracking (SMC 9 600 → 4.3 A/s, SOSMC 1 620 → 4.1 A/s) at equal or
  slightly lower indices. In regulation the cut is 14× (SOSMC) and 23× (ASOSMC): their explicit
  chattering is small there, and the implicit commands' 1.5-4.5 A/s follow the lightly damped
  link-1 deflection mode, a physical variation, not chattering."""


def run_task(task: str, smoke: bool):
    """{discretisation: {controller: Trajectory}}, logged every step (the total variation of a
    chattering command needs every sample). ``sc.core()``: both tasks share each program."""
    out = {}
    for d in DISCRETIZATIONS:
        for c in CONTROLLERS if d == "explicit" else SLIDING:
            sc = js.scenarios.get(f"flexarm-{task}", controller=c)
            if c in SLIDING:
                sc = js.scenarios.override(sc, "discretization", d)
            if smoke:
                sc = sc.replace(t_final=1.5)
            out.setdefault(d, {})[c] = js.simulate(sc.core(), log_every=1)
    return out


def env(t, y, points=500):
    """(t, y) for a plot of at most 2·``points`` vertices: each block of samples drawn as its
    minimum and maximum, so a chattering command keeps its band (see studies/lv_faults.py)."""
    t, y = np.asarray(t), np.asarray(y)
    n = -(-t.size // points)
    if n <= 1:
        return t, y
    m = (t.size // n) * n
    blocks = y[:m].reshape(-1, n)
    return np.repeat(t[:m:n], 2), np.stack([blocks.min(axis=1), blocks.max(axis=1)], 1).ravel()


def tv_per_second(u, duration):
    return float(np.abs(np.diff(np.asarray(u, np.float64), axis=0)).sum() / duration)


def chattering_of(tr) -> dict:
    """Total variation per second of the command (from the log) and of the applied input (the
    streaming metric; the arm has no actuator stage, so the two agree), the applied input's
    energy share above 10 Hz, and the command's TV after the transient."""
    t_final = float(tr.t[-1])
    late = tr.t >= SETTLED
    return {
        "tv_command_per_s": tv_per_second(tr.u_cmd, t_final),
        "tv_applied_per_s": float(np.sum(tr.metrics["tv_rate"])),
        "hf_share": float(np.mean(tr.metrics["hf_share"])),
        "tv_command_settled_per_s": tv_per_second(tr.u_cmd[late], t_final - SETTLED),
    }


def peak_error_of(tr) -> float:
    """Peak |drive-angle error| (both drives) after the initial transient, rad."""
    late = tr.t >= SETTLED
    return float(np.abs(tr.e[late][:, [0, 2]]).max())


def sweep(smoke, runs):
    """TV of the command per second and peak drive-angle error over [SETTLED, SWEEP_T] s of
    flexarm-tracking for each control period (RK4 at min(period, 1 ms)), controller and
    discretisation. A smoke run takes its single (1 ms) point from the main runs."""
    periods = (1.0,) if smoke else SWEEP_MS
    t_final = float(runs["explicit"]["smc"].t[-1]) if smoke else SWEEP_T
    out = {"periods_ms": list(periods), "t_final": t_final, "from": SETTLED}
    for key in ("tv_command_per_s", "peak_error_rad", "failed"):
        out[key] = {c: {d: [] for d in DISCRETIZATIONS} for c in SLIDING}
    for c in SLIDING:
        for d in DISCRETIZATIONS:
            for ms in periods:
                tr = runs[d][c] if smoke else period_run("flexarm-tracking", c, d, t_final, ms)
                late = tr.t >= SETTLED
                out["tv_command_per_s"][c][d].append(
                    tv_per_second(tr.u_cmd[late], t_final - SETTLED)
                )
                out["peak_error_rad"][c][d].append(float(np.abs(tr.e[late][:, [0, 2]]).max()))
                out["failed"][c][d].append(bool(tr.failed))
    out["tv_ratio"], out["chatter_appears_ms"] = {}, {}
    for c in SLIDING:
        tv = out["tv_command_per_s"][c]
        ratios = [ratio(e, i) for e, i in zip(tv["explicit"], tv["implicit"])]
        out["tv_ratio"][c] = ratios
        chat = [r >= CHATTER_RATIO for r in ratios]
        first = next((k for k in range(len(periods)) if all(chat[k:])), None)
        out["chatter_appears_ms"][c] = None if first is None else periods[first]
    return out


def indices_of(tr) -> dict:
    """Each index summed over the tracked error components (both links)."""
    return {k: float(np.sum(tr.metrics[k])) for k in INDICES}


def improvement(ind: dict) -> dict:
    best = ind["asosmc"]
    return {
        c: {k: 100.0 * (ind[c][k] - best[k]) / ind[c][k] for k in INDICES}
        for c in CONTROLLERS
        if c != "asosmc"
    }


def figures(task: str, trs: dict, out: Path) -> list[str]:
    sc = next(iter(trs.values())).scenario
    names = sc.plant.state_names
    panels = [
        ("theta11", "link-1 drive angle θ11 [rad]", 0),
        ("theta21", "link-2 drive angle θ21 [rad]", 2),
        ("theta12", "link-1 deflection θ12 [rad]", None),
        ("theta22", "link-2 deflection θ22 [rad]", None),
    ]
    files = []
    fig, axes = new_figure(2, 2, width=11, row_height=2.6)
    for j, (state, label, ref_col) in enumerate(panels):
        ax = axes[j // 2, j % 2]
        i = names.index(state)
        if ref_col is not None:
            first = next(iter(trs.values()))
            ax.plot(*env(first.t, first.r[:, ref_col]), "k--", lw=1.2, label="reference")
        for c, tr in trs.items():
            ax.plot(*env(tr.t, tr.x[:, i]), label=c, lw=1, color=COLORS[c])
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]")
    axes[0, 0].legend(ncol=3, fontsize=7)
    fig.suptitle(f"Flexible arm, {task}: drive angles (top) and link deflections (bottom)")
    files.append(save(fig, out / f"flexarm_{task}_positions.png").name)
    fig, axes = new_figure(2, 2, width=11, row_height=2.4)
    for c, tr in trs.items():
        for i, comp in enumerate((0, 2)):  # drive-angle errors
            axes[0, i].plot(*env(tr.t, tr.e[:, comp]), label=c, lw=1, color=COLORS[c])
        if tr.s is not None:
            for i in range(min(2, tr.s.shape[1])):
                axes[1, i].plot(*env(tr.t, tr.s[:, i]), label=c, lw=1, color=COLORS[c])
    for i, comp in enumerate((0, 2)):
        axes[0, i].set_ylabel(f"error of {sc.plant.error_names[comp]} [rad]")
        axes[1, i].set_ylabel(f"sliding variable s{i + 1}")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    axes[0, 0].legend(ncol=5, fontsize=7)
    axes[1, 0].set_xlabel("time [s]")
    axes[1, 1].set_xlabel("time [s]")
    fig.suptitle(f"Flexible arm, {task}: drive-angle errors and sliding surfaces (MPC has none)")
    files.append(save(fig, out / f"flexarm_{task}_surfaces.png").name)
    fig, axes = new_figure(2, 1, width=9, row_height=2.4)
    for c, tr in trs.items():
        for i in range(tr.u.shape[1]):
            axes[i, 0].plot(*env(tr.t, tr.u[:, i]), label=c, lw=0.8, color=COLORS[c])
    for i in range(axes.shape[0]):
        axes[i, 0].set_ylabel(f"u{i + 1} (motor current) [A]")
        axes[i, 0].grid(alpha=0.3)
    axes[0, 0].legend(ncol=5, fontsize=7)
    axes[-1, 0].set_xlabel("time [s]")
    fig.suptitle(f"Flexible arm, {task}: control inputs")
    files.append(save(fig, out / f"flexarm_{task}_inputs.png").name)
    return files


def command_figure(task: str, runs: dict, out: Path) -> str:
    """Motor-current commands u1, u2 of the four sliding-mode laws, explicit vs implicit: the run
    (min/max bands) and 40 ms sample by sample after 5 s (0.5 s in a smoke run)."""
    fig, axes = new_figure(len(SLIDING), 3, width=14, row_height=2.1, sharex=False)
    t_end = float(runs["explicit"]["smc"].t[-1])
    t0 = min(5.0, t_end / 3)
    for k, c in enumerate(SLIDING):
        exp, imp = runs["explicit"][c], runs["implicit"][c]
        for i in range(2):
            axes[k, i].plot(*env(exp.t, exp.u_cmd[:, i]), lw=0.6, color="0.6", label="explicit")
            axes[k, i].plot(*env(imp.t, imp.u_cmd[:, i]), lw=1.0, color=COLORS[c], label="implicit")
            axes[k, i].set_ylabel(f"{c}: u{i + 1} [A]")
        zoom = (exp.t >= t0) & (exp.t <= t0 + 0.04)
        for i, ls in enumerate(("-", "--")):
            axes[k, 2].plot(exp.t[zoom], exp.u_cmd[zoom, i], ".:", ms=2, lw=0.5, color="0.5")
            axes[k, 2].plot(imp.t[zoom], imp.u_cmd[zoom, i], ls, lw=1.3, color=COLORS[c])
        for a in axes[k]:
            a.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    axes[0, 0].set_title("u1 (drive 1)", fontsize=9)
    axes[0, 1].set_title("u2 (drive 2)", fontsize=9)
    axes[0, 2].set_title(
        f"{t0:g}-{t0 + 0.04:g} s: explicit dotted (each sample), implicit u1 solid, u2 dashed",
        fontsize=9,
    )
    for a in axes[-1]:
        a.set_xlabel("time [s]")
    fig.suptitle(f"Flexible arm, {task}: motor-current commands, explicit (grey) vs implicit")
    return save(fig, out / f"flexarm_{task}_commands.png").name


def estimates_figure(task: str, runs: dict, out: Path) -> str:
    """ASOSMC's estimates b̂ (eq. 38, ``Trajectory.signals``) against the nominal b's of the
    controller's model (``b_coefficients``), as b̂/b in %, explicit and implicit."""
    sc = runs["explicit"]["asosmc"].scenario
    nominal = np.asarray(b_coefficients(sc.model))
    fig, axes = new_figure(2, 4, width=14, row_height=2.6)
    for j, i in enumerate(ESTIMATED):
        ax = axes[j // 4, j % 4]
        for d, ls in zip(DISCRETIZATIONS, ("-", "--")):
            tr = runs[d]["asosmc"]
            pct = 100.0 * np.asarray(tr.signals[f"b{i + 1}_hat"]) / nominal[i]
            ax.plot(*env(tr.t, pct), ls, lw=1.1, label=d)
        ax.set_title(f"b{i + 1} (nominal {nominal[i]:.4g})", fontsize=9)
        ax.grid(alpha=0.3)
    for a in axes[:, 0]:
        a.set_ylabel("b̂ / nominal b [%]")
    axes[0, 0].legend(fontsize=7)
    for a in axes[-1]:
        a.set_xlabel("time [s]")
    fig.suptitle(
        f"Flexible arm, {task}: ASOSMC's parameter estimates b̂ (from b̂(0) = 0) as a share of "
        "the nominal b's"
    )
    return save(fig, out / f"flexarm_{task}_asosmc_estimates.png").name


def sweep_figure(sw, out: Path) -> str:
    fig, axes = new_figure(1, 2, width=12, row_height=3.6, sharex=False)
    for c in SLIDING:
        for d, ls in zip(DISCRETIZATIONS, ("-o", "--s")):
            kw = dict(color=COLORS[c], ms=3, label=f"{c} {d}")
            axes[0, 0].plot(sw["periods_ms"], sw["tv_command_per_s"][c][d], ls, **kw)
            axes[0, 1].plot(sw["periods_ms"], sw["peak_error_rad"][c][d], ls, **kw)
    period_axes(
        axes[0],
        sw["periods_ms"],
        ("TV of the current commands per second [A/s]", "peak |drive-angle error| [rad]"),
    )
    axes[0, 0].legend(fontsize=6, ncol=2)
    fig.suptitle(
        f"flexarm-tracking, {sw['from']:g}-{sw['t_final']:g} s: chattering and accuracy against "
        "the control period (solid explicit, dashed implicit)"
    )
    return save(fig, out / "flexarm_control_period_sweep.png").name


def main():
    args = parse_args(__doc__.splitlines()[0], "out/flexarm")
    indices, improvements, figs = {}, {}, {}
    imp_indices, peak, chat, comparison = {}, {}, {}, {}
    for task in TASKS:
        runs = run_task(task, args.smoke)
        trs = runs["explicit"]
        indices[task] = {c: indices_of(tr) for c, tr in trs.items()}
        improvements[task] = improvement(indices[task])
        imp_indices[task] = {c: indices_of(tr) for c, tr in runs["implicit"].items()}
        peak[task], chat[task], comparison[task] = {}, {}, {}
        for c in SLIDING:
            peak[task][c] = {d: peak_error_of(runs[d][c]) for d in DISCRETIZATIONS}
            chat[task][c] = {d: chattering_of(runs[d][c]) for d in DISCRETIZATIONS}
            ce, ci = chat[task][c]["explicit"], chat[task][c]["implicit"]
            comparison[task][c] = {
                "peak_error_ratio": ratio(peak[task][c]["implicit"], peak[task][c]["explicit"]),
                **{f"{k}_ratio": ratio(ce[k], ci[k]) for k in ce if k.startswith("tv_")},
                **{
                    f"{k}_ratio": ratio(imp_indices[task][c][k], indices[task][c][k])
                    for k in INDICES
                },
            }
        for d in DISCRETIZATIONS:
            for c, tr in runs[d].items():
                if tr.failed:
                    print(f"warning: {task}/{c}/{d} diverged at step {tr.fail_step}")
        figs[task] = figures(task, trs, args.out)
        figs[task].append(command_figure(task, runs, args.out))
        figs[task].append(estimates_figure(task, runs, args.out))
        if task == "tracking":
            sweep_runs = runs
    sw = sweep(args.smoke, sweep_runs)
    sweep_fig = sweep_figure(sw, args.out)
    ranking = {
        task: {k: min(CONTROLLERS, key=lambda c: indices[task][c][k]) for k in INDICES}
        for task in TASKS
    }
    write_json(
        args.out / "results.json",
        {
            "smoke": args.smoke,
            "indices": indices,
            "improvement_pct": improvements,
            "best_controller": ranking,
            "paper_claim": PAPER,
            "implicit": {"indices": imp_indices},
            "peak_error": peak,
            "chattering": chat,
            "comparison": comparison,
            "sweep": sw,
        },
    )
    lines = [
        f"# Paper D: two-link flexible arm{' (smoke run)' if args.smoke else ''}",
        "",
        "**Conclusion.** "
        + " ".join(
            f"{task.capitalize()}: ASOSMC is best on "
            f"{sum(ranking[task][k] == 'asosmc' for k in INDICES)} of {len(INDICES)} indices"
            + (
                ""
                if all(ranking[task][k] == "asosmc" for k in INDICES)
                else " (best elsewhere: "
                + ", ".join(
                    f"{k} {ranking[task][k]}" for k in INDICES if ranking[task][k] != "asosmc"
                )
                + ")"
            )
            + "."
            for task in TASKS
        )  # fmt: skip
        + " The paper's claim (ASOSMC best on every index) is "
        + (
            "confirmed."
            if all(ranking[t][k] == "asosmc" for t in TASKS for k in INDICES)
            else "not confirmed."
        )
        + " The tables follow.",
        "",
        f"Paper's claim: {PAPER}",
        "",
        "The paper's laws are the explicit (sample-and-hold) ones; the ranking below is theirs. "
        "Each sliding-mode law also runs in the implicit (backward Euler) discretisation of its "
        "switching, compared after the paper's tables (docs/discretization.md).",
        "",
    ]
    for task in TASKS:
        lines += [
            f"## {task.capitalize()}",
            "",
            "Indices (each summed over the four error components: "
            "both drive-angle errors and both link deflections):",
            "",
        ]
        lines.append(
            md_table(
                ["controller", *INDICES],
                [[c, *[indices[task][c][k] for k in INDICES]] for c in CONTROLLERS],
            )
        )
        lines += [
            "",
            "Improvement of ASOSMC over each controller [%] (positive: ASOSMC better):",
            "",
        ]
        lines.append(
            md_table(
                ["over", *INDICES],
                [[c, *[improvements[task][c][k] for k in INDICES]] for c in improvements[task]],
            )
        )
        best = ranking[task]
        verdict = (
            "ASOSMC is best on every index"
            if all(v == "asosmc" for v in best.values())
            else "ASOSMC is NOT best on every index: best per index = "
            + ", ".join(f"{k}: {v}" for k, v in best.items())
        )
        lines += ["", f"Measured: {verdict}.", ""]
        lines += [
            f"### Explicit vs implicit ({task})",
            "",
            f"Peak |drive-angle error| after {SETTLED:g} s; TV: total variation per second of the "
            "current commands (over the run, and after the transient), equal to the applied "
            "input's (no actuator stage); HF share: energy above 10 Hz.",
            "",
            md_table(
                [
                    "controller",
                    "discretisation",
                    "peak error [rad]",
                    "iae",
                    "ise",
                    "itae",
                    "TV command [A/s]",
                    "TV applied [A/s]",
                    f"TV after {SETTLED:g} s [A/s]",
                    "HF share",
                ],
                [
                    [
                        c,
                        d,
                        peak[task][c][d],
                        *[
                            (indices if d == "explicit" else imp_indices)[task][c][k]
                            for k in ("iae", "ise", "itae")
                        ],
                        chat[task][c][d]["tv_command_per_s"],
                        chat[task][c][d]["tv_applied_per_s"],
                        chat[task][c][d]["tv_command_settled_per_s"],
                        chat[task][c][d]["hf_share"],
                    ]
                    for c in SLIDING
                    for d in DISCRETIZATIONS
                ],
            ),
            "",
            md_table(
                [
                    "controller",
                    "peak error implicit/explicit",
                    "IAE implicit/explicit",
                    "TV command explicit/implicit",
                    f"TV after {SETTLED:g} s explicit/implicit",
                ],
                [
                    [
                        c,
                        comparison[task][c]["peak_error_ratio"],
                        comparison[task][c]["iae_ratio"],
                        comparison[task][c]["tv_command_per_s_ratio"],
                        comparison[task][c]["tv_command_settled_per_s_ratio"],
                    ]
                    for c in SLIDING
                ],
            ),
            "",
        ]
        lines += [f"![{f}]({f})" for f in figs[task]] + [""]
    sweep_rows = []
    for c in SLIDING:
        for d in DISCRETIZATIONS:
            sweep_rows.append([c, d, *sw["tv_command_per_s"][c][d]])
        sweep_rows.append([c, "ratio", *sw["tv_ratio"][c]])
    lines += [
        "## Control-period sweep",
        "",
        f"flexarm-tracking, {sw['t_final']:g} s, RK4 at min(period, 1 ms); total variation per "
        f"second of the current commands over [{sw['from']:g}, {sw['t_final']:g}] s [A/s]. "
        f"Explicit chattering counts as present where the explicit command varies ≥ "
        f"{CHATTER_RATIO:g}× as much as the implicit one.",
        "",
        md_table(["controller", "", *[f"{p:g} ms" for p in sw["periods_ms"]]], sweep_rows),
        "",
        "Explicit chattering from the period on (at every longer swept period): "
        + ", ".join(
            f"{c}: {'none swept' if v is None else f'{v:g} ms'}"
            for c, v in sw["chatter_appears_ms"].items()
        )
        + f" (shortest swept: {sw['periods_ms'][0]:g} ms).",
        "",
        f"![sweep]({sweep_fig})",
        "",
    ]
    lines += ["## Why the paper's ranking is or is not reproduced", "", NOTES, ""]
    (args.out / "report.md").write_text("\n".join(lines))
    print(f"report: {args.out / 'report.md'}")


if __name__ == "__main__":
    command(main)
