"""Named scenarios: ``names()``, ``get(name, controller=..., **overrides)``, ``sampler(name)``.

Each plant's scenario module registers a factory (returns the nominal Scenario) and a dispersion
sampler ``sample(key, scenario) -> scenario`` (jittable; draws one Monte-Carlo sample) per name.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

from jaxsmc.pytree import check_choice
from jaxsmc.sim.scenario import Scenario

__all__ = ["names", "get", "sampler", "register", "override", "describe", "Entry"]


@dataclasses.dataclass(frozen=True)
class Entry:
    factory: Callable[[], Scenario]
    sampler: Callable
    description: str


_REGISTRY: dict[str, Entry] = {}


def register(name: str, factory: Callable[[], Scenario], sampler: Callable, description: str):
    _REGISTRY[name] = Entry(factory, sampler, description)


def _load() -> None:
    # Plant scenario modules register themselves on import; imported lazily to keep
    # `import jaxsmc` light.
    from jaxsmc.scenarios import flexarm, launch_vehicle  # noqa: F401


def names() -> list[str]:
    _load()
    return sorted(_REGISTRY)


def entry(name: str) -> Entry:
    _load()
    check_choice("scenario", name, _REGISTRY)
    return _REGISTRY[name]


def describe(name: str) -> str:
    return entry(name).description


def get(name: str, controller: str | None = None, **overrides) -> Scenario:
    """The registered scenario ``name``, optionally with another controller and field overrides."""
    sc = entry(name).factory()
    if controller is not None:
        sc = sc.replace(controller=controller)
    for key, value in overrides.items():
        sc = override(sc, key, value)
    return sc


def sampler(name: str) -> Callable:
    return entry(name).sampler


def _set(obj, path: list[str], value, full: str):
    head, rest = path[0], path[1:]
    if not dataclasses.is_dataclass(obj) or head not in {f.name for f in dataclasses.fields(obj)}:
        fields = (
            sorted(f.name for f in dataclasses.fields(obj)) if dataclasses.is_dataclass(obj) else []
        )
        raise ValueError(
            f"unknown setting {full!r}: no field {head!r} (fields: {', '.join(fields)})"
        )
    if rest:
        value = _set(getattr(obj, head), rest, value, full)
    else:
        old = getattr(obj, head)
        if hasattr(old, "shape") or isinstance(old, (int, float)):
            import numpy as np

            arr = np.asarray(value, dtype=float)
            if np.shape(old) != arr.shape:
                raise ValueError(
                    f"setting {full!r} must have shape {np.shape(old)}, got {arr.shape} ({value!r})"
                )
            value = arr if arr.ndim else float(arr)
    return obj.replace(**{head: value})


def override(sc: Scenario, key: str, value) -> Scenario:
    """Set one field by dotted path: ``t_final``, ``controller``, ``gains.k1``, ``params.faults``...

    A bare name that is not a Scenario field is looked up in ``params`` (the plant parameters).
    """
    path = key.split(".")
    scenario_fields = {f.name for f in dataclasses.fields(sc)}
    if path[0] in scenario_fields:
        if len(path) == 1:
            if key == "controller" and not isinstance(value, str):
                raise ValueError(f"controller must be a name, got {value!r}")
            if key in ("t_final", "dt", "control_dt"):
                value = None if value is None else float(value)
            return sc.replace(**{key: value})
        return _set(sc, path, value, key)
    if (
        len(path) == 1
        and dataclasses.is_dataclass(sc.params)
        and key in {f.name for f in dataclasses.fields(sc.params)}
    ):
        return _set(sc, ["params", key], value, key)
    raise ValueError(
        f"unknown setting {key!r}; use a Scenario field ({', '.join(sorted(scenario_fields))}), "
        "a plant parameter, or a dotted path such as gains.<name>"
    )
