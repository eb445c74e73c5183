"""Scalar objectives of a rollout's metrics: what sensitivity, worst-case search and tuning act on.

A spec is a metric key (``"iae"``: summed over its components), a key with a component
(``"peak[0]"``), an ``Objective``, or a callable ``metrics -> scalar``. ``objective(spec)`` returns
an ``Objective``: a frozen dataclass, hashable *by value*, so passing it to a jitted function as a
static argument compiles once per distinct objective, not once per call.

Failures never pay. A diverged sample's metrics stop at its failure, so it would score better than
a healthy one; ``Objective.penalised`` replaces the value of every failed sample by the failure
penalty: ``failure="worst"`` (default) — ``factor`` × the worst healthy value of the batch (or
``floor`` when none is healthy) —, or a stated constant.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable

import jax.numpy as jnp

__all__ = ["Objective", "objective", "describe"]

_SPEC = re.compile(r"^(\w+)(?:\[(\d+)\])?$")


@dataclasses.dataclass(frozen=True)
class Objective:
    """``key`` summed over its components, or its component ``component``; or ``fn(metrics)``.

    ``failure``: ``"worst"`` or a float, the value a failed sample counts as (``penalised``);
    ``factor``: the multiple of the worst healthy value used by ``"worst"``; ``floor``: the value
    when no sample of the batch is healthy.
    """

    key: str | None = None
    component: int | None = None
    fn: Callable | None = None
    failure: str | float = "worst"
    factor: float = 10.0
    floor: float = 1e6

    def __post_init__(self):
        if (self.key is None) == (self.fn is None):
            raise ValueError("an Objective needs exactly one of key (a metric name) or fn")
        if isinstance(self.failure, str):
            if self.failure != "worst":
                raise ValueError(f"failure must be 'worst' or a number, got {self.failure!r}")
        elif not math.isfinite(self.failure):  # a host number (no jnp: built inside traces)
            raise ValueError(f"failure penalty must be finite, got {self.failure!r}")
        if not self.factor >= 1:
            raise ValueError(f"factor must be >= 1 (a failure never pays), got {self.factor!r}")

    def __call__(self, metrics):
        if self.fn is not None:
            return self.fn(metrics)
        if self.key not in metrics:
            raise ValueError(
                f"unknown metric {self.key!r} in objective; metrics are {sorted(metrics)}"
            )
        v = jnp.asarray(metrics[self.key]).reshape(-1)
        if self.component is None:
            return jnp.sum(v)
        if not 0 <= self.component < v.size:  # shapes are static: refused while tracing
            raise ValueError(
                f"objective {self.name}: metric {self.key!r} has {v.size} components "
                f"(0..{v.size - 1}), got component {self.component}"
            )
        return v[self.component]

    @property
    def name(self) -> str:
        if self.fn is not None:
            return getattr(self.fn, "__name__", "objective")
        return self.key + (f"[{self.component}]" if self.component is not None else "")

    def describe(self) -> str:
        if self.fn is not None:
            what = self.name
        elif self.component is not None:
            what = f"{self.key} component {self.component}"
        else:
            what = f"{self.key} (sum over components)"
        return what

    def penalty_text(self) -> str:
        if self.failure == "worst":
            return f"a diverged sample counts as {self.factor:g} × the worst healthy value"
        return f"a diverged sample counts as {self.failure:g}"

    def penalised(self, values, failed):
        """``values`` (n,) with every failed (or non-finite) sample replaced by the penalty."""
        values = jnp.asarray(values)
        bad = jnp.asarray(failed) | ~jnp.isfinite(values)
        if self.failure == "worst":
            healthy = jnp.where(bad, -jnp.inf, values)
            worst = jnp.max(healthy)
            penalty = jnp.where(
                jnp.isfinite(worst), self.factor * jnp.abs(worst), jnp.asarray(self.floor)
            )
        else:
            penalty = jnp.asarray(self.failure, values.dtype)
        return jnp.where(bad, penalty.astype(values.dtype), values)


def objective(spec) -> Objective:
    """The ``Objective`` of a spec: an Objective, a metric name (``"iae"``) or a text such as
    ``"cvar95:iae+tv_rate"`` (``docs/tuning.md``)."""
    if isinstance(spec, Objective):
        return spec
    if callable(spec):
        return Objective(fn=spec)
    m = _SPEC.match(str(spec))
    if not m:
        raise ValueError(f"objective must be a metric key like 'iae' or 'peak[0]', got {spec!r}")
    comp = m.group(2)
    return Objective(key=m.group(1), component=None if comp is None else int(comp))


def describe(spec) -> str:
    """The objective of ``spec`` in words."""
    return objective(spec).describe()
