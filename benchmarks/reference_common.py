"""What the NumPy and Numba references of both loops share: host arrays of a batched Scenario,
and the benchmark's metrics (``harness.BENCH_METRICS``: rectangle rule on the step grid)."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

__all__ = [
    "METRIC_KEYS",
    "BatchProblem",
    "first",
    "batched",
    "shared",
    "accumulate",
    "stack_samples",
]

METRIC_KEYS = ("iae", "ise", "itae", "itse", "peak")


def _leaves(tree) -> dict:
    """{name: float64 array} of a pytree; names are field names, ``faults.*`` for the faults."""
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        names = [str(getattr(k, "name", getattr(k, "key", k))) for k in path]
        out[".".join(names) if names[0] == "faults" else names[-1]] = np.asarray(leaf, np.float64)
    return out


def first(tree):
    """Sample 0 of a batched pytree."""
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[0], tree)


def batched(tree) -> dict:
    """Per-sample leaves (leading sample axis) moved to the trailing axis."""
    return {k: np.moveaxis(v, 0, -1) for k, v in _leaves(tree).items()}


def shared(tree) -> dict:
    """A shared pytree (model, gains, reference) with a trailing axis of 1 so it broadcasts."""
    return {k: v[..., None] for k, v in _leaves(tree).items()}


def accumulate(acc: dict, e, t, dt) -> dict:
    """The metrics after one step with tracking error ``e`` at time ``t``."""
    a = np.abs(e)
    return {
        "iae": acc["iae"] + a * dt,
        "ise": acc["ise"] + e * e * dt,
        "itae": acc["itae"] + t * (a * dt),
        "itse": acc["itse"] + t * (e * e * dt),
        "peak": np.maximum(acc["peak"], a),
    }


def stack_samples(outs: list[dict]) -> dict:
    """Per-sample loop results stacked along a leading sample axis."""
    return {k: np.stack([o[k] for o in outs]) for k in outs[0]}


@dataclasses.dataclass
class BatchProblem:
    """Host arrays of one batch, sample axis last: true plant ``p``, nominal model ``m``, gains
    ``g``, reference ``r`` (shared: trailing axis 1), ``x0`` (n_x, N), ``dt``, ``n_steps`` and
    ``kc`` (integration steps per control sample). Shared by every reference."""

    p: dict
    m: dict
    g: dict
    r: dict
    x0: np.ndarray
    dt: float
    n_steps: int
    kc: int

    @property
    def n(self) -> int:
        return self.x0.shape[-1]

    @property
    def dtype(self):
        return self.x0.dtype

    def sample(self, i: int):
        return dataclasses.replace(
            self,
            p={k: v[..., i] for k, v in self.p.items()},
            m={k: v[..., 0] for k, v in self.m.items()},
            g={k: v[..., 0] for k, v in self.g.items()},
            r={k: v[..., 0] for k, v in self.r.items()},
            x0=self.x0[:, i],
        )

    def head(self, n: int):
        return dataclasses.replace(
            self, p={k: v[..., :n] for k, v in self.p.items()}, x0=self.x0[:, :n]
        )

    def astype(self, dtype):
        """Every floating array cast to ``dtype`` (integer ones, e.g. fault kinds, kept)."""

        def cast(d):
            return {
                k: v.astype(dtype) if np.issubdtype(v.dtype, np.floating) else v
                for k, v in d.items()
            }

        return dataclasses.replace(
            self,
            p=cast(self.p),
            m=cast(self.m),
            g=cast(self.g),
            r=cast(self.r),
            x0=self.x0.astype(dtype),
        )
