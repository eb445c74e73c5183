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
# # Bring your own plant: a double integrator under super-twisting control
#
# This notebook follows `docs/extending.md` step by step and uses nothing else: a plant
# (ẍ = b·u + d(t)), a super-twisting controller on s = ė + c·e and a plain sliding-mode
# controller to compare it with, a scenario registered as `byo-double-integrator` with a
# dispersion, then the library's own tools on it: `simulate`, `monte_carlo`, `compare`,
# `sensitivity` and the `jaxsmc montecarlo` command. `tests/test_extending.py` executes the
# definitions below (between the two marker lines) and tests them.
# Set `SMOKE = True` (the tests do, through `JAXSMC_SMOKE`) for a seconds-long run.

# %%
# --- definitions: begin (tests/test_extending.py executes from here, without use_cpu_cores) ---
import os

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

import jaxsmc as js
from jaxsmc.cli import main
from jaxsmc.extend import (
    Chattering,
    ControlEffort,
    Controller,
    Dispersion,
    IntegralErrors,
    PeakError,
    Plant,
    Scenario,
    SettlingTime,
    Switching,
    Uncertain,
    check_nonnegative,
    check_positive,
    pytree_dataclass,
    register,
    sig,
    switch,
)

js.use_cpu_cores()  # one XLA host device per core: before the first JAX computation

SMOKE = bool(os.environ.get("JAXSMC_SMOKE"))
N_SAMPLES = 32 if SMOKE else 2048

# %% [markdown]
# ## 1. The plant (guide §2)
# State x = (position [m], velocity [m/s]); input u: commanded acceleration [m/s²] through an
# effectiveness b (1 nominal, dispersed ±20 %); matched disturbance d(t) = A sin(ω t + φ) [m/s²].
# The reference is x_d(t) = a sin(Ω t) (a = 0: regulation to the origin).


# %%
@pytree_dataclass
class DIParams:
    """ẍ = b u + A sin(ω t + φ): effectiveness b [-], amplitude A [m/s²], ω [rad/s], φ [rad]."""

    b: float = 1.0
    dist_amp: float = 0.5
    dist_freq: float = 2.0
    dist_phase: float = 0.0

    def validate(self):
        check_positive("DIParams.b", self.b)
        check_nonnegative("DIParams.dist_amp", self.dist_amp)
        check_nonnegative("DIParams.dist_freq", self.dist_freq)
        check_nonnegative("DIParams.dist_phase", self.dist_phase)
        return self


@pytree_dataclass
class DIRef:
    """x_d(t) = amp sin(omega t) [m, rad/s]; amp = 0: regulation."""

    amp: float = 0.0
    omega: float = 1.0


def disturbance(t, p):
    return p.dist_amp * jnp.sin(p.dist_freq * t + p.dist_phase)


def dynamics(t, x, u, p):
    return jnp.stack([x[1], p.b * u[0] + disturbance(t, p)])


def reference(t, x, rp):
    """(x_d, ẋ_d, ẍ_d) at t."""
    sn, cs = jnp.sin(rp.omega * t), jnp.cos(rp.omega * t)
    return jnp.stack([rp.amp * sn, rp.amp * rp.omega * cs, -rp.amp * rp.omega**2 * sn])


def command(x, ref, p):
    return ref[:1]


def error(x, ref, p):
    return x[:1] - ref[:1]  # shape (1,): what IAE, peak, settling... integrate


def within_bounds(x, p):
    return (jnp.abs(x[0]) < 100.0) & (jnp.abs(x[1]) < 1000.0)


PLANT = Plant(
    name="double-integrator",
    dynamics=dynamics,
    error=error,
    command=command,
    within_bounds=within_bounds,
    error_names=("position",),
    state_names=("position", "velocity"),
)


# %% [markdown]
# ## 2. The controllers (guide §3)
# Both act on s = ė + c e and cancel the nominal part of ṡ = b u + d − ẍ_d + c ė with the
# controller's *nominal* b (`model.b`, never the sampled truth):
# - super-twisting `sta`: u = (−c ė + ẍ_d − λ |s|^½ sw(s) + ν)/b̂, ν̇ = −α sw(s);
# - plain sliding mode `smc`: u = (−c ė + ẍ_d − k sw(s))/b̂.
#
# `sw` is the gains' `Switching` (sign by default), so `switching=sat|tanh` works on both.
# Gains: c = 2 1/s; the perturbation of ṡ has |d| ≤ 1 m/s² and |ḋ| ≤ 3 m/s³ over the
# dispersion (plus the ±20 % mismatch of b), so k = 2 m/s² for `smc`, and λ = 5 m^½/s^(3/2),
# α = 6 m/s³ for `sta` (α above the bound of |ḋ|, λ ≈ 1.5 √L with margin: Levant's rule).


# %%
@pytree_dataclass
class STAGains:
    c: float = 2.0
    lam: float = 5.0
    alpha: float = 6.0
    switching: Switching = Switching("sign", 0.01)  # eps used by sat/tanh only

    def validate(self):
        for name in ("c", "lam", "alpha"):
            check_positive(f"STAGains.{name}", getattr(self, name))
        self.switching.validate("STAGains.switching")
        return self


@pytree_dataclass
class SMCGains:
    c: float = 2.0
    k: float = 2.0
    switching: Switching = Switching("sign", 0.01)

    def validate(self):
        for name in ("c", "k"):
            check_positive(f"SMCGains.{name}", getattr(self, name))
        self.switching.validate("SMCGains.switching")
        return self


@pytree_dataclass
class STAState:
    nu: jnp.ndarray  # the integral term ν, shape (1,)


def _errors(y, ref):
    return y[0] - ref[0], y[1] - ref[1]


def surface(gains, model, state, t, y, ref):
    e, de = _errors(y, ref)
    return jnp.stack([de + gains.c * e])


def sta_init(gains, model, t0, y0, ref0):
    return STAState(nu=jnp.zeros((1,), y0.dtype))


def sta_step(gains, model, state, t, y, ref, dt):
    e, de = _errors(y, ref)
    s = de + gains.c * e
    w = -gains.lam * sig(s, 0.5, gains.switching) + state.nu[0]
    u = (-gains.c * de + ref[2] + w) / model.b
    nu = state.nu - dt * gains.alpha * switch(s, gains.switching)  # explicit Euler of ν̇
    return jnp.stack([u]), STAState(nu=nu)


def smc_step(gains, model, state, t, y, ref, dt):
    e, de = _errors(y, ref)
    s = de + gains.c * e
    u = (-gains.c * de + ref[2] - gains.k * switch(s, gains.switching)) / model.b
    return jnp.stack([u]), state


STA = Controller(
    name="sta",
    init=sta_init,
    step=sta_step,
    gains_type=STAGains,
    default_gains=lambda task="": STAGains(),
    surface=surface,
    signals=lambda gains, model, state, t, y, ref: {"nu": state.nu},
    description="super-twisting on s = de + c e",
)
SMC = Controller(
    name="smc",
    init=lambda gains, model, t0, y0, ref0: (),
    step=smc_step,
    gains_type=SMCGains,
    default_gains=lambda task="": SMCGains(),
    surface=surface,
    description="first-order sliding mode on s = de + c e, k sign(s)",
)

# %% [markdown]
# ## 3. The scenario, its dispersion and its name (guide §4)
# Regulation from x(0) = (1 m, 0) over 5 s, RK4 at 1 ms, control every 1 ms. Success: the
# position error stays inside ±1 cm from 3 s on (the settling time into a 1 cm band < 3 s).

# %%
NAME = "byo-double-integrator"
BAND = 0.01  # m
SETTLE_BY = 3.0  # s


def success(metrics):
    return metrics["settling_time"][..., 0] < SETTLE_BY


def nominal() -> Scenario:
    return Scenario(
        params=DIParams(),
        model=DIParams(),  # what the controller believes: nominal
        gains=STAGains(),
        ref_params=DIRef(),
        x0=np.array([1.0, 0.0]),  # NumPy float64: exact in a float64 run, wherever x64 is on
        name=NAME,  # monte_carlo finds the dispersion by this name
        plant=PLANT,
        controller=STA,
        reference=reference,
        t_final=5.0,
        dt=1e-3,
        control_dt=1e-3,
        controllers=(("sta", STA), ("smc", SMC)),
        success=success,
        success_text=f"|position error| < {BAND:g} m from {SETTLE_BY:g} s on",
        metrics=(
            IntegralErrors(),
            PeakError(),
            SettlingTime(band=BAND, rel_band=0.0),
            ControlEffort(),
            Chattering(),
        ),
    )


DISPERSION = Dispersion(
    (
        Uncertain("params.b", "uniform", 0.8, 1.2, mode="scale", doc="control effectiveness"),
        Uncertain("params.dist_amp", "uniform", 0.0, 1.0, unit="m/s²", doc="disturbance amplitude"),
        Uncertain("params.dist_freq", "uniform", 0.5, 3.0, unit="rad/s", doc="disturbance freq."),
        Uncertain("params.dist_phase", "uniform", 0.0, 2 * np.pi, unit="rad", doc="phase"),
        Uncertain("x0[0]", "uniform", -0.2, 0.2, mode="add", unit="m", doc="initial position"),
    )
)

register(NAME, nominal, DISPERSION, "double integrator, super-twisting vs SMC (bring your own)")
# --- definitions: end ---

# %% [markdown]
# ## 4. One run: does the super-twisting law reach s = 0 in finite time, and stay there?

# %%
sc = js.scenarios.get(NAME)
tr = js.simulate(sc, log_every=10)
iae, settle = float(tr.metrics["iae"][0]), float(tr.metrics["settling_time"][0])
print(f"sta nominal: IAE = {iae:.4g} m·s, settled into ±1 cm at {settle:.3f} s")

fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
axes[0].plot(tr.t, tr.x[:, 0], label="position x")
axes[0].plot(tr.t, tr.r[:, 0], "k--", label="reference x_d")
axes[0].set_ylabel("position [m]")
axes[0].set_title("Double integrator, super-twisting control, nominal plant")
axes[0].legend()
axes[1].semilogy(tr.t, np.abs(tr.s[:, 0]) + 1e-12, label="|s| = |ė + c e|")
axes[1].axhline(BAND, color="gray", ls=":", label="1 cm/s")
axes[1].set_ylabel("|s| [m/s]")
axes[1].legend()
axes[2].plot(tr.t, tr.u[:, 0], label="control u")
axes[2].plot(tr.t, -tr.signals["nu"][:, 0], label="−ν (cancels d)")
axes[2].plot(tr.t, disturbance(tr.t, sc.params), "k:", label="disturbance d(t)")
axes[2].set_ylabel("acceleration [m/s²]")
axes[2].set_xlabel("time [s]")
axes[2].legend(fontsize=8)
fig.tight_layout()

# %% [markdown]
# ## 5. Monte Carlo on the registered name (guide §5)
# `js.monte_carlo(js.scenarios.get(NAME), ...)` draws from the registered dispersion.

# %%
mc = js.monte_carlo(js.scenarios.get(NAME), n=N_SAMPLES, seed=0, progress=False)
s = mc.summary()
print(f"sta success {s['success']['rate']:.3f} {np.round(s['success']['wilson95'], 3)} of {mc.n}")
for row in DISPERSION.table():
    print(" | ".join(row))

# %% [markdown]
# ## 6. Super-twisting against plain SMC on the same samples
# Is it more accurate, what does each pay in chattering (total variation of u per second), and
# why? Both cancel the same disturbance; they differ in how hard they push towards s = 0.

# %%
cmp = js.compare(js.scenarios.get(NAME), n=N_SAMPLES, seed=0, progress=False)
print(cmp.table("iae"))
smc_tr = js.simulate(sc.replace(controller="smc"), log_every=10)
fig, (a, b, c) = plt.subplots(1, 3, figsize=(14, 3.8))
iae_all = np.concatenate([r.total("iae")[~r.failed] for r in cmp.results.values()])
tv_all = np.log10(np.concatenate([r.total("tv_rate")[~r.failed] for r in cmp.results.values()]))
for name, res in cmp.results.items():
    ok = ~res.failed
    a.hist(res.total("iae")[ok], bins=np.linspace(iae_all.min(), iae_all.max(), 21),
           histtype="step", label=f"{name} (success {res.success.mean():.2f})")  # fmt: skip
    b.hist(np.log10(res.total("tv_rate")[ok]), bins=np.linspace(tv_all.min(), tv_all.max(), 21),
           histtype="step", label=name)  # fmt: skip
a.set_xlabel("IAE of the position error [m·s]")
a.set_ylabel("samples")
a.set_title("Accuracy over the dispersion")
a.legend()
b.set_xlabel("log10 of the total variation of u per second [log10 (m/s²)/s]")
b.set_ylabel("samples")
b.set_title("Chattering over the dispersion")
b.legend()
for name, t in (("sta", tr), ("smc", smc_tr)):
    c.semilogy(t.t, np.abs(t.s[:, 0]) + 1e-12, label=name)
c.set_xlabel("time [s]")
c.set_ylabel("|s| [m/s]")
c.set_title("Why: reaching s = 0, nominal plant")
c.legend()
fig.tight_layout()

# %% [markdown]
# The super-twisting law is both more accurate and far smoother here. Accuracy: its reaching
# term λ|s|^½ is 7.1 m/s² at s(0) = 2 m/s against the SMC's constant k = 2 m/s² (sized for
# |d| ≤ 1 and the ±20 % mismatch of b, not for speed), so it reaches s = 0 sooner (0.7 s against
# 1.25 s on the nominal plant); the remaining error then decays as e^(−c t) for both. A larger k
# would reach sooner but chatter proportionally more. Chattering: the SMC's command jumps by
# 2k/b̂ every control period once on the surface, which holds |s| to about k·dt = 2e-3 m/s; the
# super-twisting command is continuous (ν carries the disturbance) and holds |s| to about
# 1e-6 m/s, the O(dt²) of a sampled super-twisting law.

# %% [markdown]
# ## 7. Which uncertain input drives the IAE? (gradient through the rollout, tanh surrogate)

# %%
smooth = js.scenarios.get(NAME, switching="tanh", switching_eps=0.01)
sens = js.sensitivity(smooth, DISPERSION, n=8 if SMOKE else 256, seed=0, metric="iae")
fig, ax = plt.subplots(figsize=(7, 3))
y = np.arange(len(sens.names))
ax.barh(y - 0.2, sens.gradient_index, height=0.4, label="gradient index: mean ∂IAE/∂v · σ")
ax.barh(y + 0.2, sens.regression_index, height=0.4, label="regression slope · σ")
ax.set_yticks(y, sens.names)
ax.set_xlabel("change of IAE per 1 σ of the input [m·s]")
ax.set_title("Sensitivity of the super-twisting IAE (tanh switching, ε = 0.01 m/s)")
ax.legend()
fig.tight_layout()
print("ranking:", sens.ranking())

# %% [markdown]
# ## 8. The command line sees the name once it is registered (guide §6)
# The `jaxsmc` shell command imports only the built-in plants; in the process that registered
# the name, `jaxsmc.cli.main` takes the same arguments (`--set switching=sat`, `--out DIR`,
# `--sensitivity N`, ... as for any scenario), and from a shell a three-line launcher does.

# %%
rc = main(["montecarlo", NAME, "--samples", str(N_SAMPLES), "--controllers", "all",
           "--quiet"])  # fmt: skip
print("exit code", rc)
