"""Which uncertain inputs drive a metric: gradients through the rollout beside rank correlation.

For samples v_i of a ``Dispersion`` and a scalar objective m(v) of the rollout, report per entry j
- the gradient index ``mean_i ∂m/∂v_j · σ_j``: the average change of m for a one-standard-deviation
  change of input j (σ_j of the entry's law, so inputs of different units compare), computed with
  ``jax.grad`` through the whole closed loop;
- Spearman's rank correlation of v_j with m over the same samples (no derivative needed, also works
  for discrete entries and discontinuous metrics).
- a regression index: the least-squares slope of m on all inputs together, times σ_j (a sampling
  estimate of the same quantity as the gradient index, for a metric that is close to linear).
The gradient and regression indices agree when m is smooth in the inputs. Through a chattering or
chaotic closed loop (a sign law sampled at 1 kHz over thousands of steps) the pathwise gradient
grows exponentially with the horizon and says nothing about the average effect: ``exploded`` flags
inputs whose gradient index exceeds the regression index by more than 100× (and 10 × the metric's
spread), so a report never presents such a number as a sensitivity.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmc.analysis.montecarlo import prepare
from jaxsmc.analysis.objectives import objective
from jaxsmc.sim.batch import sample_values
from jaxsmc.sim.dispersion import Dispersion
from jaxsmc.sim.keys import seed_key
from jaxsmc.sim.limit_state import limit_state
from jaxsmc.stats import spearman

__all__ = ["sensitivity", "SensitivityResult", "entry_std"]


def entry_std(e) -> float:
    """Standard deviation of an entry's law (numerically for the bounded ones)."""
    if e.dist == "normal":
        return e.std
    if e.dist == "uniform":
        return (e.high - e.low) / np.sqrt(12.0)
    u = (np.arange(4096) + 0.5) / 4096
    return float(np.std(np.asarray(jax.vmap(e.from_unit)(jnp.asarray(u)))))


@dataclasses.dataclass
class SensitivityResult:
    """What ``js.sensitivity`` returns: per input ``names``, the gradient and rank sensitivities of
    the ``objective`` over the samples (fields below)."""

    names: tuple
    objective: str
    values: np.ndarray  # (n, d) sampled inputs
    metric: np.ndarray  # (n,)
    gradients: np.ndarray  # (n, d) ∂m/∂v
    failed: np.ndarray  # (n,) samples that diverged (excluded from every index)
    std: np.ndarray  # (d,)
    controller: str = ""

    @property
    def overflowed(self) -> np.ndarray:
        """(n,) samples that ran but whose gradient is not finite: their metric counts in the rank
        and regression indices, not in the gradient index (their input is ``exploded``)."""
        return ~self.failed & ~np.all(np.isfinite(self.gradients), axis=1)

    @property
    def gradient_index(self) -> np.ndarray:
        ok = ~self.failed & ~self.overflowed
        return np.mean(self.gradients[ok], axis=0) * self.std

    @property
    def rank_correlation(self) -> np.ndarray:
        ok = ~self.failed
        return np.array(
            [spearman(self.values[ok, j], self.metric[ok]) for j in range(len(self.names))]
        )

    @property
    def regression_index(self) -> np.ndarray:
        ok = ~self.failed
        x, y = self.values[ok], self.metric[ok]
        if x.shape[0] <= x.shape[1] + 1:
            return np.full(x.shape[1], np.nan)
        a = np.column_stack([np.ones(x.shape[0]), x - x.mean(axis=0)])
        coef, *_ = np.linalg.lstsq(a, y, rcond=None)
        return coef[1:] * self.std

    @property
    def exploded(self) -> np.ndarray:
        """Inputs whose pathwise gradient is far beyond what the samples support."""
        g, reg = np.abs(self.gradient_index), np.abs(self.regression_index)
        spread = float(np.std(self.metric[~self.failed])) if (~self.failed).any() else 0.0
        overflow = np.any(~np.isfinite(self.gradients[self.overflowed]), axis=0)
        return ((g > 100 * np.nan_to_num(reg)) & (g > 10 * spread)) | overflow

    def ranking(self, by: str = "gradient") -> list[str]:
        key = {
            "gradient": self.gradient_index,
            "rank": self.rank_correlation,
            "regression": self.regression_index,
        }[by]
        return [self.names[j] for j in np.argsort(-np.abs(np.nan_to_num(key)))]

    def table(self) -> list[dict]:
        g, r, reg, bad = (
            self.gradient_index,
            self.rank_correlation,
            self.regression_index,
            self.exploded,
        )
        rows = [
            {
                "input": n,
                "gradient_index": float(g[j]),
                "regression_index": float(reg[j]),
                "rank_correlation": float(r[j]),
                "gradient_exploded": bool(bad[j]),
                "agree_in_sign": bool(np.sign(g[j]) == np.sign(r[j]) or abs(r[j]) < 0.05),
            }
            for j, n in enumerate(self.names)
        ]
        return sorted(rows, key=lambda row: -abs(row["rank_correlation"]))

    def summary(self) -> dict:
        """What was measured and, per input, its indices (``table``: sorted by |ρ|)."""
        return {
            "objective": self.objective,
            "controller": self.controller,
            "n": len(self.metric),
            "n_failed": int(np.sum(self.failed)),
            "inputs": self.table(),
        }


@partial(jax.jit, static_argnames=("dispersion", "obj", "metrics"))
def _value_and_grads(sc, dispersion, obj, key, indices, metrics):
    def one(i):
        def f(values):  # the Monte-Carlo sample i, with its input values free
            return limit_state(sc, dispersion, key, i, obj, values=values, metrics=metrics)

        v = sample_values(sc, dispersion, key, i)
        (m, fail), g = jax.value_and_grad(f, has_aux=True)(v)
        return v, m, g, fail

    return jax.vmap(one)(indices)


def sensitivity(
    sc,
    dispersion: Dispersion,
    n: int = 256,
    seed: int = 0,
    metric="iae",
    metrics=None,
    chunk_size: int = 64,
) -> SensitivityResult:
    """Gradient and rank-correlation sensitivity of ``metric`` to every entry of ``dispersion``.

    The samples are those of ``monte_carlo(sc, n, seed, sampler=dispersion)``: the same path
    (``jaxsmc.sim.limit_state`` in physical values, over ``jaxsmc.sim.batch.sample``), inputs and
    sensor noise. Diverged samples are counted
    (``failed``) and left out of every index; their ``metric`` holds the objective's failure
    penalty, so that nothing downstream can read a failure as a good value. A sample that ran but
    whose gradient overflowed (``overflowed``) keeps its metric and is left out of the gradient
    index only; the inputs whose gradient overflowed are ``exploded``.
    """
    if not isinstance(dispersion, Dispersion):
        raise ValueError(
            "sensitivity needs a Dispersion (named inputs), not a plain sampler function"
        )
    for name, v in (("n", n), ("chunk_size", chunk_size)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    key = seed_key(seed)
    prepare(sc, dispersion)
    obj = objective(metric)
    core = sc.core()
    parts = []
    for start in range(0, n, chunk_size):
        idx = np.arange(start, min(start + chunk_size, n))
        pad = np.concatenate([idx, np.full(max(2, chunk_size) - len(idx), idx[-1])])
        out = _value_and_grads(core, dispersion, obj, key, jnp.asarray(pad), metrics)
        parts.append([np.asarray(a)[: len(idx)] for a in out])
    v, m, g, fail = (np.concatenate(p) for p in zip(*parts))
    g = np.where(dispersion.continuous[None, :], g, 0.0)
    failed = (fail >= 0) | ~np.isfinite(m)
    m = np.asarray(obj.penalised(m, failed))
    std = np.array([entry_std(e) for e in dispersion.entries])
    overflowed = int((~failed & ~np.all(np.isfinite(g), axis=1)).sum())
    return SensitivityResult(
        dispersion.names,
        f"{obj.describe()}; {int(failed.sum())} diverged samples left out"
        + (
            f"; {overflowed} samples' gradients overflowed (left out of the gradient index)"
            if overflowed
            else ""
        ),
        v,
        m,
        g,
        failed,
        std,
        sc.controller.name,
    )
