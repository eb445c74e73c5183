"""Rare-event failure probabilities of two closed loops (issue 33; docs/robustness.md).

    python studies/rare_events.py [--smoke] [--out DIR]

- The flexible arm (``flexarm-regulation``, 1 s): failure when the IAE of θ11 exceeds ``T_ARM``
  (about 1e-4), brute-force Monte Carlo over ``N_BRUTE`` samples beside subset simulation and
  importance sampling at FORM's design point: is the brute-force value inside their intervals,
  and at what fraction of its rollouts?
- The launch vehicle (``lv-multi-fault``, adaptive super-twisting with its engine faults, 60 s):
  failure when the roll attitude error peaks above ``T_LV`` rad, where brute force cannot go;
  subset simulation, which moves the discrete fault inputs (engine, kind, sign) through their
  unit coordinates, with its coefficient of variation, wall time and the failure point's inputs.

Writes DIR/results.json (each estimate's ``summary()`` and wall time), DIR/report.md and, per
system, the reliability report folder (``DIR/<system>/``: levels figure, the failure point's
closed loop beside the nominal).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import command, md_table, parse_args, write_json  # noqa: E402

import jaxsmc as js  # noqa: E402
from jaxsmc.reporting.reliability_report import write_reliability_report  # noqa: E402

T_ARM = 0.0675  # rad·s: IAE of θ11 over 1 s
#: rad: peak roll attitude error over the 60 s flight (pilot runs: 1.2e-4 at 0.08, 5e-8 at 0.13)
T_LV = 0.10
FULL = dict(n_brute=1_000_000, n_arm=1000, n_lv=3000, t_lv=T_LV)
#: Smoke sizes check the path, not the accuracy: at 100 samples a level subset simulation has 10
#: chains and reads the arm's 1e-4 as ~5e-6 (biased low), and stalls on the launch vehicle's
#: 1e-5, so the smoke's launch-vehicle threshold is one of ~1e-2.
SMOKE = dict(n_brute=20_000, n_arm=100, n_lv=100, t_lv=0.03)


def _timed(fn, **kw):
    t = time.perf_counter()
    res = fn(**kw)
    return res, time.perf_counter() - t


def main() -> int:
    args = parse_args(__doc__.splitlines()[0], "out/rare_events")
    size = SMOKE if args.smoke else FULL
    out: Path = args.out
    results, rows = {"sizes": size}, []

    arm = js.scenarios.get("flexarm-regulation", t_final=1.0)
    fail = f"iae[0] > {T_ARM:g}"
    runs = {
        "mc": dict(method="mc", n=size["n_brute"], seed=11),
        "subset": dict(method="subset", n=size["n_arm"], seed=1),
        "importance": dict(
            method="importance", n=size["n_arm"], seed=1, starts=0, tol=1e-2, max_iter=20
        ),  # fmt: skip
    }
    arm_res = {}
    for name, kw in runs.items():
        res, wall = _timed(js.failure_probability, target=arm, fail=fail, **kw)
        arm_res[name] = res
        results.setdefault("arm", {})[name] = {**res.summary(), "wall_s": wall}
        print(f"arm {name}: P_f = {res.p:.3g} [{res.ci[0]:.3g}, {res.ci[1]:.3g}], "
              f"{res.calls} rollouts, {wall:.1f} s")  # fmt: skip
    brute = arm_res["mc"]
    for name in ("mc", "subset", "importance"):
        r = arm_res[name]
        covers = "" if name == "mc" else ("yes" if r.ci[0] <= brute.p <= r.ci[1] else "no")
        rows.append(["arm", name, r.p, f"[{r.ci[0]:.3g}, {r.ci[1]:.3g}]", r.cov, r.calls,
                     f"{100 * r.calls / brute.n:.2f} %", covers,
                     results["arm"][name]["wall_s"]])  # fmt: skip
    write_reliability_report(arm_res["subset"], out / "arm")

    lv = js.scenarios.get("lv-multi-fault")
    t_lv = size["t_lv"]
    res, wall = _timed(js.failure_probability, target=lv, fail=f"peak[0] > {t_lv:g}",
                       method="subset", n=size["n_lv"], seed=2)  # fmt: skip
    results["lv"] = {"subset": {**res.summary(), "wall_s": wall}}
    rows.append(["lv", "subset", res.p, f"[{res.ci[0]:.3g}, {res.ci[1]:.3g}]", res.cov,
                 res.calls, "", "", wall])  # fmt: skip
    write_reliability_report(res, out / "lv")
    print(f"lv subset: P_f = {res.p:.3g} [{res.ci[0]:.3g}, {res.ci[1]:.3g}], cov {res.cov:.2f}, "
          f"{res.calls} rollouts, {wall:.1f} s")  # fmt: skip

    write_json(out / "results.json", results)
    header = ["system", "method", "P_f", "95 % interval", "CoV", "rollouts",
              "of brute force", "brute force inside", "wall (s)"]  # fmt: skip
    text = [
        "# Rare-event failure probabilities",
        "",
        f"Arm: failure when {fail} (flexarm-regulation, 1 s); launch vehicle: failure when "
        f"peak[0] > {t_lv:g} rad (lv-multi-fault, adaptive-sta, 60 s). A diverged sample is a "
        "failure." + (" **Smoke sizes.**" if args.smoke else ""),
        "",
        md_table(header, rows),
        "",
        "Reports: [arm](arm/report.md), [launch vehicle](lv/report.md).",
    ]
    (out / "report.md").write_text("\n".join(text) + "\n")
    print(f"wrote {out / 'report.md'}")
    return 0


if __name__ == "__main__":
    command(main)
