# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Gain tuning by gradient through the closed loop, judged on held-out samples
#
# `js.tune` optimises a controller's gains with optax on a robust objective (here CVaR95 of the
# IAE) over training samples of the scenario's dispersion. During training every sign(s) of the
# law is a tanh(s/ε) whose width ε is annealed towards the sign law; every number below is the
# **true** controller (the paper's sign law) on **validation** samples the tuner never saw,
# next to a CMA-ES baseline given the same number of rollouts. Set `SMOKE = True` (the tests do,
# through `JAXSMC_SMOKE`) for a seconds-long run.

# %%
import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import jaxsmc as js
from jaxsmc.metrics import Chattering, IntegralErrors
from jaxsmc.stats import cvar

js.use_cpu_cores()  # one XLA host device per core

SMOKE = bool(os.environ.get("JAXSMC_SMOKE"))
T_FINAL = 0.5 if SMOKE else 10.0
INTEGRATOR = "euler" if SMOKE else "rk4"  # the smoke run: explicit Euler compiles in half the time
N_TRAIN, N_VAL, STEPS = (4, 8, 2) if SMOKE else (32, 256, 20)
METRICS = (IntegralErrors(), Chattering())  # what the objective and the report read

# %% [markdown]
# ## Classical SMC on the flexible arm's regulation task
# Ten gains: the surfaces' c1..c4, a11, a12, a21, a22 and the switching gains k1, k2 (a11 and a21
# held: they only scale the surfaces), each tuned as log(gain), so it stays positive.

# %%
sc = js.scenarios.get(
    "flexarm-regulation", controller="smc", t_final=T_FINAL, integrator=INTEGRATOR
)
res = js.tune(
    sc,
    n_train=N_TRAIN,
    n_val=N_VAL,
    steps=STEPS,
    seed=0,
    objective="cvar95:iae",
    frozen=("a11", "a21"),
    bounds={"a12": (0.01, 0.9), "a22": (0.01, 0.9)},
    metrics=METRICS,
)
print(res.objective.describe(res.scales))
print(f"validation objective, paper's gains: {res.validation['paper']['objective']:.4g}")
print(f"validation objective, tuned gains:   {res.validation['tuned']['objective']:.4g}")
print(f"validation objective, CMA-ES:        {res.validation['baseline']['objective']:.4g}")
print(f"improvement {res.improvement_pct:.1f} %, {res.rollouts_used} rollouts each")

# %% [markdown]
# ## Training curve and held-out distributions
# The surrogate's objective (smooth law, annealed ε), the true controller on the training batch
# (what selects the returned iterate) and on validation samples (reported only).

# %%
fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.5))
h, ev = res.history, res.evals
a.plot(h["step"], h["train_surrogate"], ".-", label="training, surrogate")
a.plot(ev["step"], ev["train_true"], "o-", label="training, true controller")
a.plot(ev["step"], ev["val_true"], "s-", label="validation, true controller")
a.set_xlabel("step")
a.set_ylabel(res.objective.spec)
a.set_yscale("log")
a.set_title("Does the objective fall while tuning?")
a.legend(fontsize=7)
for name in ("paper", "tuned", "baseline"):
    x = np.sort(res.validation[name]["iae_per_sample"])
    b.plot(x, np.arange(1, x.size + 1) / x.size, label=name)
b.set_xlabel("IAE per validation sample [rad·s]")
b.set_ylabel("empirical CDF")
b.set_title("Held-out samples: paper's, tuned and CMA-ES gains")
b.legend(fontsize=7)
res.paired["objective_difference_ci95"]

# %% [markdown]
# ## The gains as a file, re-checked on samples of your own
# `DIR/gains.json` names its controller; `js.scenarios.get(NAME, gains=js.load_gains(FILE))` and
# `jaxsmc montecarlo NAME --gains FILE --seed S` run it. Seed 1 draws samples the tuner never saw.

# %%
folder = Path(tempfile.mkdtemp())
res.save(folder)
tuned = js.load_gains(folder / "gains.json")
check = js.scenarios.get("flexarm-regulation", gains=tuned, t_final=T_FINAL, integrator=INTEGRATOR)
for label, s in (("paper", res.scenario_with("paper")), ("tuned", check)):
    mc = js.monte_carlo(s, n=N_VAL, seed=1, progress=False, metrics=METRICS)
    iae = mc.total("iae")[~mc.failed]  # NaN for a diverged sample: counted apart
    print(f"seed 1, {label}: mean IAE {iae.mean():.4g}, CVaR95 IAE {cvar(iae):.4g}, "
          f"{mc.failed.sum()} diverged")  # fmt: skip
