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
# # Eight-engine launch vehicle with actuator faults (paper A)
#
# The §3.1 scenario, a fault of your choosing, and a small Monte-Carlo comparison of the four
# controllers on the same samples. `JAXSMC_SMOKE=1` (set by the tests) shortens everything.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import jaxsmc as js
from jaxsmc.systems import launch_vehicle as lv

js.use_cpu_cores()  # one XLA host device per core: run_batch shards the samples over them

SMOKE = bool(os.environ.get("JAXSMC_SMOKE"))
T_FINAL = 22.0 if SMOKE else 60.0
N_SAMPLES = 8 if SMOKE else 256

# %% [markdown]
# ## §3.1: booster 4 and core 1 biased at 20 s, booster 2 at half effectiveness from 40 s

# %%
sc = js.scenarios.get("lv-multi-fault", t_final=T_FINAL)
tr = js.simulate(sc, log_every=20)
fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
for j, name in enumerate(sc.plant.error_names):
    axes[j].plot(tr.t, np.rad2deg(tr.e[:, j]))
    axes[j].set_ylabel(f"{name} error [deg]")
axes[-1].set_xlabel("time [s]")
fig.suptitle("Attitude errors of adaptive-sta through the faults of lv-multi-fault")
print("peak |error| [deg]:", np.rad2deg(tr.metrics["peak"]))

# %% [markdown]
# ## A fault of your choosing
# Faults are data: any mix of bias, loss of effectiveness, lock-in-place and float, per engine.

# %%
faults = lv.FaultSchedule.of(
    lv.stuck("core3", onset=15.0),
    lv.bias("booster3", deg=3.0, amp_deg=0.5, freq=0.5, onset=20.0),
)
mine = js.scenarios.get("lv-multi-fault", faults=faults, t_final=T_FINAL)
for name, _ in mine.controllers:
    t = js.simulate(mine.replace(controller=name), log_every=20)
    print(f"{name:13s} peak |error| [deg] = {np.round(np.rad2deg(t.metrics['peak']), 5)}")

# %% [markdown]
# ## Monte-Carlo: random faults, inertia, sloshing and aerodynamics, same samples per controller

# %%
cmp = js.compare(sc, n=N_SAMPLES, seed=0, progress=False)
fig, ax = plt.subplots(figsize=(7, 3.5))
for name, mc in cmp.results.items():
    peak = np.sort(np.rad2deg(mc.metrics["peak"].max(axis=1)[~mc.failed]))
    ax.plot(
        peak,
        np.arange(1, peak.size + 1) / peak.size,
        label=f"{name} (success {mc.success.mean():.2f})",
    )
ax.set_xscale("log")
ax.set_xlabel("peak |attitude error|, worst axis [deg]")
ax.set_ylabel("empirical CDF")
ax.set_title("Which controller keeps the peak error small over the dispersed samples?")
ax.legend()
print(cmp.table("iae"))
