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
# # Quickstart: one scenario from a single run to a robustness study
#
# scenario → simulate → Monte Carlo → summary → plot → compare → sensitivity, on paper D's
# two-link flexible arm (`flexarm-regulation`). Set `SMOKE = True` (the tests do, through
# `JAXSMC_SMOKE`) for a seconds-long run.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import jaxsmc as js

js.use_cpu_cores()  # one XLA host device per core: call it first, before any JAX computation

SMOKE = bool(os.environ.get("JAXSMC_SMOKE"))
T_FINAL = 2.0 if SMOKE else 10.0  # s
N = 16 if SMOKE else 1024  # Monte-Carlo samples

# %% [markdown]
# ## 1. A scenario: plant, controller, gains, reference, horizon — one object
# `js.scenarios.names()` lists them; `get(name, controller=..., **settings)` returns one, with any
# setting changed by name (the same keys as `jaxsmc simulate NAME --set key=value`).

# %%
print(js.scenarios.names())
sc = js.scenarios.get("flexarm-regulation", t_final=T_FINAL)
print(js.scenarios.describe(sc.name))
print("controller:", sc.controller.name, "of", [name for name, _ in sc.controllers])
print("states:", sc.plant.state_names)
print("errors the metrics integrate:", sc.plant.error_names)

# %% [markdown]
# ## 2. One run: how fast does ASOSMC bring both drives and links to rest?

# %%
tr = js.simulate(sc, log_every=10)  # log every 10th step (10 ms)
print(f"asosmc IAE per error component [rad·s]: {np.round(tr.metrics['iae'], 5)}")
fig, (a, b) = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
for i, name in enumerate(sc.plant.error_names):
    a.plot(tr.t, np.rad2deg(tr.e[:, i]), label=name)
a.set_ylabel("error [deg]")
a.set_title(f"flexarm-regulation, {sc.controller.name}, nominal plant")
a.legend(ncol=2)
b.plot(tr.t, tr.u[:, 0], label="drive 1 current I1")
b.plot(tr.t, tr.u[:, 1], label="drive 2 current I2")
b.set_ylabel("motor current [A]")
b.set_xlabel("time [s]")
b.legend()
fig.tight_layout()

# %% [markdown]
# ## 3. Monte Carlo: the same loop over the scenario's dispersion
# What is dispersed (±20 % inertias, stiffnesses, dampings; disturbance amplitude and phase;
# initial angles; sensor noise), each sample drawn from `fold_in(seed, i)`:

# %%
for path, law, unit, doc in js.scenarios.sampler(sc.name).table():
    print(f"{path:24s} {law:28s} {unit:4s} {doc}")

# %%
mc = js.monte_carlo(sc, n=N, seed=0, progress=False)
iae = mc.total("iae")  # per sample, summed over the four error components (NaN: diverged)
print(f"mean IAE over the {np.sum(~mc.failed)} of {mc.n} samples that did not diverge: "
      f"{iae[~mc.failed].mean():.4g} rad·s")  # fmt: skip

# %% [markdown]
# ## 4. Summary: success rate with its interval, and percentiles of every metric

# %%
summary = mc.summary()
ok = summary["success"]
print(f"success {ok['count']}/{mc.n} = {ok['rate']:.3f}, Wilson 95 % {np.round(ok['wilson95'], 3)}")
print("criterion:", ok["criterion"])
for comp, stats in summary["metrics"]["iae"].items():
    print(f"IAE {comp:8s} p50 {stats['p50']:.4g}  p95 {stats['p95']:.4g}  max {stats['worst']:.4g}")

# %% [markdown]
# ## 5. Plot: how spread is the IAE, and does a stiffer link help?
# `mc.inputs` holds every sample's drawn inputs by path, beside `mc.metrics`.

# %%
ks1 = mc.inputs["params.Ks1"]  # the drawn value: for a "scale" entry, the factor on the nominal
fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8))
a.hist(iae[~mc.failed], bins=20, label=f"{sc.controller.name}, {mc.n} samples")
a.set_xlabel("IAE, sum over components [rad·s]")
a.set_ylabel("samples")
a.set_title("Distribution of the IAE over the dispersion")
a.legend()
b.scatter(ks1, iae, s=10, label="one sample")
b.set_xlabel("link-1 stiffness Ks1 / nominal Ks1 [-]")
b.set_ylabel("IAE [rad·s]")
b.set_title("IAE against the link-1 stiffness")
b.legend()
fig.tight_layout()

# %% [markdown]
# ## 6. Compare: ASOSMC against classical SMC on the same samples
# Common random numbers: each sample meets both controllers, so the difference is paired and its
# interval is tight. Δ < 0: better than the baseline (the scenario's own controller).

# %%
cmp = js.compare(sc, controllers=["asosmc", "smc"], n=N, seed=0, progress=False)
print(cmp.table("iae"))
base, other = cmp.results["asosmc"].total("iae"), cmp.results["smc"].total("iae")
ran = ~np.isnan(base) & ~np.isnan(other)  # total() is NaN for a diverged sample
print(f"{np.sum(~ran)} of {N} samples diverged under one controller (left out of the plot)")
base, other = base[ran], other[ran]
fig, ax = plt.subplots(figsize=(5, 4.5))
ax.scatter(base, other, s=10, label="one sample")
lim = [min(base.min(), other.min()), max(base.max(), other.max())]
ax.plot(lim, lim, "k--", label="equal IAE")
ax.set_xlabel("ASOSMC IAE [rad·s]")
ax.set_ylabel("SMC IAE [rad·s]")
ax.set_title("Paired IAE: above the line, ASOSMC is better")
ax.legend()
fig.tight_layout()

# %% [markdown]
# ## 7. Sensitivity: which uncertain input drives the IAE?
# ∂IAE/∂input by `jax.grad` through the whole closed loop, times each input's standard
# deviation, beside a regression on the same samples. A sign switching has no useful derivative,
# so the gradient runs on the tanh surrogate of every sign term (width: the controller's own).

# %%
# the smoke run differentiates a shorter horizon with explicit Euler (compiles in half the time)
T_SENS, INTEGRATOR = (2.0, "euler") if SMOKE else (T_FINAL, "rk4")
smooth = js.scenarios.get(
    "flexarm-regulation", t_final=T_SENS, integrator=INTEGRATOR, switching="tanh"
)
disp = js.scenarios.sampler(sc.name)
sens = js.sensitivity(smooth, disp, n=8 if SMOKE else 256, seed=0, metric="iae", chunk_size=8)
top = np.argsort(-np.abs(sens.gradient_index))[:6][::-1]
y = np.arange(top.size)
fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.5), sharey=True)
a.barh(y, sens.gradient_index[top], label="mean ∂IAE/∂v · σ(v)")
a.set_yticks(y, [sens.names[i] for i in top])
a.set_xlabel("change of IAE per 1 σ of the input [rad·s]")
a.set_title(f"Gradient index (tanh switching, {T_SENS:g} s, {INTEGRATOR})")
a.legend()
b.barh(y, sens.rank_correlation[top], color="tab:orange", label="Spearman ρ(v, IAE)")
b.set_xlabel("rank correlation [-]")
b.set_xlim(-1, 1)
b.set_title(f"Rank correlation, same {sens.metric.size} samples")
b.legend()
fig.tight_layout()
print("ranking by gradient:", sens.ranking()[:4])

# %% [markdown]
# ## Next
# - The same from the shell: `jaxsmc montecarlo flexarm-regulation --samples 4096 --controllers
#   all --out runs/arm --sensitivity 256` writes a report (`report.md`, figures, CSVs).
# - Gains tuned by gradient and judged on held-out samples: `js.tune` (notebooks/tuning.py).
# - Your own plant and controller: `docs/extending.md` and notebooks/bring_your_own_plant.py.
