"""The limit state of one sample: sample → rollout → objective, as a function of its coordinates
and of the gains.

``limit_state(sc, sampler, key, index, objective)`` is Monte-Carlo sample ``index`` of ``sc`` (the
one per-sample path ``jaxsmc.sim.batch.sample``: its inputs and its own sensor-noise stream, the
sample ``monte_carlo`` sees), rolled out, and ``objective(metrics)`` of its metrics: a scalar, a
vector or any pytree (the metrics dict itself when ``objective`` is None). It returns
``(objective(metrics), fail_step)``; ``fail_step`` ≥ 0 marks a diverged sample. Worst-case search,
sensitivity and tuning all evaluate a sample through it, and so can a rare-event estimator, which
needs g(z) of standard normals z (failure where g(z) ≤ 0) with its gradient.

Coordinates of a ``Dispersion``'s sample (at most one of them; none: the sample as drawn):

- ``values``: the physical input values (d,), as ``Dispersion.values`` gives them;
- ``unit``: unit coordinates u ∈ (0, 1)^d, mapped by the entries' inverse CDFs
  (``Dispersion.values``; the draws of ``Dispersion.unit``);
- ``normal``: standard normals z ∈ R^d, mapped to u = Φ(L z) (``Dispersion.from_normal``: L the
  copula's Cholesky factor, the identity without a correlation), then as ``unit``. For z ~ N(0, I)
  the sample has the dispersion's law; ``Dispersion.normal(fold_in(key, index))`` is the z of
  Monte-Carlo sample ``index``.

The continuous entries are differentiable in each of them (a 'choice' entry is piecewise constant:
its derivative is 0). A sampler function (``fn(key, sc) -> sc``) has no coordinates: only its
drawn sample is evaluated. ``gains`` (default: ``sc``'s own) is an argument of its own, so
``jax.grad`` reaches it (set before the sample is drawn, as a gains file would be: a dispersion
entry on ``gains`` still applies on top).

``limit_states`` is the same over a batch of samples, vmapped; ``limit_state_grads`` adds the
per-sample gradients of a scalar objective with respect to the coordinates and the gains (one
reverse pass per sample). Each is traceable: jit it with the sampler, the objective and the
metrics static, as ``jaxsmc.analysis.worstcase`` does.
"""

from __future__ import annotations

import jax

from jaxsmc.sim.batch import sample
from jaxsmc.sim.dispersion import Dispersion, as_sampler
from jaxsmc.sim.rollout import rollout

__all__ = ["limit_state", "limit_states", "limit_state_grads", "COORDINATES"]

#: The coordinates a Dispersion's sample can be given in (see the module docstring).
COORDINATES = ("values", "unit", "normal")


def _coordinate(values, unit, normal):
    """(name, array) of the one coordinate given, or (None, None)."""
    given = [(n, x) for n, x in zip(COORDINATES, (values, unit, normal)) if x is not None]
    if len(given) > 1:
        raise ValueError(
            f"give a sample's coordinates once: values, unit or normal, got {[n for n, _ in given]}"
        )
    return given[0] if given else (None, None)


def limit_state(
    sc, sampler, key, index, objective=None, *, values=None, unit=None, normal=None, gains=None,
    metrics=None,
):  # fmt: skip
    """``(objective(metrics), fail_step)`` of sample ``index`` of ``sc`` drawn by ``sampler``
    from ``key``, at the coordinates given (``values``, ``unit`` or ``normal``, each (d,); none:
    the sample as drawn) with ``gains`` (None: ``sc``'s own); ``metrics``: the metric set (None:
    the scenario's). See the module docstring."""
    name, x = _coordinate(values, unit, normal)
    if gains is not None:
        sc = sc.replace(gains=gains)
    sampler = as_sampler(sampler)
    if name is not None and not isinstance(sampler, Dispersion):
        raise ValueError(
            f"{name} coordinates need a Dispersion (named inputs), not a sampler function"
        )
    if name == "normal":
        x = sampler.from_normal(x)
    if name in ("unit", "normal"):
        x = sampler.values(x)
    s, _ = sample(sc, sampler, key, index, x)
    res = rollout(s, metrics=metrics)
    return (res.metrics if objective is None else objective(res.metrics)), res.fail_step


def limit_states(
    sc, sampler, key, indices, objective=None, *, values=None, unit=None, normal=None,
    gains=None, metrics=None,
):  # fmt: skip
    """``limit_state`` of the samples ``indices`` (B,), vmapped: the coordinates given are (B, d),
    one row per sample; ``gains`` are shared by every sample. Returns the batched
    ``(objective(metrics), fail_step)``."""
    name, x = _coordinate(values, unit, normal)

    def one(i, row):
        at = {} if name is None else {name: row}
        return limit_state(sc, sampler, key, i, objective, gains=gains, metrics=metrics, **at)

    return jax.vmap(one)(indices, x)


def limit_state_grads(
    sc, sampler, key, indices, objective, *, values=None, unit=None, normal=None, gains=None,
    metrics=None,
):  # fmt: skip
    """Per-sample values and gradients of a scalar ``objective`` over the samples ``indices``
    (B,), vmapped: ``(value (B,), fail_step (B,), d value / d coordinates (B, d),
    d value / d gains)``, the gradient with respect to the coordinates given (``values``,
    ``unit`` or ``normal``, (B, d); None when none is given) and with respect to ``gains``
    (a gains pytree with a leading axis B; ``sc``'s gains when ``gains`` is None)."""
    name, x = _coordinate(values, unit, normal)
    gains = sc.gains if gains is None else gains

    def f(row, g, i):
        at = {} if name is None else {name: row}
        return limit_state(sc, sampler, key, i, objective, gains=g, metrics=metrics, **at)

    argnums = (0, 1) if name is not None else 1
    vg = jax.value_and_grad(f, argnums=argnums, has_aux=True)

    def one(i, row):
        (v, fail), g = vg(row, gains, i)
        gx, gg = g if name is not None else (None, g)
        return v, fail, gx, gg

    return jax.vmap(one)(indices, x)
