"""Dispersions: the uncertain inputs of a Monte-Carlo study, as data.

A ``Dispersion`` is a tuple of ``Uncertain`` entries, each a named quantity with a distribution, and
an optional correlation matrix (a Gaussian copula). A draw goes key -> unit vector u ∈ (0, 1)^d ->
physical values (inverse CDFs) -> scenario (each value written at its path). Because the map from u
to the scenario is explicit and differentiable for the continuous entries, the same object serves
random sampling, gradient sensitivity and worst-case search over the box.

Paths name where a value goes: ``params.Ks1``, ``params.dist_amp[1]``, ``x0[0]``. ``mode`` says how:
``scale`` multiplies the nominal value, ``add`` adds to it, ``set`` replaces it. A path that does
not start with a Scenario field (``fault.kind``) is *virtual*: its value only reaches the ``finish``
hook, which builds structured inputs (a fault schedule) from the drawn values.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtr, ndtri

from jaxsmc.pytree import check_choice

__all__ = ["Uncertain", "Dispersion", "DISTRIBUTIONS", "MODES"]

DISTRIBUTIONS = ("uniform", "loguniform", "normal", "truncnormal", "choice")
MODES = ("scale", "add", "set")
SCENARIO_FIELDS = ("params", "model", "gains", "ref_params", "x0")
_PATH = re.compile(r"^([A-Za-z_]\w*)((?:\.[A-Za-z_]\w*|\[\d+\])*)$")


@dataclasses.dataclass(frozen=True)
class Uncertain:
    """One uncertain quantity.

    ``dist``: 'uniform' (low, high), 'loguniform' (low, high > 0), 'normal' (mean, std),
    'truncnormal' (mean, std, clipped to [low, high]), 'choice' (uniform over ``choices``; not
    differentiable). ``tied``: further paths that receive the same value (e.g. a damping that
    appears twice). ``unit`` and ``doc`` feed the documentation table.
    """

    path: str
    dist: str = "uniform"
    low: float = 0.0
    high: float = 1.0
    mean: float = 0.0
    std: float = 1.0
    choices: tuple = ()
    mode: str = "set"
    unit: str = ""
    doc: str = ""
    tied: tuple = ()

    def __post_init__(self):
        for p in (self.path, *self.tied):
            if not _PATH.match(p):
                raise ValueError(
                    f"dispersion path {p!r} is not a dotted path like params.k1 or x0[2]"
                )
        check_choice(f"distribution of {self.path}", self.dist, DISTRIBUTIONS)
        check_choice(f"mode of {self.path}", self.mode, MODES)
        bad = lambda what, v: ValueError(f"dispersion {self.path}: {what}, got {v!r}")
        if self.dist in ("uniform", "loguniform", "truncnormal") and not self.low <= self.high:
            raise bad("low must be <= high", (self.low, self.high))
        if self.dist == "loguniform" and not self.low > 0:
            raise bad("loguniform needs low > 0", self.low)
        if self.dist in ("normal", "truncnormal") and not self.std > 0:
            raise bad("std must be > 0", self.std)
        if self.dist == "choice" and not self.choices:
            raise bad("choice needs a non-empty choices tuple", self.choices)
        for v in (self.low, self.high, self.mean, self.std, *self.choices):
            if not math.isfinite(float(v)):
                raise bad("every number must be finite", v)

    @property
    def continuous(self) -> bool:
        return self.dist != "choice"

    @property
    def virtual(self) -> bool:
        return self.path.split(".")[0].split("[")[0] not in SCENARIO_FIELDS

    def from_unit(self, u):
        """Inverse CDF: u ∈ (0, 1) -> value (differentiable except for 'choice')."""
        if self.dist == "uniform":
            return self.low + u * (self.high - self.low)
        if self.dist == "loguniform":
            return jnp.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        if self.dist == "normal":
            return self.mean + self.std * ndtri(u)
        if self.dist == "truncnormal":
            a = ndtr((self.low - self.mean) / self.std)
            b = ndtr((self.high - self.mean) / self.std)
            return jnp.clip(self.mean + self.std * ndtri(a + u * (b - a)), self.low, self.high)
        idx = jnp.clip(jnp.floor(u * len(self.choices)).astype(jnp.int32), 0, len(self.choices) - 1)
        return jnp.asarray(self.choices, dtype=jnp.asarray(u).dtype)[idx]

    def box(self) -> tuple[float, float]:
        """The range of values (finite for bounded laws; ±4σ for 'normal')."""
        if self.dist == "normal":
            return (self.mean - 4 * self.std, self.mean + 4 * self.std)
        if self.dist == "choice":
            return (float(min(self.choices)), float(max(self.choices)))
        return (self.low, self.high)

    def describe(self) -> str:
        if self.dist == "uniform":
            law = f"U({self.low:g}, {self.high:g})"
        elif self.dist == "loguniform":
            law = f"logU({self.low:g}, {self.high:g})"
        elif self.dist == "normal":
            law = f"N({self.mean:g}, {self.std:g}²)"
        elif self.dist == "truncnormal":
            law = f"N({self.mean:g}, {self.std:g}²) on [{self.low:g}, {self.high:g}]"
        else:
            law = "one of {" + ", ".join(f"{c:g}" for c in self.choices) + "}"
        how = {"scale": "× nominal", "add": "+ nominal", "set": ""}[self.mode]
        return f"{law} {how}".strip()


def _parse(path: str) -> list:
    m = _PATH.match(path)
    head, rest = m.group(1), m.group(2)
    parts: list[Any] = [head]
    for name, idx in re.findall(r"\.([A-Za-z_]\w*)|\[(\d+)\]", rest):
        parts.append(name if name else int(idx))
    return parts


def _get(obj, parts):
    for p in parts:
        obj = obj[p] if isinstance(p, int) else getattr(obj, p)
    return obj


def _set(obj, parts, fn):
    head, rest = parts[0], parts[1:]
    if isinstance(head, int):
        arr = jnp.asarray(obj)
        if head >= arr.shape[0]:
            raise ValueError(f"dispersion index [{head}] out of range for shape {arr.shape}")
        return arr.at[head].set(_set(arr[head], rest, fn) if rest else fn(arr[head]))
    if not dataclasses.is_dataclass(obj) or head not in {f.name for f in dataclasses.fields(obj)}:
        raise ValueError(f"dispersion path: {type(obj).__name__} has no field {head!r}")
    cur = getattr(obj, head)
    new = _set(cur, rest, fn) if rest else fn(jnp.asarray(cur))
    return dataclasses.replace(obj, **{head: new})


@dataclasses.dataclass(frozen=True)
class Dispersion:
    """The uncertain inputs of a scenario; ``dispersion(key, sc)`` draws one sample.

    ``correlation``: optional (d, d) correlation matrix (nested tuples) of the normal scores of the
    entries, in entry order (a Gaussian copula: marginals are kept, ranks are correlated).
    ``finish(sc, values) -> sc``: optional hook run after the paths are written, with every drawn
    value by name (virtual entries included).
    """

    entries: tuple = ()
    correlation: tuple | None = None
    finish: Callable | None = None

    def __post_init__(self):
        object.__setattr__(self, "entries", tuple(self.entries))
        names = [e.path for e in self.entries]
        if len(set(names)) != len(names):
            raise ValueError(f"dispersion entries repeat a path: {names}")
        if self.correlation is not None:
            c = np.asarray(self.correlation, dtype=float)
            d = len(self.entries)
            if c.shape != (d, d):
                raise ValueError(f"correlation must be {d}×{d} (one row per entry), got {c.shape}")
            if not np.allclose(c, c.T) or not np.allclose(np.diag(c), 1.0):
                raise ValueError("correlation must be symmetric with a unit diagonal")
            if np.linalg.eigvalsh(c).min() <= 0:
                raise ValueError("correlation must be positive definite")
            object.__setattr__(self, "correlation", tuple(map(tuple, c.tolist())))

    # -- structure -------------------------------------------------------------------------------
    @property
    def names(self) -> tuple[str, ...]:
        return tuple(e.path for e in self.entries)

    @property
    def continuous(self) -> np.ndarray:
        return np.array([e.continuous for e in self.entries], dtype=bool)

    def __len__(self):
        return len(self.entries)

    def entry(self, path: str) -> Uncertain:
        for e in self.entries:
            if e.path == path:
                return e
        raise ValueError(f"unknown dispersion entry {path!r}; entries are {list(self.names)}")

    def replace_entry(self, path: str, **changes) -> Dispersion:
        """Override one entry's law, e.g. ``replace_entry('params.Ks1', low=0.5, high=1.5)``."""
        old = self.entry(path)
        new = dataclasses.replace(old, **changes)
        return dataclasses.replace(
            self, entries=tuple(new if e is old else e for e in self.entries)
        )

    def without(self, *paths: str) -> Dispersion:
        for p in paths:
            self.entry(p)
        keep = [i for i, e in enumerate(self.entries) if e.path not in paths]
        corr = None
        if self.correlation is not None:
            c = np.asarray(self.correlation)[np.ix_(keep, keep)]
            corr = tuple(map(tuple, c.tolist()))
        return dataclasses.replace(
            self, entries=tuple(self.entries[i] for i in keep), correlation=corr
        )

    def with_entries(self, *entries: Uncertain) -> Dispersion:
        if self.correlation is not None:
            raise ValueError("add entries before setting a correlation matrix")
        return dataclasses.replace(self, entries=self.entries + tuple(entries))

    def correlated(self, pairs: dict) -> Dispersion:
        """Set correlations from ``{(path_a, path_b): rho}`` (others 0)."""
        d = len(self.entries)
        c = np.eye(d) if self.correlation is None else np.array(self.correlation)
        idx = {p: i for i, p in enumerate(self.names)}
        for (a, b), rho in pairs.items():
            for p in (a, b):
                self.entry(p)
            c[idx[a], idx[b]] = c[idx[b], idx[a]] = float(rho)
        return dataclasses.replace(self, correlation=tuple(map(tuple, c.tolist())))

    # -- drawing ----------------------------------------------------------------------------------
    def unit(self, key, dtype=jnp.float32):
        """One draw of u ∈ (0, 1)^d (correlated through the copula when a correlation is set)."""
        d = len(self.entries)
        if self.correlation is None:
            return jax.random.uniform(key, (d,), dtype, minval=1e-7, maxval=1.0 - 1e-7)
        chol = jnp.linalg.cholesky(jnp.asarray(self.correlation, dtype))
        z = chol @ jax.random.normal(key, (d,), dtype)
        return jnp.clip(ndtr(z), 1e-7, 1.0 - 1e-7)

    def values(self, u):
        """Physical values (d,) from unit coordinates u (d,)."""
        return jnp.stack([e.from_unit(u[i]) for i, e in enumerate(self.entries)])

    def apply(self, sc, values):
        """Write ``values`` (d,) into ``sc`` at the entries' paths; then run ``finish``."""
        for i, e in enumerate(self.entries):
            if e.virtual:
                continue
            v = values[i]
            for path in (e.path, *e.tied):
                parts = _parse(path)
                if e.mode == "scale":
                    fn = lambda old, v=v: old * v
                elif e.mode == "add":
                    fn = lambda old, v=v: old + v
                else:
                    fn = lambda old, v=v: jnp.broadcast_to(v, jnp.shape(old)).astype(
                        jnp.result_type(old)
                    )
                sc = _set(sc, parts, fn)
        if self.finish is not None:
            sc = self.finish(sc, {e.path: values[i] for i, e in enumerate(self.entries)})
        return sc

    def draw(self, key, sc):
        """(scenario, values) for one key."""
        dtype = jnp.result_type(jnp.asarray(sc.x0))
        v = self.values(self.unit(key, dtype))
        return self.apply(sc, v), v

    def __call__(self, key, sc):
        return self.draw(key, sc)[0]

    def nominal_values(self, sc) -> np.ndarray:
        """The values at which ``apply`` reproduces the nominal scenario (1 scale, 0 add)."""
        out = []
        for e in self.entries:
            if e.mode == "scale":
                out.append(1.0)
            elif e.mode == "add":
                out.append(0.0)
            elif e.virtual:
                out.append(
                    float(np.clip(e.mean, *e.box())) if e.continuous else float(e.choices[0])
                )
            else:
                out.append(float(np.ravel(np.asarray(_get(sc, _parse(e.path))))[0]))
        return np.asarray(out)

    def table(self) -> list[list[str]]:
        """Rows (path, law, unit, description) for documentation."""
        return [
            [
                e.path + (f" (and {', '.join(e.tied)})" if e.tied else ""),
                e.describe(),
                e.unit,
                e.doc,
            ]
            for e in self.entries
        ]


_ENTRY_FIELDS = {f.name for f in dataclasses.fields(Uncertain)} - {"path"}


def apply_overrides(disp, changes: dict, correlations: dict | None = None):
    """``changes``: {path: {field: value}} for existing entries, or a full law for a new path
    (must name ``dist``); ``correlations``: {(path_a, path_b): rho}."""
    if not isinstance(disp, Dispersion):
        raise ValueError(
            "this scenario's sampler is a plain function; its laws cannot be overridden"
        )
    for path, fields in changes.items():
        bad = sorted(set(fields) - _ENTRY_FIELDS)
        if bad:
            raise ValueError(
                f"dispersion {path}: unknown field {bad[0]!r}; fields are {sorted(_ENTRY_FIELDS)}"
            )
        if "choices" in fields:
            fields = {**fields, "choices": tuple(fields["choices"])}
        if "tied" in fields:
            fields = {**fields, "tied": tuple(fields["tied"])}
        if path in disp.names:
            disp = disp.replace_entry(path, **fields)
        elif "dist" in fields:
            disp = disp.with_entries(Uncertain(path, **fields))
        else:
            raise ValueError(
                f"unknown dispersion entry {path!r}; entries are {list(disp.names)} "
                "(a new entry must give its dist)"
            )
    if correlations:
        disp = disp.correlated(correlations)
    return disp


def load_overrides(path) -> tuple[dict, dict]:
    """Read a TOML file of dispersion overrides::

    [entries."params.Ks1"]            # change a law
    low = 0.7
    high = 1.3
    [entries."params.J11"]            # or add one
    dist = "normal"
    mean = 1.0
    std = 0.05
    mode = "scale"
    [correlations]
    "params.Ks1 params.Ks2" = 0.6     # two paths separated by a space
    """
    import tomllib

    try:
        with open(path, "rb") as f:
            data = tomllib.load(f)
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ValueError(f"cannot read dispersion file {path}: {err}") from err
    unknown = sorted(set(data) - {"entries", "correlations"})
    if unknown:
        raise ValueError(
            f"dispersion file {path}: unknown table {unknown[0]!r} "
            '(use [entries."PATH"] and [correlations])'
        )
    corr = {}
    for key, rho in data.get("correlations", {}).items():
        pair = key.split()
        if len(pair) != 2:
            raise ValueError(f"dispersion file {path}: correlation key {key!r} must be two paths")
        corr[tuple(pair)] = float(rho)
    return dict(data.get("entries", {})), corr
