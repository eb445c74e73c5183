"""Paper A's launch-vehicle scenarios (§3) and their Monte-Carlo dispersions.

- ``lv-multi-fault`` (§3.1): fault-free until 20 s; from 20 s booster 4 biased −3° and core 1
  biased −1°; from 40 s booster 2 at 50 % effectiveness.
- ``lv-timevarying-fault`` (§3.2): from 20 s booster 3 biased 3° + 0.5° sin(0.5 t).

Both: 60 s, RK4 at dt = 1 ms with the controller sampled every 1 ms (the paper's step),
Ω(0) = [0°, 0°, 90°], ω(0) = 0, the command [−10°, 10°, 70°] through G(s) = 0.04/(s² + 0.4 s + 0.04),
D = 0.05 [sin t, cos 2t, sin 3t] N·m, the controller's model = the fault-free nominal plant.

Success (per Monte-Carlo sample): the rollout does not diverge and the attitude error stays below
0.5° on every axis for the whole flight (``SUCCESS_DEG``).

The dispersion sampler (same for both names) replaces the plant's faults, inertia, fuel use,
sloshing and aerodynamics; the controller's model is never touched. See ``sample``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jaxsmc import scenarios
from jaxsmc.controllers import adaptive_sta, smc, super_twisting
from jaxsmc.plants import launch_vehicle as lv
from jaxsmc.sim.scenario import Scenario

__all__ = ["CONTROLLERS", "TASK", "SUCCESS_DEG", "multi_fault_schedule", "timevarying_fault_schedule",
           "multi_fault", "timevarying_fault", "sample", "success"]

TASK = "launch-vehicle"
SUCCESS_DEG = 0.5

CONTROLLERS = (
    ("adaptive-sta", adaptive_sta.make(lv.tracking_terms)),
    ("sta", super_twisting.make(lv.tracking_terms)),
    ("smc", smc.make(lv.tracking_terms)),
    ("smc-bl", smc.make_bl(lv.tracking_terms)),
)


def multi_fault_schedule() -> lv.FaultSchedule:
    """§3.1 of paper A."""
    return lv.FaultSchedule.of(
        lv.bias("booster4", deg=-3.0, onset=20.0),
        lv.bias("core1", deg=-1.0, onset=20.0),
        lv.loss("booster2", efficiency=0.5, onset=40.0),
    )


def timevarying_fault_schedule() -> lv.FaultSchedule:
    """§3.2 of paper A: 3° + 0.5° sin(0.5 t) on booster 3 from 20 s."""
    return lv.FaultSchedule.of(lv.bias("booster3", deg=3.0, amp_deg=0.5, freq=0.5, onset=20.0))


def success(metrics):
    """Peak attitude error below ``SUCCESS_DEG`` on every axis (metrics may be batched)."""
    return jnp.all(metrics["peak"] < math.radians(SUCCESS_DEG), axis=-1)


def _scenario(name: str, faults: lv.FaultSchedule) -> Scenario:
    ctrl = dict(CONTROLLERS)["adaptive-sta"]
    rp = lv.ReferenceParams()
    return Scenario(
        params=lv.LVParams(faults=faults),
        model=lv.LVParams(),
        gains=ctrl.default_gains(TASK),
        ref_params=rp,
        x0=jnp.concatenate([rp.start, jnp.zeros(3)]),
        name=name,
        plant=lv.PLANT,
        controller=ctrl,
        reference=lv.reference,
        t_final=60.0,
        dt=1e-3,
        control_dt=1e-3,
        integrator="rk4",
        controllers=CONTROLLERS,
        task=TASK,
        success=success,
        success_text=f"no divergence and peak |attitude error| < {SUCCESS_DEG} deg on every axis",
    )


def multi_fault() -> Scenario:
    return _scenario("lv-multi-fault", multi_fault_schedule())


def timevarying_fault() -> Scenario:
    return _scenario("lv-timevarying-fault", timevarying_fault_schedule())


class _Uniforms:
    """Slices of one uniform draw: one threefry call for the whole sample (ten separate calls
    cost seconds of XLA compile time on CPU)."""

    def __init__(self, key, n, dtype):
        self.u, self.i = jax.random.uniform(key, (n,), dtype=dtype), 0

    def __call__(self, lo, hi, shape=()):
        size = math.prod(shape)
        v = self.u[self.i:self.i + size].reshape(shape)
        self.i += size
        return lo + (hi - lo) * v


_N_UNIFORMS = 128  # a sample uses 94; a shortfall would fail at trace time (reshape)


def _sample_faults(u: _Uniforms, t_final):
    """One or two faulty engines (distinct, uniform), each of a uniform random kind, onset, size."""
    shape = (lv.N_ENGINES,)
    first = jnp.floor(u(0.0, lv.N_ENGINES)).astype(jnp.int32)
    second = (first + 1 + jnp.floor(u(0.0, lv.N_ENGINES - 1)).astype(jnp.int32)) % lv.N_ENGINES
    two = u(0.0, 1.0) < 0.5
    engine = jnp.arange(lv.N_ENGINES)
    faulty = (engine == first) | (two & (engine == second))
    kind = jnp.clip(jnp.floor(u(lv.BIAS, lv.FLOAT + 1, shape)), lv.BIAS, lv.FLOAT).astype(jnp.int32)
    sign = jnp.where(u(0.0, 1.0, shape) < 0.5, -1.0, 1.0)
    return lv.FaultSchedule(
        kind=jnp.where(faulty, kind, lv.NONE),
        onset=u(5.0, max(5.0, t_final - 10.0), shape),
        bias=sign * u(math.radians(0.5), math.radians(3.0), shape),
        amp=u(0.0, math.radians(0.5), shape),
        freq=u(0.1, 1.0, shape),
        phase=u(0.0, 2 * math.pi, shape),
        efficiency=u(0.2, 0.9, shape),
    )


def sample(key, sc: Scenario) -> Scenario:
    """One Monte-Carlo draw around ``sc`` (jittable, jax.random only; uniform unless said).

    - faults: 1 or 2 distinct engines (equally likely), each bias (±0.5-3° plus 0-0.5° sin(0.1-1
      rad/s t)), loss (efficiency 0.2-0.9), lock-in-place or float (equally likely), onset
      5 s .. t_final − 10 s;
    - inertia J0 ±10 % per axis; fuel-use rate 0-0.5 %/s per axis (J falls by up to 30 % in 60 s);
    - sloshing on: one mode at 0.4-1.2 Hz, ζ 0.005-0.03, amplitude 0-2·10⁵ N·m pitch/yaw and
      0-10⁴ N·m roll with a random phase per axis;
    - aerodynamics on: max-q 25-40 kPa at t_q = 45-75 s, pulse half-width 0.7-1.0 t_q (so q = 0 at
      lift-off), C_m ±0.15 pitch/yaw and ±0.003 roll, gusts 0-0.05 in C_m at 0.3-3 rad/s with a
      random phase per axis.
    The paper's sinusoid stays; the controller's ``model`` is not changed.
    """
    dtype = jnp.result_type(sc.x0)
    u = _Uniforms(key, _N_UNIFORMS, dtype)
    p = sc.params
    slosh = u(0.0, 1.0, (3,)) * jnp.asarray([1.0e4, 2.0e5, 2.0e5], dtype)
    slosh_phase = u(0.0, 2 * math.pi, (3,))
    gust = u(0.0, 0.05, (3,))
    gust_phase = u(0.0, 2 * math.pi, (3,))
    t_max_q = u(45.0, 75.0)
    d = p.disturbance.replace(
        slosh=True,
        slosh_sin=slosh * jnp.cos(slosh_phase),
        slosh_cos=slosh * jnp.sin(slosh_phase),
        slosh_freq=u(2 * math.pi * 0.4, 2 * math.pi * 1.2),
        slosh_damping=u(0.005, 0.03),
        aero=True,
        q_max=u(25.0e3, 40.0e3),
        t_max_q=t_max_q,
        q_width=t_max_q * u(0.7, 1.0),
        cm=u(-1.0, 1.0, (3,)) * jnp.asarray([0.003, 0.15, 0.15], dtype),
        gust_sin=gust * jnp.cos(gust_phase),
        gust_cos=gust * jnp.sin(gust_phase),
        gust_freq=u(0.3, 3.0),
    )
    p = p.replace(
        faults=_sample_faults(u, sc.t_final),
        inertia=jnp.asarray(p.inertia, dtype) * u(0.9, 1.1, (3,)),
        inertia_rate=u(0.0, 0.005, (3,)),
        disturbance=d,
    )
    return sc.replace(params=p)


scenarios.register("lv-multi-fault", multi_fault, sample,
                   "paper A §3.1: launch vehicle, booster 4 / core 1 bias at 20 s, booster 2 "
                   "50 % loss at 40 s (60 s, 1 ms)")
scenarios.register("lv-timevarying-fault", timevarying_fault, sample,
                   "paper A §3.2: launch vehicle, booster 3 bias 3 deg + 0.5 deg sin(0.5 t) from 20 s "
                   "(60 s, 1 ms)")
