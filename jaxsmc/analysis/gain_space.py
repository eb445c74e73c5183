"""The gains of a controller as an unconstrained parameter vector θ: what ``jaxsmc.analysis.tune``
moves.

Every numeric field of the gains dataclass is tunable except the ``switching`` (not a gain), the
structure the gains class declares (``jaxsmc.pytree.structure_field``: an approximator's centres,
widths and input scales, an output limit; never tuned) and entries that are exactly 0 (no sign nor
magnitude to scale); ``frozen`` names more fields, or single entries (``"lam[2]"``).
``GainSpace.describe()`` names every held field with its reason. A gain without bounds is tuned as
g0·exp(θ): the log of its magnitude, its sign held — a positive gain stays positive, a negative
one (an LQR surface's entry) negative, and none crosses 0, where a surface or a gain changes its
nature; the step is relative, so one learning rate fits gains of any unit. One with
``bounds=(lo, hi)`` goes through a sigmoid, in log space when lo > 0, linearly otherwise (the way
to tune a 0 entry or let a gain change sign).
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import re

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmc.pytree import structure as pytree_structure

__all__ = ["GainSpace", "gain_space", "REASONS"]

_LOG, _LOGSIG, _SIG = 0, 1, 2
_ENTRY = re.compile(r"^(\w+)(?:\[(\d+)\])?$")


@dataclasses.dataclass(frozen=True)
class GainSpace:
    """The tunable entries of a gains dataclass as an unconstrained vector θ, relative to the
    gains it was built from (g0; θ = 0 is g0 exactly, with no rounding):

    - ``log`` (kind 0): g = g0·exp(θ) — the log of the magnitude, the sign held (a positive gain
      stays positive, a negative one negative: it never crosses 0);
    - ``log-sigmoid`` (kind 1, bounds lo > 0): log g = log g0 + (log hi − log lo)·(σ(θ+b) − σ(b)),
      b = logit of g0's place in [log lo, log hi] — inside (lo, hi);
    - ``sigmoid`` (kind 2, lo ≤ 0): g = g0 + (hi − lo)·(σ(θ+b) − σ(b)).

    ``fields``/``shapes``/``index``: the tunable fields and their tunable flat entries; per entry
    ``kind``, ``low``/``high`` (bounds) and ``offset`` (b); ``frozen``: every field (or entry) of
    the gains that is not tuned, each with its reason in ``reasons`` (``REASONS``). Static and
    hashable.
    """

    fields: tuple
    shapes: tuple
    index: tuple
    kind: tuple
    low: tuple
    high: tuple
    offset: tuple
    frozen: tuple = ()
    reasons: tuple = ()

    @property
    def size(self) -> int:
        return len(self.kind)

    def held(self) -> dict:
        """{reason: [labels]} of what is not tuned, in field order."""
        out: dict = {}
        for label, why in zip(self.frozen, self.reasons):
            out.setdefault(why, []).append(label)
        return out

    def describe(self) -> str:
        """One line: how many entries are tuned and every field held, with why."""
        tuned = _compact(self.names)
        text = f"{self.size} gain{'s' if self.size != 1 else ''} tuned ({', '.join(tuned)})"
        held = [f"{', '.join(_compact(labels))} ({REASONS[why]})" for why, labels in
                self.held().items()]  # fmt: skip
        return text + ("; held: " + "; ".join(held) if held else "")

    @property
    def names(self) -> tuple:
        out = []
        for f, shape, idx in zip(self.fields, self.shapes, self.index):
            out += [f if shape == () else f"{f}[{i}]" for i in idx]
        return tuple(out)

    def _span(self):
        kind = np.asarray(self.kind)
        lo, hi = np.asarray(self.low, np.float64), np.asarray(self.high, np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            logspan = np.log(np.where(hi > 0, hi, 1.0)) - np.log(np.where(lo > 0, lo, 1.0))
        return kind, np.where(kind == _LOGSIG, logspan, hi - lo)

    def _forward(self, theta, g0):
        kind, span = self._span()
        b = np.asarray(self.offset)
        s = jax.nn.sigmoid(theta + b.astype(theta.dtype)) - jax.nn.sigmoid(b.astype(theta.dtype))
        s = s * span.astype(theta.dtype)
        grow = jnp.exp(jnp.where(kind == _LOG, theta, s))
        return jnp.where(kind == _SIG, g0 + s, g0 * grow)

    def _entries(self, gains, dtype=None):
        vals = []
        for f, idx in zip(self.fields, self.index):
            flat = jnp.reshape(jnp.asarray(getattr(gains, f), dtype), (-1,))
            vals.append(flat[np.asarray(idx)])
        return jnp.concatenate(vals)

    def values(self, theta, base) -> np.ndarray:
        """The tuned entries' values (P,) at θ (host)."""
        theta = jnp.asarray(theta)
        return np.asarray(self._forward(theta, self._entries(base, theta.dtype)))

    def theta(self, gains, base) -> np.ndarray:
        """θ of ``gains`` relative to ``base`` (the inverse of the reparametrisation), float64."""
        g = np.asarray(self._entries(gains), np.float64)
        g0 = np.asarray(self._entries(base), np.float64)
        kind, span = self._span()
        b = np.asarray(self.offset, np.float64)
        u0 = 1.0 / (1.0 + np.exp(-b))
        with np.errstate(divide="ignore", invalid="ignore"):
            u = u0 + np.where(kind == _LOGSIG, np.log(g / g0), g - g0) / np.where(
                kind == _LOG, 1.0, span
            )
            return np.where(kind == _LOG, np.log(g / g0), np.log(u) - np.log1p(-u) - b)

    def gains(self, theta, base):
        """``base`` with its tunable entries set from θ (jittable; θ = 0 gives ``base``)."""
        theta = jnp.asarray(theta)
        vals = self._forward(theta, self._entries(base, theta.dtype))
        changes, at = {}, 0
        for f, shape, idx in zip(self.fields, self.shapes, self.index):
            flat = jnp.reshape(jnp.asarray(getattr(base, f)), (-1,))
            part = vals[at : at + len(idx)].astype(flat.dtype)
            at += len(idx)
            flat = part if len(idx) == flat.shape[0] else flat.at[np.asarray(idx)].set(part)
            changes[f] = jnp.reshape(flat, shape)
        return base.replace(**changes)

    def concrete(self, theta, base):
        """``base`` with the entries of θ, every field as concrete as in ``base`` (a Python float
        stays a float, an array an array of its dtype): what a gains file reads back, bit for
        bit."""
        new = self.gains(jnp.asarray(theta), base)
        out = {}
        for f in self.fields:
            old, v = getattr(base, f), np.asarray(getattr(new, f))
            out[f] = type(old)(v.item()) if isinstance(old, (int, float)) else jnp.asarray(v)
        return base.replace(**out)


#: Why a field (or entry) of the gains is not tuned (``GainSpace.reasons``).
REASONS = {
    "structure": "structure, declared by its gains class",
    "frozen": "frozen on request",
    "zero": "0: no sign nor magnitude to scale; --bound it to tune it linearly",
    "static": "static settings",
    "switching": "the law's switching, not a gain",
    "other": "not numeric",
}


def _compact(labels) -> list[str]:
    """``["c[0]", "c[1]", "c[2]", "k"]`` → ``["c[0..2]", "k"]`` (runs of one field's entries)."""
    out, run = [], []

    def close():
        if run:
            f, i0, i1 = run[0][0], run[0][1], run[-1][1]
            out.append(f"{f}[{i0}]" if i0 == i1 else f"{f}[{i0}..{i1}]")
            run.clear()

    for label in labels:
        m = _ENTRY.match(label)
        if m and m.group(2) is not None:
            f, i = m.group(1), int(m.group(2))
            if run and (run[0][0] != f or run[-1][1] != i - 1):
                close()
            run.append((f, i))
        else:
            close()
            out.append(label)
    close()
    return out


def _numeric_fields(gains) -> list[tuple[str, np.ndarray]]:
    return [(f, arr) for f, arr, why in _fields(gains) if why is None]


def _fields(gains) -> list[tuple[str, np.ndarray | None, str | None]]:
    """Every field of ``gains``: (name, float64 array or None, None when numeric, else the
    ``REASONS`` key of why it is no gain to tune)."""
    out = []
    for f in dataclasses.fields(gains):
        v = getattr(gains, f.name)
        if f.metadata.get("static", False):
            out.append((f.name, None, "static"))
            continue
        if dataclasses.is_dataclass(v) or v is None or isinstance(v, (str, bool)):
            out.append((f.name, None, "switching" if f.name == "switching" else "other"))
            continue
        arr = np.asarray(v)
        if arr.dtype.kind in "f" or (arr.dtype.kind in "iu" and arr.ndim == 0):
            out.append((f.name, np.asarray(v, dtype=np.float64), None))
        else:
            out.append((f.name, None, "other"))
    return out


def _no_numeric_gains(gains) -> str:
    """Why ``gains`` has nothing to tune, and what can be done: the gains of a cascade live in
    nested gains objects, which the tuner does not reach."""
    cls = type(gains).__name__
    nested = [
        (f.name, getattr(gains, f.name))
        for f in dataclasses.fields(gains)
        if dataclasses.is_dataclass(getattr(gains, f.name)) and f.name != "switching"
    ]
    if not nested:
        return f"{cls} has no numeric gains to tune"
    parts = [
        f"{name} ({type(g).__name__}: {', '.join(n for n, _ in _numeric_fields(g)) or 'none'})"
        for name, g in nested
    ]
    name, g = next(((n, g) for n, g in nested if _numeric_fields(g)), nested[0])
    example = f"gains.{name}.{_numeric_fields(g)[0][0]}" if _numeric_fields(g) else f"gains.{name}"
    return (
        f"{cls} has no numeric gains of its own: they are nested in {'; '.join(parts)}, and the "
        "tuner tunes only a gains object's own numeric fields; set nested gains by hand "
        f"(--set {example}=V) and compare them with jaxsmc montecarlo"
    )


def gain_space(gains, frozen=(), bounds=None) -> GainSpace:
    """The ``GainSpace`` of ``gains``: every numeric field but the structure its class declares
    (``jaxsmc.pytree.structure_field``: an approximator's rules, an output limit; never tuned),
    those named in ``frozen`` (a field or one entry, ``"lam[2]"``) and entries that are exactly 0
    without bounds (no sign nor magnitude to scale). An entry of either sign is tuned as
    g0·exp(θ), its sign held; ``bounds`` ({name: (lo, hi)}, a field or an entry) keep it inside
    by a sigmoid. Refuses unknown names, bounds that do not hold the current value strictly
    inside, bounds on a frozen or structure gain, and a space with nothing left to tune."""
    every = _fields(gains)
    fields = [(f, arr) for f, arr, why in every if why is None]
    table = dict(fields)
    if not fields:
        raise ValueError(_no_numeric_gains(gains))
    cls = type(gains).__name__
    structure = set(pytree_structure(gains))

    def parse(name, what):
        m = _ENTRY.match(str(name))
        if not m or m.group(1) not in table:
            near = difflib.get_close_matches(str(name).split("[")[0], list(table), n=1)
            raise ValueError(
                f"{what}: {cls} has no gain {name!r}"
                + (f"; did you mean {near[0]!r}?" if near else "")
                + f" (gains: {', '.join(table)})"
            )
        f, i = m.group(1), m.group(2)
        size = table[f].size
        if i is not None and (table[f].ndim == 0 or int(i) >= size):
            raise ValueError(f"{what}: {cls}.{f} has {size} entr{'y' if size == 1 else 'ies'}")
        return f, (None if i is None else int(i))

    if isinstance(frozen, str):
        frozen = (frozen,)
    held: dict[tuple, str] = {}  # (field, entry) -> REASONS key
    for f in structure & set(table):
        held.update({(f, j): "structure" for j in range(table[f].size)})
    for name in frozen or ():
        f, i = parse(name, "frozen")
        for j in range(table[f].size) if i is None else (i,):
            held.setdefault((f, j), "frozen")
    for name in bounds or {}:
        f, i = parse(name, "bounds")
        if f in structure:
            raise ValueError(
                f"bounds given for {name}, which {cls} declares structure (structure_field): "
                "never tuned"
            )
    bounded = {(f, j) for f, i in (parse(n, "bounds") for n in bounds or {})
               for j in (range(table[f].size) if i is None else (i,))}  # fmt: skip
    for f, arr in fields:
        for j, g in enumerate(arr.reshape(-1)):
            if g == 0 and (f, j) not in bounded:
                held.setdefault((f, j), "zero")  # g0·exp(θ) cannot leave 0
        integer = np.asarray(getattr(gains, f)).dtype.kind in "iu"
        if integer and (f, 0) not in held:
            raise ValueError(
                f"{cls}.{f} is an integer ({arr.item():g}): a gradient cannot move it; give it as "
                f"a float ({arr.item():g}.0) to tune it, or freeze it"
            )
    bnd: dict[tuple, tuple] = {}
    for name, pair in (bounds or {}).items():
        f, i = parse(name, "bounds")
        try:
            lo, hi = (float(x) for x in pair)
        except (TypeError, ValueError):
            raise ValueError(f"bounds[{name!r}] must be a pair (low, high), got {pair!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise ValueError(f"bounds[{name!r}] must be finite with low < high, got {pair!r}")
        for j in range(table[f].size) if i is None else (i,):
            bnd[(f, j)] = (lo, hi)
    names, shapes, index, kind, low, high, offset = [], [], [], [], [], [], []
    frozen_out, reasons = [], []
    for f, arr, why in every:
        if why is not None:  # not a numeric field
            frozen_out.append(f)
            reasons.append(why)
            continue
        flat = arr.reshape(-1)
        idx = [j for j in range(flat.size) if (f, j) not in held]
        whole = {held.get((f, j)) for j in range(flat.size)}
        if not idx and len(whole) == 1:  # the whole field, for one reason: named once
            frozen_out.append(f)
            reasons.append(whole.pop())
        for j in range(flat.size):
            label = f if arr.ndim == 0 else f"{f}[{j}]"
            if j not in idx:
                if (f, j) in bnd:
                    raise ValueError(f"bounds given for {label}, which is frozen")
                if frozen_out[-1:] != [f]:
                    frozen_out.append(label)
                    reasons.append(held[(f, j)])
                continue
            g = flat[j]
            if (f, j) in bnd:
                lo, hi = bnd[(f, j)]
                if not lo < g < hi:
                    raise ValueError(
                        f"bounds[{label!r}] = ({lo:g}, {hi:g}) must hold its current value "
                        f"{g:g} strictly inside"
                    )
                kind.append(_LOGSIG if lo > 0 else _SIG)
                low.append(lo)
                high.append(hi)
                u0 = (
                    (math.log(g) - math.log(lo)) / (math.log(hi) - math.log(lo))
                    if lo > 0
                    else (g - lo) / (hi - lo)
                )
                offset.append(math.log(u0) - math.log1p(-u0))
            else:  # g0·exp(θ): the sign held, the magnitude in log
                kind.append(_LOG)
                low.append(0.0)
                high.append(0.0)
                offset.append(0.0)
        if idx:
            names.append(f)
            shapes.append(tuple(arr.shape))
            index.append(tuple(idx))
    if not kind:
        raise ValueError(f"every gain of {cls} is frozen: nothing to tune")
    return GainSpace(
        tuple(names),
        tuple(shapes),
        tuple(index),
        tuple(kind),
        tuple(low),
        tuple(high),
        tuple(offset),
        tuple(frozen_out),
        tuple(reasons),
    )
