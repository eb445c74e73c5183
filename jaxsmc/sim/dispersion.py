"""Dispersions: the uncertain inputs of a Monte-Carlo study, as data.

A ``Dispersion`` is a tuple of ``Uncertain`` entries, each a named quantity with a distribution, and
an optional correlation matrix (a Gaussian copula). A draw goes key -> unit vector u ∈ (0, 1)^d ->
physical values (inverse CDFs) -> scenario (each value written at its path). Because the map from u
to the scenario is explicit and differentiable for the continuous entries, the same object serves
random sampling, gradient sensitivity and worst-case search over the box.

Paths name where a value goes: ``params.Ks1``, ``params.dist_amp[1]``, ``x0[0]``. ``mode`` says how:
``scale`` multiplies the nominal value, ``add`` adds to it, ``set`` replaces it. A path that does
not start with a Scenario input (``fault.kind``) is *virtual*: its value only reaches the ``finish``
hook, which builds structured inputs (a fault schedule) from the drawn values. Virtual names must be
declared by the dispersion (``virtual=``); any other path must resolve into the scenario.

Coordinates. A sample's continuous inputs are a differentiable function of its unit coordinates
u ∈ (0, 1)^d (``Dispersion.values``) and of standard normals z ∈ R^d (``Dispersion.from_normal``:
u = Φ(z), through the copula when a correlation is set), so a gradient or a rare-event estimator
can act on either (``jaxsmc.sim.limit_state``).

Samplers. The core takes two kinds of sampler: a ``Dispersion`` and a ``FunctionSampler``, which
wraps a plain function ``fn(key, sc) -> sc``. ``as_sampler`` makes one of either at the edge (every
analysis, ``sim.batch``'s entry points); anything else is refused there, naming the value.

``Dispersion.validate(sc)`` checks a dispersion against the nominal scenario on the host, before any
rollout: every path resolves, every value its laws can draw gives a scenario that passes
``Scenario.validate`` (each entry at each end of its support, a 'normal' law at mean ± 8σ), every
entry reaches the scenario, and the preset's own ``check`` hook passes; it returns warnings.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import numbers
from collections.abc import Callable
from functools import partial
from typing import ClassVar

import jax
import jax.numpy as jnp
import numpy as np
from jax.scipy.special import ndtr, ndtri

from jaxsmc import paths
from jaxsmc.pytree import check_choice, state_dtype
from jaxsmc.storage import not_utf8

__all__ = ["Uncertain", "Dispersion", "FunctionSampler", "as_sampler", "DISTRIBUTIONS", "MODES"]

DISTRIBUTIONS = ("uniform", "loguniform", "normal", "truncnormal", "choice")
MODES = ("scale", "add", "set")
#: The Scenario leaves a dispersion path may start with (anything else must be declared virtual).
SCENARIO_FIELDS = ("params", "model", "gains", "ref_params", "x0", "sensor_noise")
#: The parameters each law needs (given explicitly when an override switches to that law).
LAW_PARAMS = {
    "uniform": ("low", "high"),
    "loguniform": ("low", "high"),
    "normal": ("mean", "std"),
    "truncnormal": ("mean", "std", "low", "high"),
    "choice": ("choices",),
}
#: A 'normal' law is checked against the parameter's valid range at mean ± NORMAL_SIGMAS·σ. The
#: sampler clips u to [1e-7, 1 − 1e-7], so no draw lies beyond ±5.3σ: the check covers every draw.
NORMAL_SIGMAS = 8.0
#: A truncnormal that keeps less than this share of its normal's mass is reported (a warning).
TRUNCATION_WARN = 0.99


def _is_number(v) -> bool:
    """A real number (Python, NumPy or a 0-d array), not a bool or a string."""
    if isinstance(v, (bool, str)) or v is None:
        return False
    if isinstance(v, numbers.Real):
        return True
    shape, dtype = getattr(v, "shape", None), getattr(v, "dtype", None)
    return shape == () and dtype is not None and np.dtype(dtype).kind in "iuf"


def _head(path: str) -> str:
    return path.split(".")[0].split("[")[0]


@dataclasses.dataclass(frozen=True)
class Uncertain:
    """One uncertain quantity.

    ``dist``: 'uniform' (low, high), 'loguniform' (low, high > 0), 'normal' (mean, std),
    'truncnormal' (mean, std, clipped to [low, high]), 'choice' (uniform over ``choices``; not
    differentiable; ``labels``: optional names of the choices, one each, which reports show
    instead of the codes). ``tied``: further paths that receive the same value (e.g. a damping
    that appears twice). ``unit`` and ``doc`` feed the documentation table.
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
    labels: tuple = ()

    def __post_init__(self):
        bad = lambda what, v: ValueError(f"dispersion {self.path}: {what}, got {v!r}")
        if not isinstance(self.path, str):
            raise ValueError(f"a dispersion path must be a string, got {self.path!r}")
        for field in ("low", "high", "mean", "std"):
            if not _is_number(getattr(self, field)):
                raise bad(f"{field} must be a number", getattr(self, field))
        if not isinstance(self.choices, (tuple, list)):
            raise bad("choices must be a list of numbers", self.choices)
        for c in self.choices:
            if not _is_number(c):
                raise bad("choices must be numbers", c)
        if not isinstance(self.tied, (tuple, list)) or not all(
            isinstance(p, str) for p in self.tied
        ):
            raise bad("tied must be a list of paths", self.tied)
        object.__setattr__(self, "choices", tuple(self.choices))
        object.__setattr__(self, "tied", tuple(self.tied))
        object.__setattr__(self, "labels", tuple(self.labels))
        if self.labels and (
            len(self.labels) != len(self.choices)
            or not all(isinstance(x, str) for x in self.labels)
        ):
            raise bad(f"labels must be {len(self.choices)} strings, one per choice", self.labels)
        for field in ("unit", "doc", "dist", "mode"):
            if not isinstance(getattr(self, field), str):
                raise bad(f"{field} must be a string", getattr(self, field))
        for p in (self.path, *self.tied):
            if not paths.PATH.match(p):
                raise ValueError(
                    f"dispersion path {p!r} is not a dotted path like params.k1 or x0[2]"
                )
        check_choice(f"distribution of {self.path}", self.dist, DISTRIBUTIONS)
        check_choice(f"mode of {self.path}", self.mode, MODES)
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
        """True when the path does not start with a Scenario input (a name for ``finish``)."""
        return _head(self.path) not in SCENARIO_FIELDS

    def support(self) -> tuple[float, float]:
        """The range of values a draw can take: [low, high] for bounded laws, mean ± 8σ for
        'normal' (beyond every draw, see ``NORMAL_SIGMAS``), [min, max] of the choices."""
        if self.dist == "normal":
            return (self.mean - NORMAL_SIGMAS * self.std, self.mean + NORMAL_SIGMAS * self.std)
        return self.box()

    def ends(self) -> list[tuple[str, float]]:
        """(label, value) pairs at which ``Dispersion.validate`` tries the entry."""
        if self.dist == "choice":
            return [("choice", float(c)) for c in self.choices]
        lo, hi = self.support()
        if self.dist == "normal":
            k = f"{NORMAL_SIGMAS:g}σ"
            return [(f"mean − {k}", lo), (f"mean + {k}", hi)]
        return [("low", lo), ("high", hi)]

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


def _set(sc, parts, fn, path=None):
    """``sc`` with ``fn(old)`` written at ``parts`` (traceable)."""
    path = path or paths.show(parts)
    return paths.update(
        sc, parts, lambda cur, static: _leaf(cur, fn, path), f"dispersion path {path!r}"
    )


def _step(obj, parts, i, path):
    return paths.step(obj, parts, i, f"dispersion path {path!r}")


def _leaf(cur, fn, path):
    if dataclasses.is_dataclass(cur) or cur is None:
        what = "None" if cur is None else f"a {type(cur).__name__}"
        raise ValueError(
            f"dispersion path {path!r} ends at {what}, not a number or array"
            + (
                f"; disperse one of its fields ({', '.join(_leaf_paths(cur, path)[:6])}, ...)"
                if cur is not None
                else ""
            )
        )
    return fn(jnp.asarray(cur))


def _leaf_paths(obj, prefix: str) -> list[str]:
    """Every dispersible path under ``obj`` (fields, whole arrays and their elements)."""
    if obj is None:
        return []
    if dataclasses.is_dataclass(obj):
        out = []
        for f in dataclasses.fields(obj):
            if not f.metadata.get("static", False):
                out += _leaf_paths(getattr(obj, f.name), f"{prefix}.{f.name}")
        return out
    shape = np.shape(obj)
    out = [prefix]
    if shape and shape[0] <= 64:
        for i in range(shape[0]):
            out += _leaf_paths(obj[i], f"{prefix}[{i}]")
    return out


def scenario_paths(sc) -> list[str]:
    """Every path a dispersion entry may target in ``sc`` (what ``validate`` accepts)."""
    return [p for head in SCENARIO_FIELDS for p in _leaf_paths(getattr(sc, head, None), head)]


def _nearest(path: str, valid) -> str:
    near = difflib.get_close_matches(path, list(valid), n=1, cutoff=0.5)
    return f"; nearest valid path: {near[0]!r}" if near else ""


@dataclasses.dataclass(frozen=True)
class Dispersion:
    """The uncertain inputs of a scenario; ``dispersion(key, sc)`` draws one sample.

    ``correlation``: optional (d, d) correlation matrix (nested tuples) of the normal scores of the
    entries, in entry order (a Gaussian copula: marginals are kept, ranks are correlated).
    ``finish(sc, values) -> sc``: optional hook run after the paths are written, with every drawn
    value by name (virtual entries included).
    ``virtual``: the names ``finish`` reads that are not scenario paths (``fault.kind1``), or
    prefixes ending in ``*`` (``fault.*``); an entry whose path neither starts with a scenario input
    (``SCENARIO_FIELDS``) nor is declared here is refused. A declared name without a ``*`` must
    stay among the entries (``finish`` reads it).
    ``check(sc, dispersion) -> list[str]``: optional preset-specific host-side check run by
    ``validate``; raises ValueError for a refused input, returns warnings.
    """

    entries: tuple = ()
    correlation: tuple | None = None
    finish: Callable | None = None
    virtual: tuple = ()
    check: Callable | None = None

    def __post_init__(self):
        object.__setattr__(self, "entries", tuple(self.entries))
        object.__setattr__(self, "virtual", tuple(self.virtual))
        for e in self.entries:
            if not isinstance(e, Uncertain):
                raise ValueError(f"dispersion entries must be Uncertain(...), got {e!r}")
        for v in self.virtual:
            name = v[:-1].rstrip(".") if isinstance(v, str) and v.endswith("*") else v
            if (
                not isinstance(v, str)
                or not paths.PATH.match(name)
                or _head(name) in SCENARIO_FIELDS
            ):
                raise ValueError(
                    f"virtual name {v!r} must be a dotted name (or prefix ending in '*') that "
                    f"does not start with a scenario input ({', '.join(SCENARIO_FIELDS)})"
                )
        for e in self.entries:
            if not e.virtual:
                continue
            if not self.is_virtual(e.path):
                raise ValueError(self._undeclared(e.path))
            if e.tied:
                raise ValueError(f"dispersion {e.path}: a virtual entry cannot have tied paths")
        for e in self.entries:
            for p in e.tied:
                if _head(p) not in SCENARIO_FIELDS:
                    raise ValueError(self._undeclared(p))
        names = [e.path for e in self.entries]
        if len(set(names)) != len(names):
            raise ValueError(f"dispersion entries repeat a path: {names}")
        if self.correlation is not None:
            c = np.asarray(self.correlation, dtype=float)
            d = len(self.entries)
            if c.shape != (d, d):
                raise ValueError(f"correlation must be {d}×{d} (one row per entry), got {c.shape}")
            bad = np.argwhere(~np.isfinite(c) | (np.abs(c) > 1))
            if len(bad):
                i, j = bad[0]
                raise ValueError(
                    f"correlation of {names[i]} and {names[j]} must be a number in [-1, 1], "
                    f"got {c[i, j]:g}"
                )
            if not np.allclose(c, c.T) or not np.allclose(np.diag(c), 1.0):
                i, j = np.argwhere(~np.isclose(c, c.T) | (np.eye(d, dtype=bool) & (c != 1)))[0]
                what = "1 (an entry with itself)" if i == j else f"{c[j, i]:g} (symmetric)"
                raise ValueError(
                    f"correlation of {names[i]} and {names[j]} must be {what}, got {c[i, j]:g}"
                )
            if np.linalg.eigvalsh(c).min() <= 0:
                raise ValueError(
                    "correlation matrix must be positive definite: these pairwise correlations "
                    f"cannot hold together ({_pairs(names, c)})"
                )
            object.__setattr__(self, "correlation", tuple(map(tuple, c.tolist())))

    # -- structure -------------------------------------------------------------------------------
    def is_virtual(self, path: str) -> bool:
        """True when ``path`` is a virtual name this dispersion declares."""
        for v in self.virtual:
            if path == v or (v.endswith("*") and path.startswith(v[:-1])):
                return True
        return False

    def _undeclared(self, path: str) -> str:
        head = _head(path)
        declared = list(self.virtual)
        heads = list(SCENARIO_FIELDS) + sorted({_head(v.rstrip("*")) for v in declared})
        near = difflib.get_close_matches(path, [v for v in declared if "*" not in v], n=1)
        if not near:
            h = difflib.get_close_matches(head, heads, n=1, cutoff=0.5)
            near = [h[0] + path[len(head) :]] if h else []
        return (
            f"dispersion path {path!r}: {head!r} is neither a scenario input "
            f"({', '.join(SCENARIO_FIELDS)}) nor a virtual name this dispersion declares"
            + (
                f" ({', '.join(declared[:4])}{', ...' if len(declared) > 4 else ''})"
                if declared
                else ""
            )
            + (f"; nearest valid path: {near[0]!r}" if near else "")
        )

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
        near = difflib.get_close_matches(str(path), list(self.names), n=1, cutoff=0.5)
        raise ValueError(
            f"unknown dispersion entry {path!r}"
            + (f" (nearest: {near[0]!r})" if near else "")
            + f"; entries are {list(self.names)}"
        )

    def replace_entry(self, path: str, **changes) -> Dispersion:
        """Override one entry's law, e.g. ``replace_entry('params.Ks1', low=0.5, high=1.5)``.

        Switching ``dist`` needs every parameter of the new law (``LAW_PARAMS``): the old law's
        numbers never stand in for the new one's. A parameter the (new) law does not use is
        refused rather than ignored.
        """
        old = self.entry(path)
        _check_law_fields(path, old.dist, changes)
        if ("choices" in changes or "dist" in changes) and "labels" not in changes:
            changes = {**changes, "labels": ()}  # names of the old choices no longer apply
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

    def from_normal(self, z):
        """Unit coordinates u (d,) from standard normals z (d,): u = Φ(L z), L the Cholesky factor
        of the correlation (the identity when none is set), clipped to [1e-7, 1 − 1e-7] as
        ``unit`` clips its draws. For z ~ N(0, I) u has the law of ``unit``'s draws, and for
        z = ``normal(key)`` it is ``unit(key)`` (to rounding: an uncorrelated ``unit`` draws u
        itself). Differentiable in z (zero beyond the clip, |z| ≳ 5.2)."""
        z = jnp.asarray(z)
        if self.correlation is not None:
            z = jnp.linalg.cholesky(jnp.asarray(self.correlation, z.dtype)) @ z
        return jnp.clip(ndtr(z), 1e-7, 1.0 - 1e-7)

    def normal(self, key, dtype=jnp.float32):
        """The standard normals z (d,) of the draw ``unit(key)``: ``from_normal(z)`` is that u (the
        copula's own normals when a correlation is set, Φ⁻¹(u) otherwise)."""
        if self.correlation is None:
            return ndtri(self.unit(key, dtype))
        return jax.random.normal(key, (len(self.entries),), dtype)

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
                parts = paths.parse(path)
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
        dtype = state_dtype(sc.x0)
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
                out.append(float(np.ravel(np.asarray(paths.get(sc, paths.parse(e.path))))[0]))
        return np.asarray(out)

    # -- host-side checks -------------------------------------------------------------------------
    def resolve(self, sc, path: str) -> None:
        """Raise a ValueError naming ``path`` and the nearest valid one unless it is a declared
        virtual name or resolves into ``sc`` (each part a field, each index in range, no index
        into a scalar, ending at a number or an array)."""
        if _head(path) not in SCENARIO_FIELDS:
            if not self.is_virtual(path):
                raise ValueError(self._undeclared(path))
            return
        parts = paths.parse(path)
        try:
            obj = getattr(sc, parts[0])
            if obj is None:
                raise ValueError(
                    f"dispersion path {path!r}: the scenario's {parts[0]} is None (set it to an "
                    "array first, e.g. --set sensor_noise=[...])"
                )
            for i in range(1, len(parts)):
                obj = _step(obj, parts, i, path)
        except ValueError as err:
            valid = scenario_paths(sc) + [v for v in self.virtual if "*" not in v]
            raise ValueError(f"{err}{_nearest(path, valid)}") from None
        _leaf(obj, lambda x: x, path)  # a number or an array (its message lists the fields)

    def validate(self, sc) -> list[str]:
        """Check this dispersion against the nominal scenario ``sc`` before any rollout.

        Raises ValueError (naming the entry, its law, the value and the reason) when a path does
        not resolve (``resolve``), a virtual name ``finish`` reads is missing, the preset's
        ``check`` refuses, an entry never changes the scenario (``finish`` overwrites it, or
        'scale' of a nominal 0), or a value the law can draw gives a scenario that fails
        ``sc.validate()``: each continuous entry at both ends of its support (a 'normal' law at
        mean ± 8σ: unbounded, it is refused for a constrained parameter; use 'truncnormal'), every
        choice, with the other entries at their nominal values (choice entries at their first,
        then at their last choice). Returns warnings (legal but noteworthy inputs).
        """
        warnings: list[str] = []
        for e in self.entries:
            for p in (e.path, *e.tied):
                self.resolve(sc, p)
                if e.continuous and not e.virtual and e.mode == "set":
                    leaf = np.asarray(paths.get(sc, paths.parse(p)))
                    if leaf.dtype.kind in "iub":
                        raise ValueError(
                            f"dispersion entry {e.path} ({e.describe()}) draws continuous values "
                            f"into {p}, an integer field ({_fmt(leaf)}), which would truncate "
                            "them: make the field a float, or give the entry a 'choice' law"
                        )
        missing = [v for v in self.virtual if "*" not in v and v not in self.names]
        if missing:
            raise ValueError(
                f"dispersion lacks the entry {missing[0]!r}, which its finish hook reads; keep it "
                "and change its law instead (e.g. a 'choice' of one value)"
            )
        if self.check is not None:
            warnings += list(self.check(sc, self))
        dtype = state_dtype(sc.x0)
        bases = self._bases(sc)
        # every trial point: (entry index or None for a base, label, value, base index)
        points = [(None, "nominal", 0.0, k) for k in range(len(bases))]
        for i, e in enumerate(self.entries):
            points += [(i, label, v, k) for label, v in e.ends() for k in range(len(bases))]
        rows = []
        for i, _, value, k in points:
            row = bases[k].copy()
            if i is not None:
                row[i] = value
            rows.append(row)
        # one compiled, vmapped apply (cached per dispersion and scenario structure), then the
        # host-side validate() of each trial scenario
        batch = jax.tree_util.tree_map(
            np.asarray, _apply_rows(self, sc, jnp.asarray(np.stack(rows), dtype))
        )
        trials = []
        for j, (i, label, value, k) in enumerate(points):
            out = jax.tree_util.tree_map(lambda x, j=j: x[j], batch)
            try:
                out.validate()
            except ValueError as err:
                if i is None:
                    raise ValueError(
                        f"dispersion at its nominal values gives an invalid scenario: {err}"
                    ) from None
                e = self.entries[i]
                hint = (
                    "; a normal law is unbounded: use dist='truncnormal' with low/high inside "
                    "the valid range"
                    if e.dist == "normal"
                    else ""
                )
                raise ValueError(
                    f"dispersion entry {e.path} ({e.dist} {e.describe()}): at {label} = "
                    f"{value:g} the sampled scenario is invalid: {err}{hint}"
                ) from None
            trials.append((i, value, k, out))
        for i, e in enumerate(self.entries):
            outs = [(v, out) for ii, v, k, out in trials if ii == i and k == 0]
            if e.virtual and len(outs) >= 2:  # read by finish: it must change something
                ends = [
                    [(v, o) for ii, v, k, o in trials if ii == i and k == b]
                    for b in range(len(bases))
                ]
                (v_lo, _), (v_hi, _) = outs[0], outs[-1]
                if np.asarray(v_lo, dtype) != np.asarray(v_hi, dtype) and all(
                    _same_tree(at[0][1], at[-1][1]) for at in ends
                ):
                    raise ValueError(
                        f"dispersion entry {e.path} ({e.describe()}) never changes the scenario: "
                        f"the finish hook gives the same scenario at {v_lo:g} and {v_hi:g}"
                    )
            if not e.virtual and len(outs) >= 2:
                (v_lo, lo), (v_hi, hi) = outs[0], outs[-1]
                a, b = (np.asarray(paths.get(o, paths.parse(e.path))) for o in (lo, hi))
                if np.asarray(v_lo, dtype) != np.asarray(v_hi, dtype) and np.array_equal(a, b):
                    why = (
                        "mode 'scale' of a nominal 0"
                        if e.mode == "scale"
                        and not np.any(np.asarray(paths.get(sc, paths.parse(e.path))))
                        else "the dispersion's finish hook overwrites it"
                    )
                    raise ValueError(
                        f"dispersion entry {e.path} ({e.describe()}) never changes the scenario "
                        f"({e.path} is {_fmt(a)} at both {v_lo:g} and {v_hi:g}: {why})"
                    )
            warnings += _law_warnings(e)
        return warnings

    def _bases(self, sc) -> list[np.ndarray]:
        """The rows ``validate`` varies one entry from: the nominal values (a virtual continuous
        value mid-support), and, when there are choice entries, the same at their last choice."""
        nominal = self.nominal_values(sc)
        for i, e in enumerate(self.entries):
            if e.virtual and e.continuous:
                nominal[i] = 0.5 * sum(e.support())
        bases = [nominal]
        if any(not e.continuous for e in self.entries):
            last = nominal.copy()
            for i, e in enumerate(self.entries):
                if not e.continuous:
                    last[i] = float(e.choices[-1])
            bases.append(last)
        return bases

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


@dataclasses.dataclass(frozen=True)
class FunctionSampler:
    """A plain sampler function ``fn(key, sc) -> sc`` as the sampler type the core takes (beside
    ``Dispersion``): ``sampler(key, sc)`` calls it. It has no named inputs (``entries`` is empty,
    ``finish`` None, ``validate`` finds nothing), so a study records the sampled plant parameters
    and initial state as its inputs. Two wrappers of the same function are equal (and hash
    alike), so a jitted program that takes one as a static argument is reused."""

    fn: Callable
    entries: ClassVar[tuple] = ()
    finish: ClassVar[None] = None

    def __post_init__(self):
        if not callable(self.fn) or isinstance(self.fn, (Dispersion, FunctionSampler, type)):
            raise ValueError(
                f"FunctionSampler needs a function sampler(key, sc) -> sc, got {self.fn!r}"
            )

    def __call__(self, key, sc):
        return self.fn(key, sc)

    def validate(self, sc) -> list[str]:
        """Nothing to check before a rollout: a function's draws are known only by running it."""
        return []


def as_sampler(obj) -> Dispersion | FunctionSampler:
    """``obj`` as a sampler the core takes: a ``Dispersion`` or a ``FunctionSampler`` as it is, a
    function ``fn(key, sc) -> sc`` wrapped once into a ``FunctionSampler``; anything else is a
    ValueError naming it."""
    if isinstance(obj, (Dispersion, FunctionSampler)):
        return obj
    if callable(obj) and not isinstance(obj, type):
        return FunctionSampler(obj)
    raise ValueError(
        "a sampler must be a Dispersion or a function sampler(key, sc) -> sc, got "
        f"{obj!r} ({type(obj).__name__})"
    )


def lost_settings(sc, nominal, sampler) -> list[str]:
    """The settings of ``sc`` that no sample of ``sampler`` sees, one line each.

    A setting is a leaf element of a Scenario input (``SCENARIO_FIELDS``) where ``sc`` differs
    from ``nominal`` (the scenario it was made from, e.g. the registered one). It is lost when the
    drawn scenario is the same with and without it: a 'set' entry or the ``finish`` hook replaces
    it. A ``Dispersion`` is drawn at its nominal values (choice entries at their first choice, then
    at their last), a sampler function at eight fixed keys. A setting every one of eight random
    draws holds anyway (a 'choice' of that one value) is not lost. Fields whose structure differs
    from ``nominal``'s (another gains type, say) are not compared.
    """
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(0), i))(jnp.arange(8))
    if isinstance(sampler, Dispersion):
        rows = jnp.asarray(np.stack(sampler._bases(sc)), state_dtype(sc.x0))

        def draw(s):
            return _apply_rows(sampler, s.core(), rows)
    else:

        def draw(s):
            return _draw_keys(sampler, s.core(), keys)

    drawn = {}  # the draws of sc itself, made on first need

    def base():
        if "base" not in drawn:
            drawn["base"] = draw(sc)
        return drawn["base"]

    def random():
        if "random" not in drawn:
            drawn["random"] = _draw_keys(sampler, sc.core(), keys)
        return drawn["random"]

    def same(out) -> bool:
        """Whether the draws ``out`` equal the draws of ``sc`` itself, leaf for leaf."""
        return _same_tree(base(), out)

    def carried(head, value, j=None, idx=()) -> bool:
        """Whether eight random draws all hold ``value`` at ``head`` (its leaf j, element idx)
        anyway: a setting the dispersion repeats (a 'choice' of that one value) is not lost."""
        got = jax.tree_util.tree_leaves(getattr(random(), head, None))
        want = jax.tree_util.tree_leaves(value) if j is None else [value]
        got = got if j is None else [np.asarray(got[j])[(slice(None), *idx)]]
        return len(got) == len(want) > 0 and all(
            np.array_equal(
                np.asarray(g), np.broadcast_to(np.asarray(w, np.asarray(g).dtype), np.shape(g))
            )
            for g, w in zip(got, want)
        )

    lost = []
    for head in SCENARIO_FIELDS:
        a, b = getattr(sc, head, None), getattr(nominal, head, None)
        if a is None:
            continue
        if b is None:  # set where the nominal has none (sensor noise): the whole field
            if same(draw(sc.replace(**{head: None}))) and not carried(head, a):
                lost.append(f"{head} = {_fmt(a)} (nominal None)")
            continue
        leaves, tree = jax.tree_util.tree_flatten_with_path(a)
        if tree != jax.tree_util.tree_structure(b):
            continue
        for j, ((key, x), y) in enumerate(zip(leaves, jax.tree_util.tree_leaves(b))):
            x, y = np.asarray(x), np.asarray(y)
            # floats compared in float32: a scenario built in float32 and cast to float64 (or the
            # other way) has set nothing
            coarse = np.float32 if x.dtype.kind == y.dtype.kind == "f" else x.dtype
            xs, ys = x.astype(coarse), y.astype(coarse)
            if x.shape == y.shape and np.array_equal(xs, ys, equal_nan=True):
                continue
            shown, y = y, y.astype(x.dtype)  # the nominal as it is, for the message
            name = head + jax.tree_util.keystr(key)
            # element by element where the leaf is small and only its values differ
            if x.shape == y.shape and 0 < x.size <= 64:
                eq = xs == ys
                if xs.dtype.kind == "f":
                    eq |= np.isnan(xs) & np.isnan(ys)
                items = [(np.unravel_index(k, x.shape), k) for k in np.flatnonzero(~eq)]
            else:
                items = [(None, None)]
            for idx, k in items:
                old = y if k is None else x.copy()
                if k is not None:
                    old.flat[k] = y.flat[k]
                flat = [v for _, v in leaves]
                flat[j] = old.item() if isinstance(flat[j], (int, float, bool)) else old
                variant = sc.replace(**{head: jax.tree_util.tree_unflatten(tree, flat)})
                value = x if idx is None else x[idx]
                if same(draw(variant)) and not carried(head, value, j, idx or ()):
                    at = name + "".join(f"[{i}]" for i in idx) if idx is not None else name
                    was = shown if idx is None or shown.shape != x.shape else shown[idx]
                    lost.append(f"{at} = {_fmt(value)} (nominal {_fmt(was)})")
    return lost


@partial(jax.jit, static_argnums=0)
def _draw_keys(sampler, sc, keys):
    """``sampler(key, sc)`` for every key, as one batch."""
    return jax.vmap(lambda k: sampler(k, sc))(keys)


@partial(jax.jit, static_argnums=0)
def _apply_rows(disp, sc, rows):
    """``disp.apply(sc, row)`` for every row of ``rows`` (n, d), as one batch."""
    return jax.vmap(lambda row: disp.apply(sc, row))(rows)


def _same_tree(a, b) -> bool:
    """Whether two pytrees have one structure and equal leaves (NaN equal to NaN)."""
    (p, tp), (q, tq) = jax.tree_util.tree_flatten(a), jax.tree_util.tree_flatten(b)
    return tp == tq and all(
        np.array_equal(np.asarray(u), np.asarray(w), equal_nan=True) for u, w in zip(p, q)
    )


def _pairs(names, c) -> str:
    """The off-diagonal correlations of ``c``, in words (at most four)."""
    out = [
        f"{names[i]}~{names[j]} {c[i, j]:g}"
        for i in range(len(names))
        for j in range(i + 1, len(names))
        if c[i, j]
    ]
    return ", ".join(out[:4]) + (f" and {len(out) - 4} more" if len(out) > 4 else "")


def _fmt(a) -> str:
    a = np.asarray(a)
    return f"{a.item():g}" if a.size == 1 else np.array2string(a, threshold=6)


def _law_warnings(e: Uncertain) -> list[str]:
    out = []
    if e.dist == "truncnormal":

        def cdf(x):
            return 0.5 * (1.0 + math.erf((x - e.mean) / (e.std * math.sqrt(2.0))))

        kept = cdf(e.high) - cdf(e.low)
        if kept < TRUNCATION_WARN:
            out.append(
                f"dispersion entry {e.path}: {e.describe()} keeps {kept:.1%} of the normal's "
                f"mass; its draws do not have mean {e.mean:g} and std {e.std:g}"
            )
    if e.continuous and e.dist != "normal" and e.low == e.high:
        out.append(f"dispersion entry {e.path}: {e.describe()} has zero width (a constant)")
    if e.dist == "choice" and len(set(e.choices)) == 1:
        out.append(f"dispersion entry {e.path}: {e.describe()} has one value (a constant)")
    return out


_ENTRY_FIELDS = {f.name for f in dataclasses.fields(Uncertain)} - {"path"}
_ALL_LAW_PARAMS = {"low", "high", "mean", "std", "choices"}


def _check_law_fields(path: str, old_dist: str | None, fields: dict) -> None:
    """The law's parameters are given when ``dist`` changes; no field the law does not use."""
    dist = fields.get("dist", old_dist)
    if not isinstance(dist, str):
        raise ValueError(f"dispersion {path}: dist must be a string, got {dist!r}")
    check_choice(f"distribution of {path}", dist, DISTRIBUTIONS)
    need = LAW_PARAMS[dist]
    if dist != old_dist:
        missing = [k for k in need if k not in fields]
        if missing:
            how = "switching its law" if old_dist else "a new entry"
            raise ValueError(
                f"dispersion {path}: {how} to {dist!r} needs {', '.join(need)} given "
                f"explicitly (missing {', '.join(missing)})"
            )
    unused = sorted(k for k in fields if k in _ALL_LAW_PARAMS and k not in need)
    if unused:
        raise ValueError(
            f"dispersion {path}: {unused[0]!r} is not a parameter of the law {dist!r} "
            f"(which takes {', '.join(need)}); give dist to switch laws"
        )


def apply_overrides(disp, changes: dict, correlations: dict | None = None):
    """``changes``: {path: {field: value}} for existing entries, or a full law for a new path
    (must name ``dist`` and that law's parameters); ``correlations``: {(path_a, path_b): rho}.

    Every value is checked: numbers for low/high/mean/std, a list of numbers for choices, strings
    for dist/mode/unit/doc, a list of paths for tied; an error names the entry and the field.
    """
    if not isinstance(disp, Dispersion):
        raise ValueError(
            "this scenario's sampler is a plain function; its laws cannot be overridden"
        )
    for path, fields in changes.items():
        if not isinstance(fields, dict):
            raise ValueError(
                f"dispersion {path}: expected a table of fields "
                f"({', '.join(sorted(_ENTRY_FIELDS))}), got {fields!r}"
            )
        bad = sorted(set(fields) - _ENTRY_FIELDS)
        if bad:
            raise ValueError(
                f"dispersion {path}: unknown field {bad[0]!r}; fields are {sorted(_ENTRY_FIELDS)}"
            )
        for key in ("choices", "tied"):
            if key in fields:
                if not isinstance(fields[key], (list, tuple)):
                    what = "numbers" if key == "choices" else "paths"
                    raise ValueError(
                        f"dispersion {path}: {key} must be a list of {what}, got {fields[key]!r}"
                    )
                fields = {**fields, key: tuple(fields[key])}
        if path in disp.names:
            disp = disp.replace_entry(path, **fields)
        elif "dist" in fields:
            _check_law_fields(path, None, fields)
            disp = disp.with_entries(Uncertain(path, **fields))
        else:
            near = difflib.get_close_matches(str(path), list(disp.names), n=1, cutoff=0.5)
            raise ValueError(
                f"unknown dispersion entry {path!r}"
                + (f" (nearest: {near[0]!r})" if near else "")
                + f"; entries are {list(disp.names)} (a new entry must give its dist)"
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
    except UnicodeDecodeError as err:
        raise ValueError(f"dispersion file {path} {not_utf8(err)}") from err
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
        if isinstance(rho, bool) or not isinstance(rho, (int, float)):
            raise ValueError(
                f"dispersion file {path}: correlation {key!r} must be a number, got {rho!r}"
            )
        corr[tuple(pair)] = float(rho)
    entries = data.get("entries", {})
    if not isinstance(entries, dict):
        raise ValueError(f'dispersion file {path}: use [entries."PATH"] tables, got {entries!r}')
    return dict(entries), corr
