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
# # RLV reentry (paper C) with jaxsmc: prescribed-time TV-HOSM attitude control
#
# The reusable launch vehicle's reentry under trajectory-regulation guidance (a TV-LQR along the
# shipped nominal) and TV-HOSM attitude control that converges at a time `tf` fixed in advance.
# Set `SMOKE = True` (the tests do, through `JAXSMC_SMOKE`) for a seconds-long run of the first
# seconds; the whole reentry is `python studies/rlv_reentry.py`, its Monte Carlo
# `jaxsmc montecarlo rlv-case2 --samples N`.

# %%
import os

import matplotlib.pyplot as plt
import numpy as np

import jaxsmc as js
from jaxsmc.controllers import tvhosm

js.use_cpu_cores()  # one XLA host device per core

SMOKE = bool(os.environ.get("JAXSMC_SMOKE"))
T_FINAL = 6.0 if SMOKE else 30.0

# %% [markdown]
# ## The manifold's coefficients depend only on the relative degree (eq. 39)

# %%
print("a[j, l] for r = 2:\n", tvhosm.coefficients(2))
print("a[j, l] for r = 3:\n", tvhosm.coefficients(3))

# %% [markdown]
# ## Case 1 (r = 2) and case 2 (virtual control, r = 3): convergence at tf
#
# Both start from the paper's entry attitude (α = 12.6°, β = −11.46°, σ = −57.29°) against the
# guidance command; `settle_inner.error` is the first time from which every attitude error stays
# below 1e-3 rad.

# %%
runs = {
    "case 1, tf = 2 s": js.scenarios.get("rlv-case1", t_final=T_FINAL),
    "case 2, tf = 4 s": js.scenarios.get("rlv-case2", t_final=T_FINAL, **{"gains.inner.tf": 4.0}),
}
traj = {k: js.simulate(sc, log_every=20) for k, sc in runs.items()}
for k, tr in traj.items():
    print(f"{k}: attitude converged at {tr.metrics['settle_inner.error'].max():.3f} s")

# %%
fig, axes = plt.subplots(2, 3, figsize=(12, 5), sharex=True)
for k, tr in traj.items():
    err = np.rad2deg(tr.signals["inner.error"])
    for i, name in enumerate(("α", "β", "σ")):
        axes[0, i].plot(tr.t, err[:, i], label=k)
        axes[0, i].set_title(f"{name} − {name}n [deg]", fontsize=9)
        axes[1, i].plot(tr.t, tr.u[:, i], label=k)
        axes[1, i].set_title(f"moment M{'xyz'[i]} [ft·lbf]", fontsize=9)
        axes[1, i].set_xlabel("time [s]")
axes[0, 0].legend(fontsize=7)
fig.suptitle("Attitude error reaches zero at tf; case 1's moments jump at tf, case 2's do not")
fig.tight_layout()

# %% [markdown]
# ## The path quantities along the way (eqs. 13-15) against their limits

# %%
tr = traj["case 1, tf = 2 s"]
for name, limit in (("heating_rate", 200.0), ("dynamic_pressure", 280.0), ("load_factor", 2.5)):
    print(f"peak {name}: {tr.metrics[f'peak_outer.{name}']:.4g} (limit {limit:g})")

# %% [markdown]
# ## Reading results in SI
#
# The plant works in the paper's English units; `reentry.to_si` converts a named quantity.

# %%
from jaxsmc.systems import reentry as rv  # noqa: E402

h_m, unit = rv.to_si("h", tr.x[-1, 0])
print(f"altitude at the end of this run: {tr.x[-1, 0]:.0f} ft = {h_m:.0f} {unit}")
