"""Frozen dataclasses registered as JAX pytrees, and the validation helpers they share.

Array-valued fields are pytree leaves (they vmap, differentiate and shard); fields declared with
``static_field`` are part of the tree structure (hashable settings such as rule counts or names).
A gains field declared with ``structure_field`` is a leaf that describes the law rather than
tunes it (an approximator's centres, widths and input scales, an output limit): dispersed,
batched and set like any leaf, never moved by ``js.tune``.
Validation is explicit (``validate()``), never in ``__init__``: JAX rebuilds these objects with
tracers inside ``jit``/``vmap``, where a value check cannot run.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "state_dtype",
    "pytree_dataclass",
    "static_field",
    "structure_field",
    "structure",
    "check_positive",
    "check_nonnegative",
    "check_finite",
    "check_shape",
    "check_choice",
    "check_integer",
    "InputWarning",
]


class InputWarning(UserWarning):
    """A legal but noteworthy input (a fault that starts after the horizon, a shortened window)."""


def static_field(default: Any = dataclasses.MISSING, **kwargs) -> Any:
    """A dataclass field that is static (part of the treedef, not a leaf)."""
    metadata = {"static": True, **kwargs.pop("metadata", {})}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=metadata, **kwargs)
    return dataclasses.field(default=default, metadata=metadata, **kwargs)


def structure_field(default: Any = dataclasses.MISSING, **kwargs) -> Any:
    """A leaf field that is the law's structure, not a gain: ``js.tune`` never tunes it (an
    approximator's centres, widths and input scales, an output limit). Declared on the gains
    class, so every law, built-in or a user's, says once what the tuner must hold."""
    metadata = {"structure": True, **kwargs.pop("metadata", {})}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=metadata, **kwargs)
    return dataclasses.field(default=default, metadata=metadata, **kwargs)


def structure(obj) -> tuple[str, ...]:
    """The names of the fields of the dataclass ``obj`` (or class) declared ``structure_field``."""
    if not dataclasses.is_dataclass(obj):
        return ()
    return tuple(f.name for f in dataclasses.fields(obj) if f.metadata.get("structure", False))


def pytree_dataclass(cls):
    """Make ``cls`` a frozen dataclass and register it as a pytree.

    Adds ``replace(**changes)`` and a default ``validate()`` that checks every leaf is finite.
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    fields = dataclasses.fields(cls)
    data = [f.name for f in fields if not f.metadata.get("static", False)]
    meta = [f.name for f in fields if f.metadata.get("static", False)]
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)

    def replace(self, **changes):
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(changes) - names)
        if unknown:
            raise ValueError(
                f"{type(self).__name__} has no field {unknown[0]!r}; fields are {sorted(names)}"
            )
        return dataclasses.replace(self, **changes)

    if "replace" not in cls.__dict__:
        cls.replace = replace
    if "validate" not in cls.__dict__:

        def validate(self):
            for f in data:
                check_finite(f"{type(self).__name__}.{f}", getattr(self, f))
            return self

        cls.validate = validate
    return cls


def _concrete(value):
    """Return a NumPy view of ``value``, or None when it is traced (checks skip tracers)."""
    if isinstance(value, jax.core.Tracer):
        return None
    try:
        return np.asarray(value)
    except (TypeError, ValueError):
        return None


def _show(arr) -> str:
    arr = np.asarray(arr)
    return repr(arr.item()) if arr.size == 1 else np.array2string(arr, threshold=8)


def check_finite(name: str, value) -> None:
    """Every numeric leaf of ``value`` (an array or a pytree of arrays) is finite."""
    for path, leaf in jax.tree_util.tree_flatten_with_path(value)[0]:
        arr = _concrete(leaf)
        if arr is not None and arr.dtype.kind in "fc" and not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}{jax.tree_util.keystr(path)} must be finite, got {_show(arr)}")


def check_positive(name: str, value) -> None:
    """ValueError naming ``name`` and the value unless every entry is finite and > 0."""
    check_finite(name, value)
    arr = _concrete(value)
    if arr is not None and not np.all(arr > 0):
        raise ValueError(f"{name} must be > 0, got {_show(arr)}")


def check_nonnegative(name: str, value) -> None:
    """ValueError naming ``name`` and the value unless every entry is finite and >= 0."""
    check_finite(name, value)
    arr = _concrete(value)
    if arr is not None and not np.all(arr >= 0):
        raise ValueError(f"{name} must be >= 0, got {_show(arr)}")


def check_shape(name: str, value, shape: tuple[int, ...]) -> None:
    """ValueError naming ``name`` unless ``value`` has shape ``shape`` (tracers pass)."""
    arr = _concrete(value)
    if arr is not None and arr.shape != tuple(shape):
        raise ValueError(f"{name} must have shape {tuple(shape)}, got shape {arr.shape}")


def check_choice(name: str, value, choices) -> None:
    """ValueError naming ``name``, the value and the valid choices unless ``value`` is one."""
    if value not in choices:
        raise ValueError(f"unknown {name} {value!r}; choose one of {sorted(choices)}")


def is_close_multiple(a: float, b: float) -> bool:
    """True when ``a`` is an integer multiple of ``b`` up to rounding."""
    k = round(a / b)
    return k >= 1 and math.isclose(k * b, a, rel_tol=1e-9, abs_tol=1e-12)


def check_integer(name: str, value) -> None:
    """Every element of ``value`` is a whole number (integer dtype, or floats with no fraction)."""
    arr = _concrete(value)
    if arr is None or arr.dtype.kind in "iu":
        return
    if arr.dtype.kind != "f" or not np.all(arr == np.round(arr)):
        raise ValueError(f"{name} must be integers, got {_show(arr)}")


def state_dtype(x0):
    """The float dtype of a run from initial state ``x0`` (an array or a pytree): that of its
    floating leaves, promoted together (for a 1-D vector, its dtype)."""
    dtypes = [jnp.result_type(a) for a in jax.tree_util.tree_leaves(x0)]
    floats = [d for d in dtypes if jnp.issubdtype(d, jnp.floating)]
    return jnp.result_type(*floats) if floats else jnp.result_type(float)
