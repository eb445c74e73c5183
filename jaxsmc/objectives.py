"""Scalar objectives of a rollout's metrics: what sensitivity, worst-case search and tuning act on.

A spec is a metric key (``"iae"``: summed over its components), a key with a component
(``"peak[0]"``), or a callable ``metrics -> scalar``.
"""

from __future__ import annotations

import re
from collections.abc import Callable

import jax.numpy as jnp

__all__ = ["objective", "describe"]

_SPEC = re.compile(r"^(\w+)(?:\[(\d+)\])?$")


def objective(spec) -> Callable:
    if callable(spec):
        return spec
    m = _SPEC.match(str(spec))
    if not m:
        raise ValueError(f"objective must be a metric key like 'iae' or 'peak[0]', got {spec!r}")
    key, comp = m.group(1), m.group(2)

    def fn(metrics):
        if key not in metrics:
            raise ValueError(f"unknown metric {key!r} in objective; metrics are {sorted(metrics)}")
        v = jnp.asarray(metrics[key])
        return v.reshape(-1)[int(comp)] if comp is not None else jnp.sum(v)

    fn.__name__ = str(spec)
    return fn


def describe(spec) -> str:
    if callable(spec):
        return getattr(spec, "__name__", "objective")
    m = _SPEC.match(str(spec))
    return (
        f"{m.group(1)} component {m.group(2)}"
        if m and m.group(2)
        else f"{spec} (sum over components)"
    )
