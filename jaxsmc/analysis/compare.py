"""Controller comparison on common random numbers: every controller meets the same samples, so
differences are paired (sample by sample) and their intervals are far tighter than those of two
independent means."""

from __future__ import annotations

import dataclasses

from jaxsmc import scenarios as registry
from jaxsmc.analysis.montecarlo import _differences, check_run_size, monte_carlo, prepare, study
from jaxsmc.sim.dispersion import as_sampler
from jaxsmc.sim.keys import check_seed
from jaxsmc.sim.scenario import expect_scenario
from jaxsmc.stats import paired_difference, paired_proportion_difference

__all__ = ["compare", "Comparison"]


@dataclasses.dataclass
class Comparison:
    """``results[controller]``: MonteCarloResult on the same samples; ``baseline``: the controller
    others are compared against."""

    results: dict
    baseline: str

    def paired(self, metric: str = "iae", level: float = 0.95) -> dict:
        """For each controller c ≠ baseline: mean of metric(c) − metric(baseline) over the samples
        where neither diverged, with its Student-t interval (``stats.paired_difference``; negative:
        c is better)."""
        base = self.results[self.baseline]
        out = {}
        for name, mc in self.results.items():
            if name == self.baseline:
                continue
            ok = ~mc.failed & ~base.failed
            out[name] = paired_difference(mc.total(metric)[ok], base.total(metric)[ok], level)
        return out

    def paired_success(self, level: float = 0.95) -> dict:
        """Difference of success rates (c − baseline), paired per sample, with Newcombe's
        interval (``stats.paired_proportion_difference``)."""
        base = self.results[self.baseline].success
        return {
            name: paired_proportion_difference(mc.success, base, level)
            for name, mc in self.results.items()
            if name != self.baseline
        }

    def table(self, metric: str = "iae") -> str:
        rows = [
            "| controller | success | mean "
            + metric
            + f" | Δ vs {self.baseline} (95 % t-interval) | "
            "share of samples better |",
            "|---|---|---|---|---|",
        ]
        paired = self.paired(metric)
        for name, mc in self.results.items():
            v = mc.total(metric)[~mc.failed]
            mean = f"{v.mean():.4g}" if v.size else "— (all diverged)"
            if name == self.baseline:
                rows.append(f"| {name} | {mc.success.mean():.3f} | {mean} | (baseline) | |")
            elif not paired[name]["n"]:
                rows.append(
                    f"| {name} | {mc.success.mean():.3f} | {mean} | no sample where "
                    "neither diverged | |"
                )
            else:
                d = paired[name]
                rows.append(
                    f"| {name} | {mc.success.mean():.3f} | {mean} | "
                    f"{d['mean']:+.4g} [{d['ci'][0]:+.4g}, {d['ci'][1]:+.4g}] | "
                    f"{d['share_a_better']:.3f} |"
                )
        return "\n".join(rows)

    def summary(self, metric: str = "iae") -> dict:
        """Each controller's ``MonteCarloResult.summary()`` and the paired differences against
        the baseline, of ``metric`` (``paired``) and of the success rate (``paired_success``)."""
        return {
            "baseline": self.baseline,
            "metric": metric,
            "controllers": {name: mc.summary() for name, mc in self.results.items()},
            "paired": self.paired(metric),
            "paired_success": self.paired_success(),
        }


def _samples_seen(sc, sampler, n, seed) -> dict:
    """What decides each sample, but for the controller and its gains (``study``)."""
    out = study(sc, sampler, n, seed, 0, None, program=False)  # the program holds the law
    out = {
        k: v for k, v in out.items() if k not in ("controller", "gains", "chunk_size", "metrics")
    }
    out["digests"] = {k: v for k, v in out["digests"].items() if "gains" not in k}
    return out


def compare(
    scenario,
    controllers=None,
    n: int = 1024,
    seed: int = 0,
    baseline: str | None = None,
    scenarios: dict | None = None,
    on_result=None,
    **kwargs,
) -> Comparison:
    """Run ``controllers`` (default: all of the scenario's) on the same ``n`` samples.

    ``baseline`` defaults to the scenario's own controller (the paper's); kwargs go to monte_carlo
    (``out`` is taken as a parent folder: one subfolder per controller). The scenario's own
    controller runs with the scenario's gains (as set by the user); every other controller with
    its default gains for the scenario's task. Pass ``scenarios`` ({name: Scenario}) to give each
    controller a scenario of its own (e.g. with its own gain overrides). ``on_result(mc)`` is
    called as each controller's result arrives (the command line prints it).
    """
    sc = expect_scenario(scenario)
    given = dict(scenarios or {})
    names = list(controllers) if controllers else list(given) or [c for c, _ in sc.controllers]
    for c in names:
        sc.controller_named(c)
    baseline = baseline or (sc.controller.name if sc.controller.name in names else names[0])
    if baseline not in names:
        raise ValueError(f"baseline {baseline!r} is not among the compared controllers {names}")
    runs = {c: given.get(c, sc.replace(controller=c)) for c in names}
    for c, s in runs.items():
        if s.controller.name != c:
            raise ValueError(f"scenarios[{c!r}] runs controller {s.controller.name!r}, not {c!r}")
    # Every argument is checked before the first rollout: a bad one costs no simulation.
    check_run_size(n, kwargs.get("chunk_size"))
    check_seed(seed)
    sampler = kwargs.pop("sampler", None)
    sampler = as_sampler(sampler if sampler is not None else registry.sampler(sc.name))
    for s in runs.values():
        prepare(s, sampler)
    common = {c: _samples_seen(s, sampler, n, seed) for c, s in runs.items()}
    for c in names:
        if common[c] != common[baseline]:
            why = "; ".join(_differences(common[baseline], common[c]))
            raise ValueError(
                f"scenarios[{c!r}] is not the baseline {baseline!r}'s scenario but for its "
                f"controller and gains ({why}): its samples would not be the same, so the "
                "comparison would not be paired"
            )
    out = kwargs.pop("out", None)
    results = {}
    for c, s in runs.items():
        sub = None if out is None else f"{out}/{c}"
        results[c] = monte_carlo(s, n=n, seed=seed, out=sub, sampler=sampler, **kwargs)
        if on_result is not None:
            on_result(results[c])
    return Comparison(results, baseline)
