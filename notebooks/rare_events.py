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
# # Rare events: the probability of failure where brute force cannot go
#
# A requirement is signed off on its failure probability, and the numbers that matter are small.
# `js.failure_probability` maps the dispersion's inputs to standard normals and estimates
# P[failure] by subset simulation (default), brute force, FORM, or importance sampling at
# FORM's design points, on the closed loop itself. Here: the flexible arm, where brute force is
# affordable to check against, then the launch vehicle with its engine faults. Set `SMOKE = True`
# (the tests do, through `JAXSMC_SMOKE`) for a minute-long run at sizes whose numbers mean
# little (docs/robustness.md, "Rare-event failure probability").

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import jaxsmc as js

js.use_cpu_cores()  # one XLA host device per core: call it first, before any JAX computation

SMOKE = bool(os.environ.get("JAXSMC_SMOKE"))
N_BRUTE = 20_000 if SMOKE else 1_000_000  # brute-force samples on the arm
N_LEVEL = 100 if SMOKE else 1000  # subset simulation: samples per level
T_ARM = 0.0675  # failure: IAE of θ11 over 1 s above this [rad·s]

# %% [markdown]
# ## 1. The arm: brute force against subset simulation
# Failure when the IAE of the first drive angle exceeds `T_ARM` over a 1 s regulation. Brute
# force needs ~10⁶ rollouts for a 10 % coefficient of variation at 1e-4; subset simulation
# walks there in levels of conditional probability 0.1, each seeded by the last.

# %%
sc = js.scenarios.get("flexarm-regulation", t_final=1.0)
fail = f"iae[0] > {T_ARM:g}"
brute = js.failure_probability(sc, fail=fail, method="mc", n=N_BRUTE, seed=11)
sub = js.failure_probability(sc, fail=fail, method="subset", n=N_LEVEL, seed=1)
for r in (brute, sub):
    print(
        f"{r.method:7s} P_f = {r.p:.3g}, 95 % interval [{r.ci[0]:.3g}, {r.ci[1]:.3g}], "
        f"{r.calls} rollouts"
    )

# %% [markdown]
# ## 2. The levels and the failure point
# Each level's threshold of the margin (failure at 0) and its conditional probability; the
# most probable failing sample found, by input name, replayed beside the nominal.

# %%
print("\n".join(sub.describe()))
fail_run, nominal = sub.replay(), js.simulate(sc)
fig, ax = plt.subplots(figsize=(8, 3))
ax.plot(nominal.t, np.rad2deg(nominal.e[:, 0]), label="nominal")
ax.plot(fail_run.t, np.rad2deg(fail_run.e[:, 0]), label="failure point")
ax.set_xlabel("t [s]")
ax.set_ylabel("θ11 error [deg]")
ax.legend()
plt.show()

# %% [markdown]
# ## 3. The launch vehicle, where brute force cannot go
# Paper A's adaptive super-twisting law with its engine faults (engine, kind and sign are
# discrete inputs: the chains move them through their unit coordinates). Failure when the roll
# error peaks above 0.1 rad over the 60 s flight; at full size this takes ~5 min on 2 cores for
# a CoV below 0.3 near 3e-6 (smoke: a threshold near 1e-2).

# %%
lv = js.scenarios.get("lv-multi-fault")
t_lv = 0.03 if SMOKE else 0.1
res = js.failure_probability(lv, fail=f"peak[0] > {t_lv:g}", method="subset",
                             n=N_LEVEL if SMOKE else 3000, seed=2)  # fmt: skip
print(f"launch vehicle: P_f = {res.p:.3g} [{res.ci[0]:.3g}, {res.ci[1]:.3g}], CoV {res.cov:.2f}")
print("\n".join(res.describe()[-1:]))
