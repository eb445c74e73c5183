"""What a tuning found and how it was judged: ``TuneResult`` (its headline, results.json and
gains.json), and the judging itself — the true controller on validation samples the tuner never saw
(``validate``, the Monte-Carlo path) and every gain set against the paper's on those same samples
(``held_out``: bootstrap intervals, paired differences on common random numbers).
"""

from __future__ import annotations

import dataclasses
import json
import math
import shlex
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmc import scenarios
from jaxsmc.analysis.gain_space import REASONS, GainSpace
from jaxsmc.analysis.objectives import TuneObjective
from jaxsmc.analysis.surrogate import training_law
from jaxsmc.gains import gains_to_json, save_gains
from jaxsmc.sim.batch import run_batch
from jaxsmc.sim.scenario import Scenario
from jaxsmc.stats import paired_difference, wilson_interval
from jaxsmc.storage import write_atomic
from jaxsmc.version import versions

__all__ = ["TuneResult", "validate", "held_out", "jsonable", "FORMAT"]

#: The format of results.json (its ``format``).
FORMAT = "jaxsmc-tune/1"


@dataclasses.dataclass
class TuneResult:
    """What ``tune`` found and how it was judged (``summary()`` is the JSON of results.json).

    ``gains_paper``/``gains_tuned``/``gains_final``/``gains_baseline``: gains objects of the
    controller (the scenario's own switching); ``validation[name]``: objective, bootstrap interval,
    per-sample penalised values, failures and the mean of each term on the validation samples;
    ``paired``: tuned − paper on common random numbers; ``history``: per step and per selection
    score; ``skipped``: (step, reason) of every step not applied.
    """

    scenario: Scenario
    objective: TuneObjective
    scales: np.ndarray
    space: GainSpace
    seed: int
    n_train: int
    n_val: int
    steps: int
    fresh: bool
    gains_paper: object
    gains_tuned: object
    gains_final: object
    selected_step: int
    history: dict
    evals: dict
    skipped: list
    rollouts_used: int
    validation: dict
    paired: dict
    baseline: dict | None
    timings: dict
    optimizer: str
    surrogate: str | None
    gains_baseline: object = None
    backtracked: list = dataclasses.field(default_factory=list)
    stopped: dict | None = None
    selection: str = "fewest-failures"

    @property
    def regression(self) -> str | None:
        """Why the tuning is a regression whatever its objective says: the tuned gains diverge on
        more validation samples than the paper's (None when they do not)."""
        p, t = (self.validation[k]["failed"] for k in ("paper", "tuned"))
        if t > p:
            return (
                f"the tuned gains diverge on {t} of {self.n_val} validation samples, the "
                f"starting gains on {p}"
            )
        return None

    def training_law(self) -> dict:
        """The switching the gradient steps trained, the one deployed, whether they are one."""
        return training_law(self.gains_paper, self.surrogate, self.history["eps"] or [1.0])

    @property
    def improvement_pct(self) -> float:
        """100 (paper − tuned) / paper on the validation objective; NaN for a ``regression`` (a
        tuning that made failures more frequent is no improvement) or a paper's objective of 0."""
        p, t = self.validation["paper"]["objective"], self.validation["tuned"]["objective"]
        if self.regression or not p:
            return float("nan")
        return 100.0 * (p - t) / p

    def headline(self) -> str:
        """The result in a few lines: the objective, what was tuned and what held (with why),
        the law trained and the one deployed, and the divergence (and success) rate with
        their 95 % intervals for the paper's, the tuned and the baseline gains, side by side, on
        the validation samples; the verdict; every rejected or skipped step."""
        sc, v = self.scenario, self.validation
        rule = (
            "the lowest objective"
            if self.selection == "objective"
            else "fewest diverged training samples first, then the lowest objective"
        )
        lines = [
            f"{sc.name} / {sc.controller.name}: {self.objective.describe(self.scales)}",
            f"  {self.space.describe()}",
            f"  {self.training_law()['text']}",
            f"  validation samples [0, {self.n_val}) of seed {self.seed}, training "
            f"[{self.n_val}, {self.n_val + self.n_train}); {self.rollouts_used} rollouts; "
            f"selected: step {self.selected_step} ({rule})",
        ]
        for name in ("paper", "tuned", "baseline"):
            if name not in v:
                continue
            r = v[name]
            lo, hi = r["ci95"]
            flo, fhi = r["failed_ci95"]
            line = (
                f"  {name:8s} {r['objective']:.4g} (bootstrap 95 % [{lo:.4g}, {hi:.4g}]); "
                f"diverged {r['failed']}/{self.n_val} = {100 * r['failed'] / self.n_val:.1f} % "
                f"(Wilson 95 % [{100 * flo:.1f}, {100 * fhi:.1f}] %)"
            )
            if "success_rate" in r:
                slo, shi = r["success_ci95"]
                line += (
                    f"; success {100 * r['success_rate']:.1f} % "
                    f"[{100 * slo:.1f}, {100 * shi:.1f}] %"
                )
            lines.append(line)
        d = self.paired
        lo, hi = d["objective_difference_ci95"]
        change = f"  tuned − paper {d['objective_difference']:+.4g} [{lo:+.4g}, {hi:+.4g}]: "
        pct = self.improvement_pct
        if self.regression:
            change += f"REGRESSION, not an improvement: {self.regression}"
        elif not math.isfinite(pct):
            change += "no relative change (the paper's objective is 0)"
        else:
            change += f"{abs(pct):.1f} % {'lower' if pct >= 0 else 'higher'}"
        lines.append(change)
        for b in self.backtracked:
            lines.append(
                f"  step {b['step']}: every training sample diverged after it; "
                + (f"retried at 1/{2 ** b['halvings']} of it" if b["scale"] else "rejected")
            )
        if self.stopped:
            lines.append(f"  stopped: {self.stopped['reason']}")
        if self.skipped:
            lines.append(
                f"  {len(self.skipped)} step(s) skipped (non-finite gradient): "
                + ", ".join(str(s["step"]) for s in self.skipped)
            )
        return "\n".join(lines)

    def scenario_with(self, which: str = "tuned") -> Scenario:
        """The scenario with the ``which`` gains (paper, tuned, final, baseline)."""
        return self.scenario.replace(gains=getattr(self, f"gains_{which}"))

    def summary(self) -> dict:
        """The JSON of results.json: the samples, the objective, what was tuned and held, the
        validation, the paired differences, the history and every gain set."""
        sc = self.scenario
        val = {
            k: {kk: vv for kk, vv in v.items() if kk != "values" and not kk.endswith("_per_sample")}
            for k, v in self.validation.items()
        }
        return {
            "format": FORMAT,
            "versions": versions(),  # what the numbers were computed with, as a study's manifest
            "scenario": sc.name,
            "controller": sc.controller.name,
            "plant": sc.plant.name,
            "t_final": sc.t_final,
            "seed": self.seed,
            "samples": {
                "validation": [0, self.n_val],
                "training": [self.n_val, self.n_val + self.n_train],
                "fresh_batches": self.fresh,
            },
            "n_train": self.n_train,
            "n_val": self.n_val,
            "steps": self.steps,
            "objective": self.objective.describe(self.scales),
            "objective_spec": self.objective.spec,
            "objective_scales": dict(zip(self.objective.names, map(float, self.scales))),
            "optimizer": self.optimizer,
            "surrogate": self.surrogate,
            "tuned": list(self.space.names),
            "frozen": list(self.space.frozen),
            "held": {REASONS[k]: v for k, v in self.space.held().items()},
            "training_law": {k: v for k, v in self.training_law().items() if k != "text"},
            "val_objective_paper": self.validation["paper"]["objective"],
            "val_objective_tuned": self.validation["tuned"]["objective"],
            "val_objective_baseline": (
                self.validation["baseline"]["objective"] if "baseline" in self.validation else None
            ),
            "improvement_pct": self.improvement_pct,
            "regression": self.regression,
            "headline": self.headline().splitlines(),
            "failure_penalty": {
                "value": self.objective.failure,
                "reference": self.objective.reference or "stated",
            },
            "selection": self.selection,
            "paired_tuned_minus_paper": self.paired,
            "validation": val,
            "selected_step": self.selected_step,
            "rollouts_used": self.rollouts_used,
            "baseline": self.baseline,
            "skipped_steps": self.skipped,
            "backtracked_steps": self.backtracked,
            "stopped": self.stopped,
            "history": self.history,
            "evaluations": self.evals,
            "timings_s": self.timings,
            "gains_paper": gains_to_json(self.gains_paper),
            "gains_tuned": gains_to_json(self.gains_tuned),
            "gains_final": gains_to_json(self.gains_final),
            "gains_baseline": (
                gains_to_json(self.gains_baseline) if self.gains_baseline is not None else None
            ),
        }

    def save(self, out) -> dict:
        """Write ``out/results.json`` and ``out/gains.json`` (the tuned gains); returns paths."""
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        data = self.summary()
        results = write_atomic(out / "results.json", json.dumps(jsonable(data), indent=2) + "\n")
        info = {
            "objective": data["objective"],
            "seed": self.seed,
            "validation_samples": data["samples"]["validation"],
            "training_samples": data["samples"]["training"],
            "val_objective_paper": data["val_objective_paper"],
            "val_objective_tuned": data["val_objective_tuned"],
            "recheck": f"jaxsmc montecarlo {self.scenario.name} --gains {out / 'gains.json'} "
            + "".join(f"--set {shlex.quote(x)} " for x in scenarios.settings(self.scenario))
            + "--samples N --seed S (S != the tuning seed for samples it never saw)",
        }
        gains = save_gains(out / "gains.json", self.gains_tuned, self.scenario, info=info)
        return {"results": results, "gains": gains}


def jsonable(obj):
    """``obj`` with every array a (nested) list, every key a string and every non-finite float
    JSON can hold (NaN: None, ±inf: "inf"/"-inf")."""
    if isinstance(obj, dict):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, (np.ndarray, np.generic)) or hasattr(obj, "__array__"):
        a = np.asarray(obj)
        return jsonable(a.tolist()) if a.ndim else jsonable(a.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


def validate(sc, *, sampler, key, n_val, obj, scales, metrics=None, devices=None) -> dict:
    """True-controller objective ``obj`` (its terms over ``scales``, the failure penalty) of ``sc``
    on validation samples [0, n_val) of ``key`` (the Monte-Carlo path: identical to
    ``monte_carlo(sc, n_val, seed)``): per-sample penalised values, the failures with their
    Wilson interval, the terms' mean and CVaR95, the success rate when the scenario has one."""
    res, _ = run_batch(sc.core(), sampler, key, np.arange(n_val), metrics=metrics, devices=devices)
    m = {k: jnp.asarray(v) for k, v in res.metrics.items()}
    terms = np.asarray(jax.vmap(obj.term_values)(m), dtype=np.float64)
    w = np.asarray([w for _, w in obj.terms])
    values = terms @ (w / np.asarray(scales, dtype=np.float64))
    failed = np.asarray(res.fail_step) >= 0
    pen = np.asarray(obj.penalty.penalised(jnp.asarray(values), jnp.asarray(failed)), np.float64)
    out = {
        "objective": obj.risk_of(pen),
        "values": pen,
        "failed": int(failed.sum()),
        "terms_mean": {
            n: float(terms[~failed, j].mean()) if (~failed).any() else None
            for j, n in enumerate(obj.names)
        },
        "terms_cvar95": {
            n: float(
                np.sort(terms[~failed, j])[-max(1, math.ceil(0.05 * (~failed).sum())) :].mean()
            )
            if (~failed).any()
            else None
            for j, n in enumerate(obj.names)
        },
    }
    for name in ("iae", "tv_rate"):
        if name in res.metrics:
            tot = np.asarray(res.metrics[name], np.float64).reshape(n_val, -1).sum(axis=1)
            out[f"{name}_mean"] = float(tot[~failed].mean()) if (~failed).any() else None
            out[f"{name}_cvar95"] = (
                float(np.sort(tot[~failed])[-max(1, math.ceil(0.05 * (~failed).sum())) :].mean())
                if (~failed).any()
                else None
            )
            out[f"{name}_per_sample"] = tot
    out["failed_ci95"] = list(wilson_interval(out["failed"], n_val))
    if sc.success is not None:
        ok = ~failed & np.asarray(sc.success(res.metrics), dtype=bool)
        out["success_rate"] = float(ok.mean())
        out["success_ci95"] = list(wilson_interval(int(ok.sum()), n_val))
    return out


def held_out(sc, sets, *, sampler, key, n_val, obj, scales, metrics=None, devices=None, seed=0):
    """(validation, paired): ``validate`` of every gain set of ``sets`` ({name: gains}: ``paper``
    and ``tuned`` first, then ``final``, ``baseline``) with a bootstrap interval (``ci95``; a gain
    set met twice runs once), and the paired differences on the same samples: tuned − paper
    (bootstrap of the difference and the per-sample paired mean), final/baseline − paper, tuned −
    baseline."""
    validation = {}
    done = []  # (gains, validation): a gain set met twice (tuned = final …) runs once
    for name, gains in sets.items():
        same = next((v for g, v in done if _same_gains(g, gains)), None)
        if same is None:
            same = validate(sc.replace(gains=gains), sampler=sampler, key=key, n_val=n_val,
                            obj=obj, scales=scales, metrics=metrics, devices=devices)  # fmt: skip
            same["ci95"] = obj.bootstrap(same["values"], seed=seed)
            done.append((gains, same))
        validation[name] = dict(same)
    pa, tu = validation["paper"]["values"], validation["tuned"]["values"]
    paired = {
        "objective_difference": validation["tuned"]["objective"] - validation["paper"]["objective"],
        "objective_difference_ci95": obj.bootstrap(pa, tu, seed=seed),
        "per_sample": paired_difference(tu, pa),
    }
    for name in ("final", "baseline"):
        if name in validation:
            paired[f"{name}_minus_paper_ci95"] = obj.bootstrap(
                pa, validation[name]["values"], seed=seed
            )
    if "baseline" in validation:
        paired["tuned_minus_baseline_ci95"] = obj.bootstrap(
            validation["baseline"]["values"], tu, seed=seed
        )
    return validation, paired


def _same_gains(a, b) -> bool:
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    return ta == tb and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))
