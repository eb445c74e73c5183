"""Gain files: ``save_gains(path, gains, scenario)`` writes a controller's gains as JSON, and
``load_gains(path)`` reads them back as a ``TunedGains`` that names its controller and plant.

``js.scenarios.get(NAME, gains=js.load_gains(FILE))`` runs the file's controller with the file's
gains (``controller=`` naming another controller, or a scenario of another plant, is refused);
``jaxsmc simulate|montecarlo NAME --gains FILE`` do the same from the command line. Gains are
made for a scenario and its task (rlv-case1's are not rlv-case2's, flexarm-regulation's not
flexarm-tracking's): a file of another scenario or task is refused unless it was loaded with
``load_gains(FILE, any_task=True)`` (``--gains-any-task``), and then ``TunedGains.foreign(sc)``
is the line a report prints.

The file holds every field of the gains dataclass by name (nested dataclasses such as the
``switching`` as objects, arrays as lists, settings as strings), plus where the gains came from::

    {"format": "jaxsmc-gains/1", "controller": "adaptive-sta", "plant": "launch-vehicle",
     "scenario": "lv-multi-fault", "task": "launch-vehicle", "gains_type": "AdaptiveSTAGains",
     "gains": {"c": [1.0, 1.0, 1.0], "lam": [...], ..., "switching": {"kind": "sign", ...}},
     "info": {...}}

Reading rebuilds the gains on the structure of the controller's default gains (found through the
registered scenario the file names, or ``like=`` a gains object or Scenario): every field must be
there with the default's shape and kind (a field with a declared default may be missing: a file
written before that setting existed), no other field may be, and the result must pass the gains'
own ``validate()``. float32 values written from float32 gains read back bit-identical.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np

from jaxsmc.sim.scenario import Scenario
from jaxsmc.storage import not_utf8, write_atomic

__all__ = ["TunedGains", "save_gains", "load_gains", "apply_gains", "gains_to_json", "FORMAT"]

FORMAT = "jaxsmc-gains/1"


@dataclasses.dataclass(frozen=True)
class TunedGains:
    """Gains read from a file: ``gains`` (the controller's gains dataclass) and the
    ``controller`` and ``plant`` they are for; ``scenario``/``task``: where they were made;
    ``source``: the file; ``any_task``: the user allows them on another scenario or task."""

    controller: str
    plant: str
    gains: Any
    scenario: str = ""
    task: str = ""
    source: str = ""
    info: dict = dataclasses.field(default_factory=dict, compare=False, hash=False)
    any_task: bool = False

    def foreign(self, sc) -> str | None:
        """None when these gains were made on ``sc``'s scenario and task, else the line that
        says where they were made and where they run."""
        same = (not self.scenario or self.scenario == sc.name) and (
            not self.task or self.task == sc.task
        )
        if same:
            return None
        src = f"gains file {self.source}" if self.source else "these gains"
        return (
            f"{src} was made on scenario {self.scenario!r} (task {self.task!r}), not "
            f"{sc.name!r} (task {sc.task!r})"
        )


def gains_to_json(gains):
    """A gains dataclass as JSON data: fields by name, arrays as (nested) lists."""
    if dataclasses.is_dataclass(gains):
        return {f.name: gains_to_json(getattr(gains, f.name)) for f in dataclasses.fields(gains)}
    if gains is None or isinstance(gains, (str, bool)):
        return gains
    arr = np.asarray(gains)
    if arr.dtype.kind not in "biuf":
        raise ValueError(f"cannot write a gain of type {type(gains).__name__} to a gains file")
    return arr.tolist() if arr.ndim else arr.item()


def save_gains(path, gains, scenario, info: dict | None = None) -> Path:
    """Write ``gains`` for ``scenario``'s controller (and plant) to ``path``, atomically."""
    ctrl = scenario.controller
    if not isinstance(gains, ctrl.gains_type):
        raise ValueError(
            f"gains must be of type {ctrl.gains_type.__name__} (controller {ctrl.name!r}), "
            f"got {type(gains).__name__}"
        )
    record = {
        "format": FORMAT,
        "controller": ctrl.name,
        "plant": scenario.plant.name,
        "scenario": scenario.name,
        "task": scenario.task,
        "gains_type": type(gains).__name__,
        "gains": gains_to_json(gains),
        "info": info or {},
    }
    return write_atomic(Path(path), _dumps(record))


def _dumps(record: dict) -> str:
    """JSON with one line per gain (arrays and the switching object kept on their line)."""
    lines = ["{"]
    items = list(record.items())
    for n, (k, v) in enumerate(items):
        end = "," if n < len(items) - 1 else ""
        if isinstance(v, dict) and v:
            lines.append(f"  {json.dumps(k)}: {{")
            sub = list(v.items())
            for m, (kk, vv) in enumerate(sub):
                comma = "," if m < len(sub) - 1 else ""
                lines.append(f"    {json.dumps(kk)}: {json.dumps(vv, default=_default)}{comma}")
            lines.append("  }" + end)
        else:
            lines.append(f"  {json.dumps(k)}: {json.dumps(v, default=_default)}{end}")
    return "\n".join(lines + ["}"]) + "\n"


def _default(obj):
    if isinstance(obj, (np.ndarray, np.generic)):
        return obj.tolist()
    if hasattr(obj, "__array__"):
        return np.asarray(obj).tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _template(record: dict, like, path):
    """The structure a file is read against: ``like`` (a Scenario, a ``TunedGains``, a gains
    object), or ``like(record, path)`` when it is a function (``js.load_gains`` passes the
    registry's: the default gains of the file's scenario and controller)."""
    if callable(like) and not isinstance(like, Scenario):
        return like(record, path)
    if isinstance(like, (Scenario, TunedGains)):
        return like.gains
    return like


def _decode(template, value, where: str):
    if dataclasses.is_dataclass(template):
        if not isinstance(value, dict):
            raise ValueError(f"{where} must be an object of {type(template).__name__} fields")
        names = [f.name for f in dataclasses.fields(template)]
        extra = sorted(set(value) - set(names))
        if extra:
            raise ValueError(
                f"{where} has no field {extra[0]!r} ({type(template).__name__} has "
                f"{', '.join(names)})"
            )
        # A field the file lacks is refused, unless the dataclass declares a default for it (a
        # setting added since the file was written, e.g. a new switching option): then it
        # takes that declared default, never the template's value.
        kw = {}
        for f in dataclasses.fields(template):
            if f.name in value:
                kw[f.name] = _decode(getattr(template, f.name), value[f.name], f"{where}.{f.name}")
            elif f.default is not dataclasses.MISSING:
                kw[f.name] = f.default
            elif f.default_factory is not dataclasses.MISSING:
                kw[f.name] = f.default_factory()
            else:
                raise ValueError(f"{where} lacks field {f.name!r}")
        return dataclasses.replace(template, **kw)
    if template is None or isinstance(template, (str, bool)):
        if template is None and value is not None:  # an optional array left None by default
            return _array(value, None, where)
        if value is not None and template is not None and type(value) is not type(template):
            raise ValueError(f"{where} must be a {type(template).__name__}, got {value!r}")
        return value
    if isinstance(template, (int, float)):  # a plain Python number (e.g. flexarm's c1)
        arr = _array(value, (), where)
        if isinstance(template, float):
            return float(arr.item())
        return int(_whole(arr, value, where).item())
    tmpl = np.asarray(template)
    import jax.numpy as jnp

    arr = _array(value, tmpl.shape, where)
    if np.issubdtype(tmpl.dtype, np.integer):
        arr = _whole(arr, value, where)
    return jnp.asarray(arr.astype(tmpl.dtype))


def _whole(arr, value, where) -> np.ndarray:
    """``arr`` if every entry is a whole number (an integer gain, the MPC's horizon), else a
    ValueError: truncating 10.7 to 10 would run a gain the file does not hold."""
    if not np.all(arr == np.round(arr)):
        raise ValueError(f"{where} must be a whole number (an integer field), got {value!r}")
    return arr


def _array(value, shape, where) -> np.ndarray:
    """``value`` as a finite float64 array of ``shape`` (None: any), or a ValueError."""
    bad = isinstance(value, (bool, str)) or value is None
    if not bad:
        try:
            arr = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError):
            bad = True
    if bad:
        raise ValueError(f"{where} must be a number or a list of numbers, got {value!r}")
    if shape is not None and arr.shape != tuple(shape):
        raise ValueError(f"{where} must have shape {tuple(shape)}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{where} must be finite, got {value!r}")
    return arr


def load_gains(path, like, any_task: bool = False) -> TunedGains:
    """Read a gains file written by ``save_gains`` (or ``jaxsmc tune``) on the structure of
    ``like`` (see ``_template``; ``js.load_gains(path)`` finds it through the registry); a
    ValueError naming the file and the field for anything wrong with it. ``any_task``: allow
    them on a scenario or task other than the file's (``--gains-any-task``; refused otherwise
    when applied)."""
    path = Path(path)
    try:
        record = json.loads(path.read_text())
    except OSError as err:
        raise ValueError(f"cannot read gains file {path}: {err.strerror or err}") from None
    except UnicodeDecodeError as err:
        raise ValueError(f"gains file {path} {not_utf8(err)}") from None
    except json.JSONDecodeError as err:
        raise ValueError(f"gains file {path} is not valid JSON ({err})") from None
    if not isinstance(record, dict) or record.get("format") != FORMAT:
        raise ValueError(f"{path} is not a jaxsmc gains file (format {FORMAT!r})")
    for key in ("controller", "plant", "gains"):
        if key not in record:
            raise ValueError(f"gains file {path} lacks {key!r}")
    template = _template(record, like, path)
    try:
        gains = _decode(template, record["gains"], "gains")
        gains.validate()
    except ValueError as err:
        raise ValueError(f"gains file {path}: {err}") from None
    return TunedGains(
        controller=record["controller"],
        plant=record["plant"],
        gains=gains,
        scenario=record.get("scenario", ""),
        task=record.get("task", ""),
        source=str(path),
        info=record.get("info", {}),
        any_task=bool(any_task),
    )


def apply_gains(sc, gains):
    """``sc`` with ``gains``: a ``TunedGains`` for ``sc``'s plant and controller, or a gains object
    of ``sc``'s controller's type. Anything else is refused, saying what it is and what fits."""
    ctrl = sc.controller
    if isinstance(gains, TunedGains):
        src = f"gains file {gains.source}" if gains.source else "these gains"
        if gains.plant != sc.plant.name:
            raise ValueError(
                f"{src} is for plant {gains.plant!r}; scenario {sc.name!r} is plant "
                f"{sc.plant.name!r}"
            )
        if gains.controller != ctrl.name:
            raise ValueError(
                f"{src} is for controller {gains.controller!r}, not {ctrl.name!r}; "
                f"run controller {gains.controller!r} (or leave the controller out)"
            )
        foreign = gains.foreign(sc)
        if foreign and not gains.any_task:
            raise ValueError(
                f"{foreign}: gains are tuned for a scenario's task; to run them here anyway pass "
                "--gains-any-task (load_gains(FILE, any_task=True))"
            )
        gains = gains.gains
    if not isinstance(gains, ctrl.gains_type):
        raise ValueError(
            f"gains must be of type {ctrl.gains_type.__name__} (the gains of controller "
            f"{ctrl.name!r}) "
            f"or js.load_gains(FILE), got {type(gains).__name__}"
        )
    return sc.replace(gains=gains)
