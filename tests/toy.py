"""A toy closed loop for core tests: a perturbed double integrator under a sliding-mode law.

ẋ1 = x2, ẋ2 = (u + a·x1 + d·sin(w t)) / m. The controller knows m_nom; samples draw m, d, and
(optionally) a destabilising a, so tests can make chosen samples diverge.
"""

import jax
import jax.numpy as jnp

from jaxsmc.pytree import check_positive, pytree_dataclass
from jaxsmc.sim.scenario import Scenario
from jaxsmc.sim.system import Controller, Plant


@pytree_dataclass
class ToyParams:
    m: float = 1.0
    a: float = 0.0
    d: float = 0.2
    w: float = 3.0
    vmax: float = 50.0  # a speed limit |x2| < vmax (a failure past it)

    def validate(self):
        check_positive("params.m", self.m)
        return self


@pytree_dataclass
class ToyGains:
    c: float = 2.0
    k: float = 1.5

    def validate(self):
        check_positive("gains.c", self.c)
        check_positive("gains.k", self.k)
        return self


def dynamics(t, x, u, p):
    return jnp.stack([x[1], (u[0] + p.a * x[0] + p.d * jnp.sin(p.w * t)) / p.m])


def error(x, ref, p):
    return x[:1] - ref


def within_bounds(x, p):
    return jnp.all(jnp.abs(x) < 50.0) & (jnp.abs(x[1]) < p.vmax)


PLANT = Plant(
    "toy",
    dynamics,
    error,
    within_bounds=within_bounds,
    error_names=("x1",),
    state_names=("x1", "x2"),
)


def _init(gains, model, t, y, ref):
    return jnp.zeros((), y.dtype)


def _step(gains, model, state, t, y, ref, dt):
    s = gains.c * (y[0] - ref[0]) + y[1]
    u = -model.m * gains.c * y[1] - gains.k * jnp.tanh(s / 0.05)
    return u[None], state + dt * s


SMC = Controller("smc", _init, _step, ToyGains, lambda task="": ToyGains())


def reference(t, x, rp):
    return jnp.full((1,), rp)


def scenario(**kw) -> Scenario:
    base = dict(
        params=ToyParams(),
        model=ToyParams(),
        gains=ToyGains(),
        ref_params=0.5,
        x0=jnp.array([0.0, 0.0]),
        name="toy",
        plant=PLANT,
        controller=SMC,
        reference=reference,
        t_final=2.0,
        dt=0.01,
        controllers=(("smc", SMC),),
        success=lambda m: m["peak"][:, 0] < 1.0,
        success_text="peak |x1 − r| < 1",
    )
    base.update(kw)
    return Scenario(**base)


def sampler(key, sc):
    k1, k2 = jax.random.split(key)
    p = sc.params.replace(
        m=jax.random.uniform(k1, minval=0.5, maxval=1.5),
        d=jax.random.uniform(k2, minval=-0.5, maxval=0.5),
    )
    return sc.replace(params=p)


def speed_limit_sampler(key, sc):
    """Like ``sampler``, with a speed limit drawn in [0.4, 2.4]: stiffer gains track better on
    the samples they keep and break the limit on more of them (the default gains on ~1 in 10)."""
    k1, k2 = jax.random.split(key)
    sc = sampler(k1, sc)
    return sc.replace(params=sc.params.replace(vmax=jax.random.uniform(k2, minval=0.4, maxval=2.4)))


def unstable_sampler(key, sc):
    """Like ``sampler``, but a ≈ 40 on one sample in four: that sample diverges."""
    k1, k2 = jax.random.split(key)
    sc = sampler(k1, sc)
    a = jnp.where(jax.random.uniform(k2) < 0.25, 400.0, 0.0)
    return sc.replace(params=sc.params.replace(a=a))
