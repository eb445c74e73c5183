"""Differentiable tuning of paper A's adaptive-sta on the launch vehicle's Monte-Carlo batch.

    python studies/tune_lv.py [--smoke] [--out DIR] [--samples N] [--val-samples M] [--steps K]
                              [--t-final T] [--seed S]

Tunes c, λ, α, γ_P, γ_θ, γ_d (18 gains; the fuzzy rules held) of ``lv-multi-fault``'s adaptive-sta
with ``js.tune`` to minimise CVaR95 of IAE over N training samples of the scenario's dispersion
(tanh surrogate annealed 1e-3 → 1e-5 rad/s, Adam on log-gains), then compares the paper's, the
tuned and a CMA-ES baseline's gains (same number of rollouts) with the true sign law on M
validation samples the tuner never saw. Also measures the peak memory of one tuning step
(subprocess) and the chattering of each gain set. Writes DIR/results.json, DIR/gains.json,
DIR/report.md and figures.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _common import command, md_table, parse_args, write_json  # noqa: E402

import jaxsmc as js  # noqa: E402
from jaxsmc.metrics import Chattering, IntegralErrors, PeakError  # noqa: E402

#: What validation needs: IAE (the objective), peak (the success criterion), chattering.
METRICS = (IntegralErrors(), PeakError(), Chattering())


def extra(p):
    p.add_argument("--samples", type=int, default=32, help="training samples (default 32)")
    p.add_argument("--val-samples", type=int, default=512, help="validation samples (512)")
    p.add_argument("--steps", type=int, default=20, help="gradient steps (default 20)")
    p.add_argument("--t-final", type=float, default=60.0, help="horizon in s (default 60)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--lr", type=float, default=0.3, help="Adam learning rate (default 0.3)")
    p.add_argument("--memory-probe", action="store_true", help=argparse_hidden())
    p.add_argument("--flat", action="store_true", help=argparse_hidden())


def argparse_hidden():
    import argparse

    return argparse.SUPPRESS


# -- memory of one tuning step ------------------------------------------------------------------
def memory_probe(t_final: float, batch: int, flat: bool = False) -> dict:
    """Peak RSS of one tuning step (compile + one gradient of the batch) and the compiled
    program's temporary memory; ``flat``: the same program with one flat scan instead of the
    checkpointed one (compiled, not run: what the reverse pass would store)."""
    import jax
    import jax.numpy as jnp

    from jaxsmc.analysis import tune as T
    from jaxsmc.sim import rollout as R
    from jaxsmc.sim.keys import seed_key

    if flat:
        R._block_length = lambda m: m  # before anything is traced
    sc = js.scenarios.get("lv-multi-fault", t_final=t_final)
    obj = T.tune_objective("cvar95:iae")
    space = T.gain_space(sc.gains)
    core = sc.core()
    kw = dict(sampler=js.scenarios.sampler(sc.name), obj=obj, space=space,
              metrics=T._needed_metrics(sc, obj), surrogate="tanh")  # fmt: skip
    idx = jax.device_put(jnp.arange(batch, dtype=jnp.int32), T._placement(batch, None))
    args = dict(key=seed_key(0), theta=jnp.zeros(space.size), base=core.gains,
                eps=jnp.asarray(1e-3), scales=jnp.ones(1), idx=idx)  # fmt: skip
    out = {"t_final": t_final, "batch": batch, "rss_before_bytes": _peak_rss()}  # after imports
    t0 = time.perf_counter()
    compiled = T._value_and_grads.lower(core, **args, **kw).compile()
    out["compile_s"] = time.perf_counter() - t0
    out["temp_bytes"] = int(compiled.memory_analysis().temp_size_in_bytes)
    out["rss_after_compile_bytes"] = _peak_rss()
    if not flat:
        for name in ("first_step_s", "step_s"):
            t0 = time.perf_counter()
            jax.block_until_ready(T._value_and_grads(core, **args, **kw))
            out[name] = time.perf_counter() - t0
        out["peak_rss_bytes"] = _peak_rss()
    return out


def _peak_rss() -> int:
    """This process's peak resident set (VmHWM; ru_maxrss would carry the parent's peak over a
    fork and exec)."""
    import resource

    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def measure_memory(t_final: float, batch: int) -> dict:
    out = {}
    for flat in (False, True):
        r = subprocess.run(
            [sys.executable, __file__, "--memory-probe", "--t-final", str(t_final),
             "--samples", str(batch), "--out", "/tmp/jaxsmc-memory-probe",
             *(["--flat"] if flat else [])],
            capture_output=True, text=True, timeout=1200,
        )  # fmt: skip
        if r.returncode != 0:
            return {"error": r.stderr[-2000:]}
        out["flat_scan" if flat else "checkpointed"] = json.loads(r.stdout.strip().splitlines()[-1])
    return out


# -- shared by both tuning studies --------------------------------------------------------------
def gains_and_figures(res, figs) -> list[str]:
    """The report's gain table (paper, tuned, CMA-ES) and its two figures, as Markdown lines."""
    return [
        "## Gains",
        "",
        md_table(
            ["gain", "paper", "tuned", *(["CMA-ES"] if res.baseline else [])], gain_table(res)
        ),
        "",
        f"![training]({figs['training_curve']})",
        "",
        f"![validation]({figs['validation']})",
        "",
    ]


def gain_table(res) -> list[list]:
    space = res.space
    p = space.values(np.zeros(space.size), res.gains_paper)
    rows = []
    for name, theta_of in (("tuned", res.gains_tuned), ("baseline", res.gains_baseline)):
        if theta_of is None:
            continue
        v = space.values(space.theta(theta_of, res.gains_paper), res.gains_paper)
        rows.append((name, v))
    out = []
    for j, n in enumerate(space.names):
        out.append([n, float(p[j]), *[float(v[j]) for _, v in rows]])
    return out


def validation_rows(res, extra=None) -> list[list]:
    rows = []
    items = list(res.validation.items()) + list((extra or {}).items())
    for name, v in items:
        lo, hi = v["ci95"]
        rows.append([
            name, f"{v['objective']:.4g} [{lo:.4g}, {hi:.4g}]",
            f"{v.get('iae_cvar95', float('nan')):.4g}", f"{v.get('iae_mean', float('nan')):.4g}",
            f"{v.get('tv_rate_mean', float('nan')):.4g}", v["failed"],
            f"{v.get('success_rate', float('nan')):.3f}",
        ])  # fmt: skip
    return rows


def figures(res, out: Path, extra=None, label="IAE (sum over axes)") -> dict:
    from jaxsmc.reporting.plotting import new_figure, save

    h, ev = res.history, res.evals
    fig, ax = new_figure(1, 2, width=12, row_height=3.6, sharex=False)
    a = ax[0, 0]
    a.plot(h["step"], h["train_surrogate"], ".-", label="training, tanh surrogate (annealed ε)")
    a.plot(ev["step"], ev["train_true"], "o-", label="training, true controller")
    if ev["val_true"]:
        a.plot(ev["step"], ev["val_true"], "s-", label="validation, true controller")
    a.axhline(ev["train_true"][0], color="C1", ls=":", lw=1, label="paper, training")
    if h["paper_val_true"] is not None:
        a.axhline(h["paper_val_true"], color="C2", ls=":", lw=1, label="paper, validation")
    a.axvline(res.selected_step, color="grey", lw=0.8, ls="--", label="selected iterate")
    a.set_yscale("log")
    a.set_xlabel("step")
    a.set_ylabel("objective")
    a.set_title(res.objective.spec, fontsize=9)
    a.grid(alpha=0.3)
    a.legend(fontsize=7)
    b = ax[0, 1]
    n = res.n_train
    grad_x = [n * (1 + k) for k in h["step"]]  # rollouts so far (gradient steps only, approx.)
    best = np.minimum.accumulate(ev["train_true"])
    b.step([n * (1 + s + i) for i, s in enumerate(ev["step"])], best, where="post",
           label="gradient (best true-controller score)")  # fmt: skip
    if res.baseline:
        bh = res.baseline["history"]
        lam = max(1, res.baseline["candidates"] // max(1, len(bh)))
        xs = [n * (1 + lam * (i + 1)) for i in range(len(bh))]
        b.step([n, *xs], np.minimum.accumulate([ev["train_true"][0], *bh]), where="post",
               label="CMA-ES (best so far)")  # fmt: skip
    del grad_x
    b.set_yscale("log")
    b.set_xlabel("rollouts")
    b.set_ylabel("training objective, true controller")
    b.grid(alpha=0.3)
    b.legend(fontsize=7)
    curve = save(fig, out / "training_curve.png").name

    fig, ax = new_figure(1, 1, width=8, row_height=3.6, sharex=False)
    a = ax[0, 0]
    sets = {k: v for k, v in res.validation.items() if k != "final"}
    sets.update(extra or {})
    for name, v in sets.items():
        x = np.sort(np.asarray(v["iae_per_sample"]))
        a.plot(x, np.arange(1, x.size + 1) / x.size, label=f"{name} (CVaR95 {v['iae_cvar95']:.3g})")
    a.axhline(0.95, color="grey", lw=0.8, ls=":")
    a.set_xscale("log")
    a.set_xlabel(f"{label} per validation sample, true controller")
    a.set_ylabel("empirical CDF")
    a.grid(alpha=0.3)
    a.legend(fontsize=8, loc="lower right")
    dist = save(fig, out / "validation_distributions.png").name
    return {"training_curve": curve, "validation": dist}


def common_results(res) -> dict:
    s = res.summary()
    keep = ("objective", "objective_spec", "objective_scales", "val_objective_paper",
            "val_objective_tuned", "val_objective_baseline", "improvement_pct", "rollouts_used",
            "paired_tuned_minus_paper", "validation", "selected_step", "baseline",
            "skipped_steps", "history", "evaluations", "timings_s", "tuned", "frozen",
            "samples", "optimizer", "surrogate", "gains_paper", "gains_tuned", "gains_final",
            "gains_baseline", "seed", "n_train", "n_val", "steps", "t_final")  # fmt: skip
    return {k: s[k] for k in keep}


def main():
    args = parse_args(
        __doc__.splitlines()[0],
        "out/tune_lv",
        extra,
        smoke_sets=("samples", "val_samples", "steps", "t_final"),
    )
    if args.memory_probe:
        print(json.dumps(memory_probe(args.t_final, args.samples, args.flat)))
        return
    # The smoke run integrates by explicit Euler: it halves the compile time that dominates it.
    integrator = "euler" if args.smoke else "rk4"
    if args.smoke:
        args.samples, args.val_samples, args.steps, args.t_final = 4, 8, 2, 3.0
    sc = js.scenarios.get("lv-multi-fault", t_final=args.t_final, integrator=integrator)
    t0 = time.perf_counter()
    res = js.tune(
        sc,
        n_train=args.samples,
        n_val=args.val_samples,
        steps=args.steps,
        seed=args.seed,
        objective="cvar95:iae",
        learning_rate=args.lr,
        eps=(1e-3, 1e-5),
        eval_every=1 if args.smoke else 4,
        val_history=min(args.val_samples, 256),
        metrics=METRICS,
        progress=True,
    )
    wall = time.perf_counter() - t0
    out = args.out
    (out / "results.json").unlink(missing_ok=True)  # a rerun replaces the study's results
    res.save(out)  # gains.json (and the API's results.json, extended below)
    memory = None if args.smoke else measure_memory(args.t_final, args.samples)
    v = res.validation
    chat_p, chat_t = v["paper"]["tv_rate_mean"], v["tuned"]["tv_rate_mean"]
    iae_p, iae_t = v["paper"]["iae_cvar95"], v["tuned"]["iae_cvar95"]
    aim = {
        "cvar95_iae_reduction_pct": 100 * (iae_p - iae_t) / iae_p,
        "chattering_tv_rate_paper": chat_p,
        "chattering_tv_rate_tuned": chat_t,
        "met": bool(iae_t <= 0.7 * iae_p and chat_t <= chat_p),
    }
    beats_baseline = (
        v["tuned"]["objective"] < v["baseline"]["objective"] if "baseline" in v else None
    )
    data = {
        "scenario": sc.name,
        "controller": sc.controller.name,
        "smoke": args.smoke,
        **common_results(res),
        "aim_30pct_cvar95_iae_no_more_chattering": aim,
        "tuned_beats_baseline": beats_baseline,
        "wall_time_s": wall,
        "memory_one_step": memory,
    }
    write_json(out / "results.json", data)
    figs = figures(res, out)
    report(out, res, data, figs, args)
    print(f"report: {out / 'report.md'}")


def report(out, res, data, figs, args):
    d = res.paired
    mem = data["memory_one_step"]
    aim = data["aim_30pct_cvar95_iae_no_more_chattering"]
    lines = [
        f"# Tuning adaptive-sta on lv-multi-fault ({'smoke' if args.smoke else 'full'} run)",
        "",
        f"Objective: {res.objective.describe(res.scales)}.",
        "",
        f"Samples (seed {res.seed}): validation = Monte-Carlo samples [0, {res.n_val}), training "
        f"= [{res.n_val}, {res.n_val + res.n_train}) (fixed batch). Horizon {args.t_final:g} s "
        f"(dt 1 ms). {res.steps} steps of {res.optimizer} on log-gains; surrogate tanh(s/ε), ε "
        f"annealed {res.history['eps'][0]:.3g} → {res.history['eps'][-1]:.3g} rad/s; selected "
        f"iterate: step {res.selected_step} (best true-controller training score). Every "
        "validation number is the true (sign) law.",
        "",
        "## Held-out result",
        "",
        md_table(
            [
                "gains",
                "objective [bootstrap 95 %]",
                "CVaR95 IAE",
                "mean IAE",
                "mean chattering tv_rate [rad/s]",
                "diverged",
                "success",
            ],
            validation_rows(res),
        ),  # fmt: skip
        "",
        f"Tuned − paper (paired, common random numbers): {d['objective_difference']:+.4g} "
        f"[{d['objective_difference_ci95'][0]:+.4g}, {d['objective_difference_ci95'][1]:+.4g}] "
        f"(bootstrap 95 %), **{res.improvement_pct:.1f} % lower**; per-sample mean difference "
        f"{d['per_sample']['mean']:+.4g} [{d['per_sample']['ci'][0]:+.4g}, "
        f"{d['per_sample']['ci'][1]:+.4g}], tuned better on "
        f"{100 * d['per_sample']['share_a_better']:.1f} % of the samples.",
        "",
        "Aim (30 % lower CVaR95 of IAE at no more chattering): CVaR95 IAE "
        f"{aim['cvar95_iae_reduction_pct']:.1f} % lower, chattering "
        f"{aim['chattering_tv_rate_tuned']:.4g} vs {aim['chattering_tv_rate_paper']:.4g} rad/s: "
        f"**{'met' if aim['met'] else 'not met'}**.",
        "",
    ]
    if res.baseline:
        b = res.baseline
        lines += [
            f"Baseline: {b['method']}, {b['rollouts']} rollouts ({b['candidates']} candidates, "
            f"{b['generations']} full generations) = the tuner's {res.rollouts_used}. Tuned − "
            f"baseline: [{d['tuned_minus_baseline_ci95'][0]:+.4g}, "
            f"{d['tuned_minus_baseline_ci95'][1]:+.4g}] (bootstrap 95 %): the gradient "
            f"**{'beats' if data['tuned_beats_baseline'] else 'does not beat'}** CMA-ES at equal "
            "rollouts. (A gradient rollout is a reverse pass, several forward ones in time: "
            f"tuning took {res.timings['tuning']:.0f} s, the baseline "
            f"{res.timings['baseline']:.0f} s.)",
            "",
        ]  # fmt: skip
    lines += [
        *gains_and_figures(res, figs),
    ]
    if mem and "error" not in mem:
        c, f = mem["checkpointed"], mem["flat_scan"]
        lines += [
            "## Memory of one tuning step",
            "",
            f"One gradient of the objective over the {c['batch']} training samples × "
            f"{c['t_final']:g} s ({int(c['t_final'] * 1000)} steps), in a fresh process: peak RSS "
            f"**{c['peak_rss_bytes'] / 2**20:.0f} MiB** (compile included; "
            f"{c['rss_before_bytes'] / 2**20:.0f} MiB before it); XLA's temporaries of the "
            f"gradient program **{c['temp_bytes'] / 2**20:.1f} MiB** with the checkpointed scan "
            f"vs **{f['temp_bytes'] / 2**20:.0f} MiB** for the same program with one flat scan "
            f"(compiled, not run). Compile {c['compile_s']:.0f} s, then a step "
            f"{c['step_s']:.1f} s.",
            "",
        ]
    lines += [
        "## Timings",
        "",
        ", ".join(f"{k} {v:.1f} s" for k, v in res.timings.items())
        + f"; whole study {data['wall_time_s']:.0f} s (2-core CPU, shared).",
        "",
        "Re-check on samples of your own (a seed the tuner never used):",
        "",
        f"    jaxsmc montecarlo lv-multi-fault --gains {out / 'gains.json'} --samples 1024 --seed 7"
        + "".join(f" --set {x}" for x in js.scenarios.settings(res.scenario)),
        "",
    ]
    (out / "report.md").write_text("\n".join(lines))


if __name__ == "__main__":
    command(main)
