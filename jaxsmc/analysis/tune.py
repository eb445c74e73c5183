"""Differentiable gain tuning over the uncertainty batch, judged on samples the tuner never saw.

``tune(scenario, n_train, n_val, steps, seed, objective=, optimizer=, frozen=, bounds=)``
optimises a controller's gains with optax on a robust objective over a batch of samples of the
scenario's dispersion, then judges the result on other samples of the same dispersion.

Samples. Every sample is a Monte-Carlo sample of ``seed``, drawn through the one per-sample path
(``jaxsmc.sim.batch.sample``): validation = samples ``[0, n_val)`` (exactly what
``jaxsmc montecarlo NAME --gains FILE --samples n_val --seed seed`` runs), training =
``[n_val, n_val + n_train)``. With ``fresh=True`` step k trains on
``[n_val + k·n_train, n_val + (k+1)·n_train)`` instead, never on a validation sample either.
The default is a **fixed** training batch (sample-average approximation): the objective is then
one deterministic function, so Adam's steps, the training curve and the selection of the best
iterate are not dominated by which few samples happen to fall in a fresh batch's tail — a CVaR95
over 64 samples is the mean of its worst 4 — and the gradient-free baseline is scored on the same
samples. Overfitting to those samples is exactly what the held-out validation measures.

Objective (``TuneObjective``, spec ``"cvar95:iae+0.1*tv_rate"`` or ``"mean:iae"``): per sample a
weighted sum of metrics (each summed over its components, ``peak[0]`` for one), each term divided
by its mean over the training batch under the paper's gains (so weights are dimensionless and the
paper's gains score ~1 on a mean objective); a diverged sample counts as one fixed penalty
(failures never pay): 10 × the worst healthy value of the starting gains' training batch, fixed
once for every candidate of the tuning (``TuneObjective.fixed``), or a stated constant
(``failure=``); then the mean or CVaR_α (mean of the worst ⌈(1−α)n⌉ samples, as
``reporting.stats.cvar``).

Gains. Every numeric field of the gains dataclass is tunable except the ``switching`` (not a
gain), the structure the gains class declares (``jaxsmc.pytree.structure_field``: an
approximator's centres, widths and input scales, an output limit; never tuned) and entries that
are exactly 0 (no sign nor magnitude to scale); ``frozen`` names more fields, or single entries
(``"lam[2]"``). ``GainSpace.describe()`` names every held field with its reason (the progress
line, results.json's ``held``). A gain without bounds is tuned as g0·exp(θ): the log of its
magnitude, its sign held — a positive gain stays positive, a negative one (an LQR surface's
entry) negative, and none crosses 0, where a surface or a gain changes its nature; the step is
relative, so one learning rate fits gains of any unit. One with ``bounds=(lo, hi)`` goes through
a sigmoid, in log space when lo > 0 (``g = exp(log lo + (log hi − log lo) σ(θ))``), linearly
otherwise (the way to tune a 0 entry or let a gain change sign). The optimiser acts on
θ; ``optimizer`` is any optax ``GradientTransformation``, default
``chain(clip_by_global_norm(max_grad_norm), adam(learning_rate))`` with the learning rate a traced
leaf (``inject_hyperparams``): one compiled update serves every rate.

Smooth surrogate. During training every sign(s) of a sign law is ``tanh(s/ε)`` (``surrogate``),
with ε annealed geometrically over the steps from ``eps[0]`` to ``eps[1]`` (default: the
controller's own boundary-layer width down to 1/100 of it, where the sampled tanh law already
behaves like the sign law on both plants: see docs/tuning.md). ε is a traced leaf, so annealing
never recompiles. A law whose switching is already continuous (sat or tanh: the design, not a
stand-in for sign) trains as deployed — its own switching at its own width — unless ``eps`` asks
for a surrogate. Every reported number — selection, validation, baseline — uses the **true**
controller: the scenario's own switching (sign for the papers' laws);
``TuneResult.training_law()`` says what was trained and whether it is the deployed law.

Gradients. One reverse pass per sample (vmapped, through the rollout's checkpointed scan: reverse
memory O(√steps) per sample); the objective's gradient is assembled from the per-sample ones with
the risk measure's weights (∂J/∂v_i; 0 for a failed sample, whose penalty does not depend on its own
rollout). A step whose gradient is non-finite on any sample that carries weight, or whose
objective is non-finite, is skipped — never applied — and reported (``TuneResult.skipped``).

Selection. Every ``eval_every`` steps (and after the last) the current gains are scored with the
true controller on the training batch; the result is the best of these iterates, the paper's
gains included (training data only: the validation samples never choose anything): the fewest
diverged training samples first, then the lowest objective (``selection="objective"``: the
objective alone). A start on which every training sample diverges is refused; a step after which
every one diverges is halved until one holds (``TuneResult.backtracked``).

Rollout budget: ``n_train`` per gradient step (a reverse pass counts as one rollout, though it
costs ~4-6 forward ones: ``TuneResult.timings`` says how long each took), plus ``n_train`` per
selection score, the paper's included. The gradient-free baseline (``baseline="cma"``: CMA-ES from
the paper's gains in θ, σ0 = ``baseline_sigma``, each candidate scored with the true controller on
the same training batch) gets exactly that many rollouts.

Held-out result (``TuneResult.validation``): the objective of the paper's, the tuned (and the
final iterate's, and the baseline's) gains on the validation samples, each with a bootstrap
interval and its divergence (and success) rate with a Wilson interval, and the paired difference
tuned − paper on common random numbers (the same samples: bootstrap of the difference and the
per-sample paired mean). Tuned gains that diverge on more validation samples than the paper's are
a ``regression`` whatever the objective says (``improvement_pct`` NaN).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import re
import shlex
import sys
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxsmc.analysis.montecarlo import check_run_size, prepare
from jaxsmc.analysis.objectives import Objective, objective
from jaxsmc.pytree import structure as pytree_structure
from jaxsmc.reporting.stats import wilson_interval
from jaxsmc.sim.batch import run_batch, sample
from jaxsmc.sim.keys import check_seed, seed_key
from jaxsmc.sim.rollout import rollout, state_dtype
from jaxsmc.sim.scenario import Scenario
from jaxsmc.version import versions

__all__ = [
    "tune",
    "TuneResult",
    "TuneInterrupted",
    "TuneObjective",
    "tune_objective",
    "GainSpace",
    "gain_space",
    "tuning_loss",
    "cma_es",
    "FORMAT",
]

FORMAT = "jaxsmc-tune/1"
#: An interrupted tuning's finished steps, in its --out folder until the tuning finishes.
STATE = "tune_state.json"
STATE_FORMAT = "jaxsmc-tune-state/1"
#: Halvings a step gets when every training sample diverges after it (1/64 of it at the last).
MAX_HALVINGS = 6


# -- the objective ------------------------------------------------------------------------------
_TERM = re.compile(r"^\s*(?:([0-9.eE+-]+)\s*\*\s*)?([A-Za-z_]\w*(?:\[\d+\])?)\s*$")
_RISK = re.compile(r"^(mean|cvar(\d{1,2}(?:\.\d+)?)?)$")


@dataclasses.dataclass(frozen=True)
class TuneObjective:
    """risk over samples of Σ_j weight_j · term_j(metrics) / scale_j, failures penalised.

    ``terms``: ((Objective, weight), ...) — each Objective a metric spec (``"iae"``,
    ``"peak[0]"``) or a function of the metrics; ``risk``: ``"mean"`` or ``"cvar"`` at ``level``;
    ``failure``/``factor``/``floor``: the failure penalty (``Objective.penalised``). Frozen and
    hashable by value: a static argument of the compiled step.
    """

    terms: tuple
    risk: str = "cvar"
    level: float = 0.95
    failure: str | float = "worst"
    factor: float = 10.0
    floor: float = 1e6
    #: what a numeric ``failure`` was fixed from (``fixed``), for the description
    reference: str = ""

    def __post_init__(self):
        if not self.terms:
            raise ValueError("an objective needs at least one term")
        for term, w in self.terms:
            if not isinstance(term, Objective):
                raise ValueError(f"objective terms must be Objectives, got {term!r}")
            if not (isinstance(w, (int, float)) and math.isfinite(w) and w > 0):
                raise ValueError(f"objective weight of {term.name} must be > 0, got {w!r}")
        if self.risk not in ("mean", "cvar"):
            raise ValueError(f"risk must be 'mean' or 'cvar', got {self.risk!r}")
        if not 0.0 < self.level < 1.0:
            raise ValueError(f"CVaR level must be in (0, 1), got {self.level!r}")
        self.penalty  # noqa: B018 - checks failure/factor

    def check_weights(self, dtype) -> None:
        """Refuse a weight the run's arithmetic cannot carry: 0, subnormal or infinite in ``dtype``
        (its square too: the optimiser squares gradients ~ the weight), or, beside a larger
        weight, below ``dtype``'s resolution (the sum cannot see its term)."""
        fi = np.finfo(dtype)
        lo, hi = math.sqrt(fi.tiny), math.sqrt(fi.max)
        top = max(w for _, w in self.terms)
        for term, w in self.terms:
            if not lo <= w <= hi:
                raise ValueError(
                    f"objective weight {w:g} of {term.name} is outside what a {fi.dtype} run "
                    f"carries ({lo:.2g} … {hi:.2g}: the weighted term and its squared gradient "
                    f"must be normal {fi.dtype} numbers); each term is already over its starting "
                    "mean, so a weight is its share: give one near 1"
                )
            if w / top < fi.eps:
                raise ValueError(
                    f"objective weight {w:g} of {term.name} is below {fi.dtype}'s resolution "
                    f"next to weight {top:g} (ratio {w / top:.2g} < {fi.eps:.2g}): the term "
                    "cannot change the objective; raise it or leave the term out"
                )

    def fixed(self, values, failed) -> TuneObjective:
        """This objective with ``failure="worst"`` fixed on a reference batch (per-sample
        ``values``, ``failed``: the starting gains' training batch): ``factor`` × its worst
        healthy value, then a stated constant for every candidate scored with it. A numeric
        ``failure`` is kept. ValueError when the batch has no healthy finite value."""
        if self.failure != "worst":
            return self
        v = np.asarray(values, np.float64)
        ok = ~np.asarray(failed, bool) & np.isfinite(v)
        if not ok.any():
            raise ValueError("no healthy sample to fix the failure penalty on")
        worst = float(np.abs(v[ok]).max())
        return dataclasses.replace(
            self,
            failure=self.factor * worst,
            reference=f"{self.factor:g} × {worst:.4g}, the worst healthy value of the starting "
            "gains' training batch, fixed for the whole tuning",
        )

    @property
    def penalty(self) -> Objective:
        return Objective(
            key="objective", failure=self.failure, factor=self.factor, floor=self.floor
        )

    @property
    def names(self) -> tuple:
        return tuple(t.name for t, _ in self.terms)

    def term_values(self, metrics):
        """The unweighted, unscaled terms of one sample's metrics, shape (n_terms,)."""
        return jnp.stack([jnp.asarray(t(metrics), jnp.result_type(float)) for t, _ in self.terms])

    def per_sample(self, metrics, scales):
        """Σ_j weight_j term_j / scale_j of one sample."""
        w = jnp.asarray([w for _, w in self.terms])
        terms = self.term_values(metrics)
        return jnp.sum(w.astype(terms.dtype) * terms / jnp.asarray(scales, terms.dtype))

    def k(self, n: int) -> int:
        """Samples averaged by the CVaR of n samples (as ``reporting.stats.cvar``)."""
        return max(1, int(math.ceil(round((1.0 - self.level) * n, 9))))

    def reduce(self, values, failed):
        """The objective of a batch of per-sample values (jittable, differentiable)."""
        v = self.penalty.penalised(values, failed)
        if self.risk == "mean":
            return jnp.mean(v)
        return jnp.mean(jax.lax.top_k(v, self.k(v.shape[0]))[0])

    def risk_of(self, penalised) -> float:
        """The risk measure of already-penalised values, on the host (float64)."""
        v = np.asarray(penalised, dtype=np.float64)
        if self.risk == "mean":
            return float(v.mean())
        return float(np.sort(v)[-self.k(v.size) :].mean())

    @property
    def spec(self) -> str:
        risk = "mean" if self.risk == "mean" else f"cvar{100 * self.level:g}"
        return f"{risk}:" + "+".join(
            (t.name if w == 1 else f"{w:g}*{t.name}") for t, w in self.terms
        )

    def describe(self, scales=None) -> str:
        risk = "mean" if self.risk == "mean" else f"CVaR{100 * self.level:g} (mean of the worst "
        risk += "" if self.risk == "mean" else f"{100 * (1 - self.level):.3g} %)"
        parts = []
        for j, (t, w) in enumerate(self.terms):
            scale = "" if scales is None else f" / {float(np.asarray(scales)[j]):.4g}"
            parts.append(f"{w:g} × {t.describe()}{scale}")
        return (
            f"{risk} over samples of [{' + '.join(parts)}]"
            + (" (each term over the paper's training mean)" if scales is not None else "")
            + f"; {self.penalty.penalty_text()}"
            + (f" ({self.reference})" if self.reference else "")
        )


def tune_objective(spec="cvar95:iae", **penalty) -> TuneObjective:
    """A ``TuneObjective`` from a spec: ``"RISK:TERM[+W*TERM...]"``, RISK = ``mean`` or
    ``cvarNN`` (NN % level; ``cvar`` = 95), e.g. ``"cvar95:iae+0.1*tv_rate"``; or a
    ``TuneObjective`` (returned as is), or a metric spec / Objective (CVaR95 of it)."""
    if isinstance(spec, TuneObjective):
        return spec
    if isinstance(spec, Objective) or callable(spec):
        return TuneObjective(terms=((objective(spec), 1.0),), **penalty)
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"objective must be a spec like 'cvar95:iae', got {spec!r}")
    risk_text, sep, body = spec.strip().partition(":")
    if not sep:
        risk_text, body = "cvar95", risk_text
    m = _RISK.match(risk_text.strip().lower())
    if not m:
        raise ValueError(f"objective {spec!r}: risk must be 'mean' or 'cvarNN' (e.g. cvar95)")
    risk = "mean" if m.group(1) == "mean" else "cvar"
    level = float(m.group(2)) / 100 if m.group(2) else 0.95
    terms = []
    for part in re.split(r"(?<![0-9.][eE])\+", body):  # the terms; 1e+3's + is a number's
        t = _TERM.match(part)
        if not t:
            raise ValueError(
                f"objective {spec!r}: cannot read term {part.strip()!r} (write W*METRIC, e.g. "
                "0.1*tv_rate)"
            )
        try:
            w = 1.0 if t.group(1) is None else float(t.group(1))
        except ValueError:
            raise ValueError(f"objective {spec!r}: weight {t.group(1)!r} is not a number") from None
        terms.append((objective(t.group(2)), w))
    return TuneObjective(terms=tuple(terms), risk=risk, level=level, **penalty)


# -- the gains as a parameter vector ------------------------------------------------------------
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
            import difflib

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


# -- per-sample values and gradients ------------------------------------------------------------
def _has_switching(gains) -> bool:
    return dataclasses.is_dataclass(gains) and any(
        f.name == "switching" for f in dataclasses.fields(gains)
    )


def _gains_at(space, surrogate, theta, base, eps):
    g = space.gains(theta, base)
    if surrogate is not None and _has_switching(g):
        sw = g.switching
        width = jnp.broadcast_to(jnp.asarray(eps, theta.dtype), np.shape(sw.eps))
        g = g.replace(switching=sw.replace(kind=surrogate, eps=width))
    return g


def _sample_value(sc, sampler, key, obj, space, metrics, surrogate, theta, base, eps, scales, i):
    s = sc.replace(gains=_gains_at(space, surrogate, theta, base, eps))
    s, _ = sample(s, sampler, key, i)
    res = rollout(s, metrics=metrics)
    return obj.per_sample(res.metrics, scales), (res.fail_step, obj.term_values(res.metrics))


_STATIC = ("sampler", "obj", "space", "metrics", "surrogate")


@partial(jax.jit, static_argnames=_STATIC)
def _value_and_grads(
    sc, sampler, key, obj, space, metrics, surrogate, theta, base, eps, scales, idx
):
    f = partial(_sample_value, sc, sampler, key, obj, space, metrics, surrogate)
    vg = jax.value_and_grad(f, argnums=0, has_aux=True)
    (v, (fail, terms)), g = jax.vmap(lambda i: vg(theta, base, eps, scales, i))(idx)
    return v, fail, terms, g


@partial(jax.jit, static_argnames=_STATIC)
def _values(sc, sampler, key, obj, space, metrics, surrogate, theta, base, eps, scales, idx):
    """Values (B,), failure steps and terms of the gains at θ on samples ``idx`` (B,). One
    candidate per call: every score (selection, baseline) runs this one compiled program."""
    f = partial(_sample_value, sc, sampler, key, obj, space, metrics, surrogate)
    v, (fail, terms) = jax.vmap(lambda i: f(theta, base, eps, scales, i))(idx)
    return v, fail, terms


@partial(jax.jit, static_argnames=("obj",))
def _combine(obj, values, fail, grads):
    """J, dJ/dθ assembled from per-sample gradients, and whether every used one is finite."""
    failed = fail >= 0
    J, w = jax.value_and_grad(obj.reduce)(values, failed)
    used = w != 0
    finite = jnp.all(jnp.isfinite(grads), axis=1)
    g = jnp.sum(jnp.where(used[:, None], w[:, None] * jnp.where(finite[:, None], grads, 0), 0), 0)
    bad = jnp.sum(used & ~finite)
    ok = jnp.isfinite(J) & (bad == 0) & jnp.all(jnp.isfinite(g))
    return J, g, ok, bad


def tuning_loss(sc, sampler, seed, indices, obj, space, surrogate="tanh", eps=None, scales=None,
                metrics=None):  # fmt: skip
    """The tuning objective as a function of θ, ``loss(theta) -> J`` (jittable, differentiable),
    and θ = 0 (``sc``'s gains): what ``tune`` minimises, on samples ``indices`` of ``seed``
    (for gradient checks and plots; ``scales`` None: 1 for every term)."""
    obj = tune_objective(obj)
    metrics = _needed_metrics(sc, obj) if metrics is None else metrics
    key = seed_key(seed)
    core = sc.core()
    dtype = state_dtype(sc.x0)
    idx = jnp.asarray(np.asarray(indices), jnp.int32)
    scales = jnp.ones(len(obj.terms), dtype) if scales is None else jnp.asarray(scales, dtype)
    eps = _eps_default(sc.gains) if eps is None else eps

    def loss(theta):
        f = partial(_sample_value, core, sampler, key, obj, space, metrics, surrogate)
        v, (fail, _) = jax.vmap(lambda i: f(theta, core.gains, jnp.asarray(eps, dtype), scales, i))(
            idx
        )
        return obj.reduce(v, fail >= 0)

    return loss, jnp.zeros(space.size, dtype)


def _law_text(sw, eps=None) -> str:
    """The switching ``sw`` in words (``eps``: a width schedule (start, end) in its place)."""
    if sw is None:
        return "no switching terms"
    if eps is not None:
        a, b = (float(x) for x in eps)
        width = f"ε = {a:.3g}" if a == b else f"ε {a:.3g} → {b:.3g} (annealed)"
    elif sw.kind != "sign":
        e = np.asarray(sw.eps, np.float64)
        width = f"ε = {e.item():.3g}" if e.ndim == 0 else f"ε = {np.array2string(e, precision=3)}"
    text = "sign(s)" if eps is None and sw.kind == "sign" else f"{sw.kind}(s/ε), {width}"
    return text + (", implicit" if sw.discretization == "implicit" else "")


def _training_law(gains, surrogate, schedule) -> dict:
    """What the gradient steps trained and what every reported number deploys, and whether they
    are the same law (``as_deployed``)."""
    sw = gains.switching if _has_switching(gains) else None
    deployed = _law_text(sw)
    trained = deployed
    if surrogate is not None and sw is not None:
        trained = _law_text(sw.replace(kind=surrogate), (schedule[0], schedule[-1]))
    same = trained == deployed
    text = (
        f"trained as deployed: {deployed}"
        if same
        else f"trained on {trained}; deployed (every reported number): {deployed}"
    )
    return {"trained": trained, "deployed": deployed, "as_deployed": same, "text": text}


def _eps_default(gains) -> float:
    if not _has_switching(gains) or gains.switching.eps is None:
        return 1.0
    return float(np.max(np.asarray(gains.switching.eps)))


def _schedule(eps, steps):
    """ε_k, k = 0 … steps−1, geometric from eps[0] to eps[1] (a number: constant)."""
    if callable(eps):
        return np.asarray([float(eps(k)) for k in range(steps)])
    if np.ndim(eps) == 0:
        return np.full(steps, float(eps))
    a, b = (float(x) for x in eps)
    if steps == 1:
        return np.asarray([b])
    return a * (b / a) ** (np.arange(steps) / (steps - 1))


# -- CMA-ES (the gradient-free baseline) --------------------------------------------------------
def cma_es(f, x0, sigma0: float, evaluations: int, popsize: int | None = None, seed: int = 0):
    """Minimise ``f(X (λ, P)) -> (λ,)`` by CMA-ES (Hansen's (μ/μ_w, λ) with rank-one and rank-μ
    updates and cumulative step-size adaptation) within ``evaluations`` candidate evaluations;
    a last partial generation is scored but not used to adapt. Returns (best x, best f,
    history of the best f after each generation, generations)."""
    x0 = np.asarray(x0, dtype=np.float64)
    n = x0.size
    lam = popsize or 4 + int(3 * math.log(n))
    mu = lam // 2
    w = math.log(mu + 0.5) - np.log(np.arange(1, mu + 1))
    w /= w.sum()
    mueff = 1.0 / np.sum(w**2)
    cc = (4 + mueff / n) / (n + 4 + 2 * mueff / n)
    cs = (mueff + 2) / (n + mueff + 5)
    c1 = 2 / ((n + 1.3) ** 2 + mueff)
    cmu = min(1 - c1, 2 * (mueff - 2 + 1 / mueff) / ((n + 2) ** 2 + mueff))
    damps = 1 + 2 * max(0.0, math.sqrt((mueff - 1) / (n + 1)) - 1) + cs
    chi = math.sqrt(n) * (1 - 1 / (4 * n) + 1 / (21 * n * n))
    rng = np.random.default_rng(seed)
    mean, sigma = x0.copy(), float(sigma0)
    C, pc, ps = np.eye(n), np.zeros(n), np.zeros(n)
    best_x, best_f, history, used, gen = x0.copy(), np.inf, [], 0, 0
    while used < evaluations:
        m = min(lam, evaluations - used)
        vals, vecs = np.linalg.eigh(C)
        d = np.sqrt(np.maximum(vals, 1e-20))
        z = rng.standard_normal((lam, n))
        y = (z * d) @ vecs.T
        X = mean + sigma * y
        fx = np.asarray(f(X[:m]), dtype=np.float64)
        used += m
        fx = np.where(np.isfinite(fx), fx, np.inf)
        j = int(np.argmin(fx))
        if fx[j] < best_f:
            best_f, best_x = float(fx[j]), X[j].copy()
        history.append(best_f)
        if m < lam:
            break
        gen += 1
        order = np.argsort(fx)[:mu]
        y_w = w @ y[order]
        mean = mean + sigma * y_w
        c_inv_sqrt = vecs @ np.diag(1 / d) @ vecs.T
        ps = (1 - cs) * ps + math.sqrt(cs * (2 - cs) * mueff) * (c_inv_sqrt @ y_w)
        hsig = np.linalg.norm(ps) / math.sqrt(1 - (1 - cs) ** (2 * gen)) / chi < 1.4 + 2 / (n + 1)
        pc = (1 - cc) * pc + hsig * math.sqrt(cc * (2 - cc) * mueff) * y_w
        rank_mu = (y[order].T * w) @ y[order]
        C = (
            (1 - c1 - cmu) * C
            + c1 * (np.outer(pc, pc) + (1 - hsig) * cc * (2 - cc) * C)
            + cmu * rank_mu
        )
        sigma *= math.exp((cs / damps) * (np.linalg.norm(ps) / chi - 1))
    return best_x, best_f, np.asarray(history), gen


# -- the result ---------------------------------------------------------------------------------
def _bootstrap(obj, a, b=None, n_boot=2000, seed=0, level=0.95):
    """Percentile bootstrap of risk(a) (or of risk(b) − risk(a), paired: same resamples)."""
    a = np.asarray(a, dtype=np.float64)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, a.size, (n_boot, a.size))
    if obj.risk == "mean":
        ra = a[idx].mean(axis=1)
    else:
        k = obj.k(a.size)
        ra = np.sort(a[idx], axis=1)[:, -k:].mean(axis=1)
    if b is None:
        boots = ra
    else:
        b = np.asarray(b, dtype=np.float64)
        rb = b[idx].mean(axis=1) if obj.risk == "mean" else np.sort(b[idx], axis=1)[:, -k:].mean(1)
        boots = rb - ra
    q = 100 * (1 - level) / 2
    return [float(np.percentile(boots, q)), float(np.percentile(boots, 100 - q))]


@dataclasses.dataclass
class TuneResult:
    """What ``tune`` found and how it was judged (``summary()`` is the JSON of results.json).

    ``gains_paper``/``gains_tuned``/``gains_final``/``gains_baseline``: gains objects of the
    controller (the scenario's own switching); ``validation[name]``: objective, bootstrap interval,
    per-sample penalised values, failures and the mean of each term on the validation samples;
    ``paired``: tuned − paper on common random numbers; ``history``: per step and per selection
    score; ``skipped``: (step, reason) of every step not applied.
    """

    scenario: Scenario
    objective: TuneObjective
    scales: np.ndarray
    space: GainSpace
    seed: int
    n_train: int
    n_val: int
    steps: int
    fresh: bool
    gains_paper: object
    gains_tuned: object
    gains_final: object
    selected_step: int
    history: dict
    evals: dict
    skipped: list
    rollouts_used: int
    validation: dict
    paired: dict
    baseline: dict | None
    timings: dict
    optimizer: str
    surrogate: str | None
    gains_baseline: object = None
    backtracked: list = dataclasses.field(default_factory=list)
    stopped: dict | None = None
    selection: str = "fewest-failures"

    @property
    def regression(self) -> str | None:
        """Why the tuning is a regression whatever its objective says: the tuned gains diverge on
        more validation samples than the paper's (None when they do not)."""
        p, t = (self.validation[k]["failed"] for k in ("paper", "tuned"))
        if t > p:
            return (
                f"the tuned gains diverge on {t} of {self.n_val} validation samples, the "
                f"starting gains on {p}"
            )
        return None

    def training_law(self) -> dict:
        """The switching the gradient steps trained, the one deployed, whether they are one."""
        return _training_law(self.gains_paper, self.surrogate, self.history["eps"] or [1.0])

    @property
    def improvement_pct(self) -> float:
        """100 (paper − tuned) / paper on the validation objective; NaN for a ``regression`` (a
        tuning that made failures more frequent is no improvement) or a paper's objective of 0."""
        p, t = self.validation["paper"]["objective"], self.validation["tuned"]["objective"]
        if self.regression or not p:
            return float("nan")
        return 100.0 * (p - t) / p

    def headline(self) -> str:
        """The result in a few lines: the objective, what was tuned and what held (with why),
        the law trained and the one deployed, and the divergence (and success) rate with
        their 95 % intervals for the paper's, the tuned and the baseline gains, side by side, on
        the validation samples; the verdict; every rejected or skipped step."""
        sc, v = self.scenario, self.validation
        rule = (
            "the lowest objective"
            if self.selection == "objective"
            else "fewest diverged training samples first, then the lowest objective"
        )
        lines = [
            f"{sc.name} / {sc.controller.name}: {self.objective.describe(self.scales)}",
            f"  {self.space.describe()}",
            f"  {self.training_law()['text']}",
            f"  validation samples [0, {self.n_val}) of seed {self.seed}, training "
            f"[{self.n_val}, {self.n_val + self.n_train}); {self.rollouts_used} rollouts; "
            f"selected: step {self.selected_step} ({rule})",
        ]
        for name in ("paper", "tuned", "baseline"):
            if name not in v:
                continue
            r = v[name]
            lo, hi = r["ci95"]
            flo, fhi = r["failed_ci95"]
            line = (
                f"  {name:8s} {r['objective']:.4g} (bootstrap 95 % [{lo:.4g}, {hi:.4g}]); "
                f"diverged {r['failed']}/{self.n_val} = {100 * r['failed'] / self.n_val:.1f} % "
                f"(Wilson 95 % [{100 * flo:.1f}, {100 * fhi:.1f}] %)"
            )
            if "success_rate" in r:
                slo, shi = r["success_ci95"]
                line += (
                    f"; success {100 * r['success_rate']:.1f} % "
                    f"[{100 * slo:.1f}, {100 * shi:.1f}] %"
                )
            lines.append(line)
        d = self.paired
        lo, hi = d["objective_difference_ci95"]
        change = f"  tuned − paper {d['objective_difference']:+.4g} [{lo:+.4g}, {hi:+.4g}]: "
        pct = self.improvement_pct
        if self.regression:
            change += f"REGRESSION, not an improvement: {self.regression}"
        elif not math.isfinite(pct):
            change += "no relative change (the paper's objective is 0)"
        else:
            change += f"{abs(pct):.1f} % {'lower' if pct >= 0 else 'higher'}"
        lines.append(change)
        for b in self.backtracked:
            lines.append(
                f"  step {b['step']}: every training sample diverged after it; "
                + (f"retried at 1/{2 ** b['halvings']} of it" if b["scale"] else "rejected")
            )
        if self.stopped:
            lines.append(f"  stopped: {self.stopped['reason']}")
        if self.skipped:
            lines.append(
                f"  {len(self.skipped)} step(s) skipped (non-finite gradient): "
                + ", ".join(str(s["step"]) for s in self.skipped)
            )
        return "\n".join(lines)

    def scenario_with(self, which: str = "tuned") -> Scenario:
        """The scenario with the ``which`` gains (paper, tuned, final, baseline)."""
        return self.scenario.replace(gains=getattr(self, f"gains_{which}"))

    def summary(self) -> dict:
        from jaxsmc.analysis.gains_io import gains_to_json

        sc = self.scenario
        val = {
            k: {kk: vv for kk, vv in v.items() if kk != "values" and not kk.endswith("_per_sample")}
            for k, v in self.validation.items()
        }
        return {
            "format": FORMAT,
            "versions": versions(),  # what the numbers were computed with, as a study's manifest
            "scenario": sc.name,
            "controller": sc.controller.name,
            "plant": sc.plant.name,
            "t_final": sc.t_final,
            "seed": self.seed,
            "samples": {
                "validation": [0, self.n_val],
                "training": [self.n_val, self.n_val + self.n_train],
                "fresh_batches": self.fresh,
            },
            "n_train": self.n_train,
            "n_val": self.n_val,
            "steps": self.steps,
            "objective": self.objective.describe(self.scales),
            "objective_spec": self.objective.spec,
            "objective_scales": dict(zip(self.objective.names, map(float, self.scales))),
            "optimizer": self.optimizer,
            "surrogate": self.surrogate,
            "tuned": list(self.space.names),
            "frozen": list(self.space.frozen),
            "held": {REASONS[k]: v for k, v in self.space.held().items()},
            "training_law": {k: v for k, v in self.training_law().items() if k != "text"},
            "val_objective_paper": self.validation["paper"]["objective"],
            "val_objective_tuned": self.validation["tuned"]["objective"],
            "val_objective_baseline": (
                self.validation["baseline"]["objective"] if "baseline" in self.validation else None
            ),
            "improvement_pct": self.improvement_pct,
            "regression": self.regression,
            "headline": self.headline().splitlines(),
            "failure_penalty": {
                "value": self.objective.failure,
                "reference": self.objective.reference or "stated",
            },
            "selection": self.selection,
            "paired_tuned_minus_paper": self.paired,
            "validation": val,
            "selected_step": self.selected_step,
            "rollouts_used": self.rollouts_used,
            "baseline": self.baseline,
            "skipped_steps": self.skipped,
            "backtracked_steps": self.backtracked,
            "stopped": self.stopped,
            "history": self.history,
            "evaluations": self.evals,
            "timings_s": self.timings,
            "gains_paper": gains_to_json(self.gains_paper),
            "gains_tuned": gains_to_json(self.gains_tuned),
            "gains_final": gains_to_json(self.gains_final),
            "gains_baseline": (
                gains_to_json(self.gains_baseline) if self.gains_baseline is not None else None
            ),
        }

    def save(self, out) -> dict:
        """Write ``out/results.json`` and ``out/gains.json`` (the tuned gains); returns paths."""
        from jaxsmc import scenarios
        from jaxsmc.analysis.gains_io import save_gains
        from jaxsmc.analysis.storage import write_atomic

        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        data = self.summary()
        results = write_atomic(out / "results.json", json.dumps(_jsonable(data), indent=2) + "\n")
        info = {
            "objective": data["objective"],
            "seed": self.seed,
            "validation_samples": data["samples"]["validation"],
            "training_samples": data["samples"]["training"],
            "val_objective_paper": data["val_objective_paper"],
            "val_objective_tuned": data["val_objective_tuned"],
            "recheck": f"jaxsmc montecarlo {self.scenario.name} --gains {out / 'gains.json'} "
            + "".join(f"--set {shlex.quote(x)} " for x in scenarios.settings(self.scenario))
            + "--samples N --seed S (S != the tuning seed for samples it never saw)",
        }
        gains = save_gains(out / "gains.json", self.gains_tuned, self.scenario, info=info)
        return {"results": results, "gains": gains}


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.ndarray, np.generic)) or hasattr(obj, "__array__"):
        a = np.asarray(obj)
        return _jsonable(a.tolist()) if a.ndim else _jsonable(a.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


# -- tune ---------------------------------------------------------------------------------------
def _check_int(name, v, low=1):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
    return int(v)


def _placement(n: int, devices):
    devices = list(devices if devices is not None else jax.local_devices())
    if len(devices) > 1 and n % len(devices) == 0:
        from jax.sharding import Mesh, NamedSharding, PartitionSpec

        return NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))
    return devices[0]


def _say(progress, line):
    if progress:
        (progress if callable(progress) else lambda s: print(s, file=sys.stderr, flush=True))(line)


def tune(
    scenario,
    n_train: int = 64,
    n_val: int = 256,
    steps: int = 30,
    seed: int = 0,
    *,
    objective="cvar95:iae",
    optimizer=None,
    learning_rate: float = 0.1,
    max_grad_norm: float = 1.0,
    frozen=(),
    bounds=None,
    surrogate: str | None = "tanh",
    eps=None,
    fresh: bool = False,
    eval_every: int | None = None,
    val_history: int | None = None,
    baseline: str | None = "cma",
    baseline_sigma: float = 1.0,
    baseline_rollouts: int | None = None,
    sampler=None,
    metrics=None,
    devices=None,
    progress=None,
    out=None,
    selection: str = "fewest-failures",
    resume: bool = False,
) -> TuneResult:
    """Tune ``scenario``'s controller gains (see the module docstring); ``out=DIR``: the folder is
    checked before any rollout (a foreign or earlier result folder is refused), locked while
    tuning, keeps the finished steps in ``DIR/tune_state.json`` (written atomically after each)
    and gets ``results.json`` and ``gains.json``; ``resume=True`` continues the interrupted
    tuning kept there (the same arguments; another tuning is refused, naming what differs).
    An interruption (Ctrl-C) raises ``TuneInterrupted``, saying what is kept.

    ``selection``: ``"fewest-failures"`` (the best iterate has the fewest diverged training
    samples, then the lowest objective) or ``"objective"`` (the lowest objective, whatever it
    diverges on: a trade the user asks for).

    ``eps``: (start, end) of the surrogate's width (default: for a sign law the controller's own
    width → 1/100 of it; a sat or tanh law trains as deployed, no surrogate), a number
    (constant) or a function of the step. ``val_history``: validation samples
    scored at each selection score for the history (default min(n_val, 256); 0: none).
    ``progress``: True (lines on stderr), a function of a line, or None/False.
    ``baseline_rollouts``: the baseline's budget (default: the tuner's rollouts).
    """
    from jaxsmc import scenarios as registry

    # -- every argument is checked before the first rollout ------------------------------------
    sc = registry.get(scenario) if isinstance(scenario, str) else scenario
    if not isinstance(sc, Scenario):
        raise ValueError(f"scenario must be a Scenario or a name, got {type(scenario).__name__}")
    n_train = _check_int("n_train (--samples)", n_train, 2)
    n_val = _check_int("n_val (--val-samples)", n_val, 2)
    steps = _check_int("steps (--steps)", steps, 1)
    seed = check_seed(seed)
    check_run_size(n_val + n_train * (steps if fresh else 1))
    obj = tune_objective(objective)
    obj.check_weights(state_dtype(sc.x0))
    if selection not in ("fewest-failures", "objective"):
        raise ValueError(f"selection must be 'fewest-failures' or 'objective', got {selection!r}")
    if resume and out is None:
        raise ValueError("resume needs out (the folder of the interrupted tuning)")
    if optimizer is None:
        for name, v in (("learning_rate", learning_rate), ("max_grad_norm", max_grad_norm)):
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
            if not (ok and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite number > 0, got {v!r}")
        optimizer = optax.chain(
            optax.clip_by_global_norm(max_grad_norm),
            optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate),
        )
        opt_text = (
            f"chain(clip_by_global_norm({max_grad_norm:g}), adam(learning_rate={learning_rate:g}))"
        )
    else:
        if not (hasattr(optimizer, "init") and hasattr(optimizer, "update")):
            raise ValueError("optimizer must be an optax GradientTransformation (init, update)")
        opt_text = getattr(optimizer, "__name__", type(optimizer).__name__)
    if surrogate not in (None, "tanh", "sat"):
        raise ValueError(f"surrogate must be 'tanh', 'sat' or None, got {surrogate!r}")
    if eps is not None and not _has_switching(sc.gains):
        raise ValueError(
            f"eps (surrogate width) = {eps!r} would have no effect: {sc.controller.name} has no "
            "switching terms to smooth; leave it out"
        )
    # Only the sign law needs a surrogate (its derivative is 0). A law whose switching is already
    # continuous (sat, tanh: the design, not a stand-in for sign) trains as deployed, at its own
    # width, unless eps= asks for a surrogate schedule.
    as_deployed = not _has_switching(sc.gains) or (
        sc.gains.switching.kind != "sign" and eps is None
    )
    smooth = surrogate is not None and not as_deployed
    eps0 = _eps_default(sc.gains)
    schedule = _schedule(eps0 if as_deployed else (eps0, eps0 / 100) if eps is None else eps, steps)
    given = np.asarray(eps if eps is not None else (), dtype=float)  # both ends, used or not
    if not np.all(np.isfinite(schedule) & (schedule > 0)) or not np.all(
        np.isfinite(given) & (given > 0)
    ):
        raise ValueError(f"eps (surrogate width) must be finite and > 0, got {eps!r}")
    eval_every = max(1, steps // 10) if eval_every is None else _check_int("eval_every", eval_every)
    val_history = min(n_val, 256) if val_history is None else val_history
    val_history = _check_int("val_history", val_history, 0)
    if val_history > n_val:
        raise ValueError(f"val_history must be <= n_val ({n_val}), got {val_history}")
    if baseline not in (None, "cma"):
        raise ValueError(f"baseline must be 'cma' or None, got {baseline!r}")
    if not baseline_sigma > 0:
        raise ValueError(f"baseline_sigma must be > 0, got {baseline_sigma!r}")
    if baseline_rollouts is not None:
        baseline_rollouts = _check_int("baseline_rollouts", baseline_rollouts, 2 * n_train)
    sampler = sampler if sampler is not None else registry.sampler(sc.name)
    prepare(sc, sampler)
    space = gain_space(sc.gains, frozen=frozen, bounds=bounds)
    _check_terms(sc, sampler, obj, metrics)
    train_metrics = _needed_metrics(sc, obj, metrics)
    plan = None
    if out is not None:  # what the kept state must have been made by to be continued
        from jaxsmc.analysis.montecarlo import study

        tuning = dict(
            objective=obj.spec, failure=obj.failure, factor=obj.factor, floor=obj.floor,
            n_train=n_train, n_val=n_val, steps=steps, fresh=fresh, eval_every=eval_every,
            val_history=val_history, baseline=baseline, baseline_sigma=baseline_sigma,
            baseline_rollouts=baseline_rollouts, optimizer=opt_text, surrogate=surrogate,
            eps_schedule=hashlib.sha256(np.asarray(schedule).tobytes()).hexdigest()[:16],
            tuned=space.names, frozen=space.frozen, low=space.low,
            high=space.high, selection=selection,
        )  # fmt: skip
        n_study = n_val + n_train * (steps if fresh else 1)
        plan = _jsonable({"study": study(sc, sampler, n_study, seed, 0, metrics), "tuning": tuning})
        plan = json.loads(json.dumps(plan))
    with contextlib.ExitStack() as stack:
        state, keep = None, None
        if out is not None:  # checked and locked before any rollout
            state = stack.enter_context(_result_folder(out, plan, resume))
            keep = partial(_keep, Path(out), plan)
        try:
            result = _tune(
                sc, sampler, obj, space, optimizer, opt_text, seed, n_train, n_val, steps, fresh,
                surrogate if smooth else None, schedule, eval_every, val_history, baseline,
                baseline_sigma, baseline_rollouts, metrics, train_metrics, devices, progress,
                selection, keep, state,
            )  # fmt: skip
        except KeyboardInterrupt:
            raise TuneInterrupted(_interrupted(out, steps)) from None
        if out is not None:
            result.save(out)
            (Path(out) / STATE).unlink(missing_ok=True)  # results.json holds its history now
        return result


class TuneInterrupted(KeyboardInterrupt):
    """A tuning interrupted (Ctrl-C); its message says what is kept and how to continue."""


def _interrupted(out, steps) -> str:
    if out is None:
        return "nothing is kept (give --out DIR to keep a tuning's finished steps and --resume it)"
    path = Path(out) / STATE
    if not path.exists():
        return f"no step had finished, nothing is kept in {out}; rerun without --resume"
    done = json.loads(path.read_text())["step"]
    return (
        f"{done} of {steps} steps finished and are kept in {path}; rerun the same command with "
        "--resume to continue"
    )


def _keep(out: Path, plan, state) -> None:
    from jaxsmc.analysis.storage import write_atomic

    write_atomic(out / STATE, json.dumps({**state, "plan": plan}) + "\n")


def _needed_metrics(sc, obj, metrics=None) -> tuple | None:
    """Those of ``metrics`` (None: the scenario's) that the objective's terms read (all of them
    when a term is a function of the metrics): the training rollouts accumulate only these, so
    the gradient program compiles and runs faster."""
    given = sc.metric_set if metrics is None else tuple(metrics)
    if any(t.key is None for t, _ in obj.terms):
        return metrics
    keep = []
    for m in given:
        try:
            keys = set(m.finalize(m.init(1, 1, jnp.float32), sc.n_steps, sc.dt))
        except Exception:  # noqa: BLE001 - a metric that cannot say: keep it
            keys = None
        if keys is None or keys & {t.key for t, _ in obj.terms}:
            keep.append(m)
    return tuple(keep) if keep else metrics


def _metric_keys(sc, metrics):
    """The keys the rollout's metrics produce, from their accumulators (no rollout traced)."""
    keys = set()
    for m in sc.metric_set if metrics is None else metrics:
        try:
            keys |= set(m.finalize(m.init(1, 1, jnp.float32), sc.n_steps, sc.dt))
        except Exception:  # noqa: BLE001 - a metric that cannot say without a rollout
            return None
    return keys


def _check_terms(sc, sampler, obj, metrics) -> None:
    """Every term of the objective reads a metric the rollout produces (traced, not run, when a
    term is a function or a metric cannot tell its keys)."""
    keys = _metric_keys(sc, metrics)
    if keys is not None and all(t.key is not None for t, _ in obj.terms):
        for t, _ in obj.terms:
            if t.key not in keys:
                raise ValueError(
                    f"objective {obj.spec!r}: unknown metric {t.key!r}; metrics are "
                    f"{', '.join(sorted(keys))}"
                )
        if all(t.component is None for t, _ in obj.terms):
            return  # a component's range needs the metric's shape: traced below
    core = sc.core()

    def one():
        s, _ = sample(core, sampler, seed_key(0), 0)
        return obj.term_values(rollout(s, metrics=metrics).metrics)

    try:
        jax.eval_shape(one)
    except ValueError as err:
        raise ValueError(f"objective {obj.spec!r}: {err}") from None


@contextlib.contextmanager
def _result_folder(out, plan, resume):
    """Check and lock ``out``; yields the kept state to continue (``resume``) or None."""
    from jaxsmc.analysis.montecarlo import _differences
    from jaxsmc.analysis.storage import (
        LOCK,
        ResultsFolderError,
        check_writable,
        folder_lock,
        read_json,
    )

    out = Path(out)
    check_writable(out, "--out", folder=True)
    kept = out / STATE
    if out.exists():
        if (out / "results.json").exists() and not kept.exists():
            raise ResultsFolderError(
                f"{out} already holds a tuning result; choose another --out (or remove it)"
            )
        if any(p.name not in (LOCK, STATE, "results.json") for p in out.iterdir()):
            raise ResultsFolderError(
                f"{out} exists, is not empty and is not a jaxsmc results folder; use another --out"
            )
    with folder_lock(out):
        state = None
        if kept.exists():
            state = read_json(kept, "kept tuning state")
            if state.get("format") != STATE_FORMAT:
                raise ResultsFolderError(f"{kept} is not a tuning state of this version")
            if not resume:
                raise ResultsFolderError(
                    f"{out} holds an interrupted tuning ({state.get('step')} steps finished); "
                    "pass --resume to continue it, or choose another --out"
                )
            have = state.pop("plan", {})
            if have != plan:
                diff = _differences(have.get("study", {}), plan["study"])
                diff += _differences({"tuning": have.get("tuning")}, {"tuning": plan["tuning"]})
                raise ResultsFolderError(
                    f"{out} holds another tuning (differs in: {'; '.join(diff) or 'settings'}); "
                    "use another --out"
                )
        elif resume:
            raise ResultsFolderError(f"{out} holds no interrupted tuning to resume ({STATE})")
        yield state


def _check_start(obj, values, terms, fail, train_idx, seed) -> None:
    """Refuse a tuning its start cannot move: every training sample diverges (a diverged sample
    carries no gradient), or the objective is not finite or identically 0 on the healthy ones
    (nothing to lower; a relative change would be 0/0)."""
    ok = fail < 0
    where = f"training samples [{train_idx[0]}, {train_idx[-1] + 1}) of seed {seed}"
    if not ok.any():
        raise ValueError(
            f"every training sample diverges under the starting gains: {fail.size} of "
            f"{fail.size} ({where}) fail, the first at step {int(fail.min())}; a diverged sample "
            "carries no gradient, so no step can move them: start from gains that keep some "
            "samples bounded (e.g. the controller's defaults), or a shorter t_final"
        )
    for j, name in enumerate(obj.names):
        if not np.isfinite(terms[ok, j]).any():
            raise ValueError(
                f"objective term {name} is not finite on any healthy training sample under the "
                f"starting gains ({where}): it cannot be tuned; check the metric"
            )
    if np.all(values[ok] == 0):
        raise ValueError(
            f"objective {obj.spec!r} is 0 on every healthy training sample under the starting "
            f"gains ({where}): there is nothing to lower; choose a metric the gains move"
        )


def _leaves(tree) -> list:
    return [
        {"dtype": str(np.asarray(x).dtype), "shape": list(np.shape(x)),
         "data": np.asarray(x).reshape(-1).tolist()}
        for x in jax.tree_util.tree_leaves(tree)
    ]  # fmt: skip


def _from_leaves(like, saved):
    """``like``'s tree with the leaves of ``saved`` (``_leaves``), each checked against it."""
    leaves, treedef = jax.tree_util.tree_flatten(like)
    out = []
    if len(saved) != len(leaves):
        raise ValueError("the kept optimiser state does not fit this optimiser")
    for x, s in zip(leaves, saved):
        a = np.asarray(s["data"], dtype=s["dtype"]).reshape(s["shape"])
        if a.shape != np.shape(x) or a.dtype != np.asarray(x).dtype:
            raise ValueError("the kept optimiser state does not fit this optimiser")
        out.append(jnp.asarray(a))
    return jax.tree_util.tree_unflatten(treedef, out)


def _tune(sc, sampler, obj, space, optimizer, opt_text, seed, n_train, n_val, steps, fresh,
          surrogate, schedule, eval_every, val_history, baseline, baseline_sigma,
          baseline_rollouts, metrics, train_metrics, devices, progress, selection="fewest-failures",
          keep=None, state=None):  # fmt: skip
    """The tuning. ``keep(state)``: called with the JSON state after the start's score and each
    finished step (``tune`` writes it to DIR/tune_state.json); ``state``: such a state to
    continue from."""
    key = seed_key(seed)
    dtype = state_dtype(sc.x0)
    # The paper's gains as every other gain set is held (concrete, strongly typed arrays; θ = 0
    # is them exactly): one compiled Monte-Carlo program then serves all (a weakly typed default
    # such as jnp.full((3,), 88.0) would compile its own).
    sc = sc.replace(gains=_concrete(space, np.zeros(space.size, dtype), sc.gains))
    core = sc.core()
    base = core.gains
    place = _placement(n_train, devices)
    train_idx = np.arange(n_val, n_val + n_train)
    theta0 = np.zeros(space.size, dtype)  # θ = 0: the paper's gains, exactly
    weights = np.asarray([w for _, w in obj.terms])
    # The rollout programs see the terms alone (one compile whatever the penalty); the penalty,
    # fixed below, only `judge`
    terms = dataclasses.replace(obj, failure="worst", factor=10.0, floor=1e6, reference="")
    common = dict(sampler=sampler, obj=terms, space=space, metrics=train_metrics)

    def put(idx):
        return jax.device_put(jnp.asarray(idx, jnp.int32), place)

    def score(theta, idx, scales):
        """True-controller values (B,), failure steps and terms of the gains at θ on idx."""
        v, fail, terms = _values(
            core, key=key, theta=jnp.asarray(theta, dtype), base=base,
            eps=jnp.asarray(1.0, dtype), scales=scales, idx=put(idx), surrogate=None, **common,
        )  # fmt: skip
        return np.asarray(v), np.asarray(fail), np.asarray(terms)

    t0 = time.perf_counter()
    if state is None:
        # The paper's gains on the training batch: the scales of the terms, the failure penalty
        # (fixed here for every candidate) and the first candidate.
        _, fail0, terms0 = score(theta0, train_idx, jnp.ones(len(obj.terms), dtype))
        ok0 = fail0 < 0
        with np.errstate(invalid="ignore"):
            scales = np.abs(terms0[ok0]).mean(axis=0) if ok0.any() else np.ones(len(obj.terms))
        scales = np.where(np.isfinite(scales) & (scales > 0), scales, 1.0)
        values0 = terms0 @ (weights / scales)
        _check_start(obj, values0, terms0, fail0, train_idx, seed)
        judge = obj.fixed(values0, ~ok0)
        J0 = float(judge.reduce(jnp.asarray(values0), jnp.asarray(~ok0)))
        st = {
            "format": STATE_FORMAT, "step": 0, "scales": scales.tolist(),
            "penalty": judge.failure, "reference": judge.reference,
            "theta": theta0.tolist(), "opt_state": None, "pending": None,
            "rollouts": n_train, "timings": {"paper_train_score": time.perf_counter() - t0,
                                             "tuning": 0.0, "gradient_steps": 0.0},
            "hist": {"step": [], "eps": [], "train_surrogate": [], "grad_norm": [], "applied": []},
            "evals": {"step": [0], "train_true": [J0], "train_failed": [int((~ok0).sum())],
                      "val_true": []},
            "best": None, "skipped": [], "backtracked": [], "stopped": None,
            "paper_val_true": None,
        }  # fmt: skip
        st["best"] = {"step": 0, "objective": J0, "failed": int((~ok0).sum()),
                      "theta": theta0.tolist()}  # fmt: skip
    else:
        st = state
        judge = dataclasses.replace(obj, failure=st["penalty"], reference=st["reference"])
    scales = np.asarray(st["scales"], np.float64)
    scales_j = jnp.asarray(scales, dtype)
    J_paper_train = st["evals"]["train_true"][0]

    def objective_of(v, fail):
        return float(judge.reduce(jnp.asarray(v), jnp.asarray(fail >= 0)))

    def val_score(theta):  # the Monte-Carlo path: the program the final validation runs
        gains = _concrete(space, np.asarray(theta, dtype), sc.gains)
        return _validate(sc.replace(gains=gains), sampler, key, val_history, judge, scales,
                         metrics, devices)["objective"]  # fmt: skip

    def better(J, failed):
        b = st["best"]
        if not math.isfinite(J):
            return False
        if selection == "objective":
            return J < b["objective"]
        return (failed, J) < (b["failed"], b["objective"])

    def save(done=None):
        """Keep the state (after ``done`` finished steps: θ, the optimiser's state, the step
        not yet checked)."""
        if done is not None:
            st["step"] = done
            st["theta"] = np.asarray(theta).tolist()
            st["opt_state"] = _leaves(opt_state)
            st["pending"] = (
                None if pending is None
                else {"theta": pending[0].tolist(), "update": pending[1].tolist()}
            )  # fmt: skip
        st["timings"]["tuning"] += time.perf_counter() - clock[0]
        clock[0] = time.perf_counter()
        if keep is not None:
            keep(_jsonable(st))

    clock = [t0]
    if state is None:
        if val_history:
            st["paper_val_true"] = val_score(theta0)
            st["evals"]["val_true"].append(st["paper_val_true"])
        save()
    paper_val_hist = st["paper_val_true"]
    _say(progress, f"tune {sc.name}/{sc.controller.name}: {space.describe()}")
    _say(progress, "  " + _training_law(sc.gains, surrogate, schedule)["text"])
    _say(progress, f"  {obj.spec}, {n_train} training samples, {steps} steps; paper's gains: "
                   f"training objective {J_paper_train:.4g}, {st['evals']['train_failed'][0]} of "
                   f"{n_train} diverge; {judge.penalty.penalty_text()}")  # fmt: skip
    init = optimizer.init(jnp.asarray(theta0))
    opt_state = init if st["opt_state"] is None else _from_leaves(init, st["opt_state"])
    update = jax.jit(optimizer.update)
    theta = np.asarray(st["theta"], dtype)
    pending = None  # (θ before, update) of the step just applied, until a rollout checks it
    if st["pending"] is not None:
        pending = tuple(np.asarray(st["pending"][k], dtype) for k in ("theta", "update"))
    hist, evals = st["hist"], st["evals"]

    def grad_eval(th, k, idx):
        t1 = time.perf_counter()
        v, fail, _, g = _value_and_grads(
            core, key=key, theta=jnp.asarray(th), base=base, eps=jnp.asarray(schedule[k], dtype),
            scales=scales_j, idx=put(idx), surrogate=surrogate, **common,
        )  # fmt: skip
        st["rollouts"] += n_train
        st["timings"]["gradient_steps"] += time.perf_counter() - t1
        return v, fail, g

    def true_eval(th):
        vt, ft, _ = score(th, train_idx, scales_j)
        st["rollouts"] += n_train
        return vt, ft

    def backtrack(step, evaluate):
        """The step just applied made every training sample diverge: retried at 1/2, 1/4, …
        of it; (θ, evaluate(θ)) of the first that keeps one, or (None, None)."""
        before, upd = pending
        for j in range(1, MAX_HALVINGS + 1):
            th = (before + upd * np.asarray(0.5**j, dtype)).astype(dtype)
            out = evaluate(th)
            if not np.all(np.asarray(out[1]) >= 0):
                st["backtracked"].append({"step": step, "halvings": j, "scale": 0.5**j})
                _say(progress, f"  step {step}: every training sample diverged after it; "
                               f"retried at 1/{2**j} of it")  # fmt: skip
                return th, out
        st["backtracked"].append({"step": step, "halvings": MAX_HALVINGS, "scale": 0.0})
        st["stopped"] = {
            "step": step,
            "reason": f"every training sample diverged after step {step}, even at "
            f"1/{2**MAX_HALVINGS} of it: the step is rejected and the tuning stops at the gains "
            "before it",
        }
        _say(progress, f"  step {step}: {st['stopped']['reason']}")
        return None, None

    def select(step, th, vt, ft, line):
        """Score θ as a candidate; returns the progress line (said once the step is kept)."""
        J_true = objective_of(vt, ft)
        failed = int((np.asarray(ft) >= 0).sum())
        evals["step"].append(step)
        evals["train_true"].append(J_true)
        evals["train_failed"].append(failed)
        line += f"true controller: training {J_true:.4g} ({failed} of {n_train} diverge)"
        if val_history:
            evals["val_true"].append(val_score(th))
            line += f", validation {evals['val_true'][-1]:.4g} (paper {paper_val_hist:.4g})"
        if better(J_true, failed):
            st["best"] = {"step": step, "objective": J_true, "failed": failed,
                          "theta": np.asarray(th).tolist()}  # fmt: skip
        return line

    for k in range(steps if st["stopped"] else st["step"], steps):
        idx = train_idx if not fresh else np.arange(n_val + k * n_train, n_val + (k + 1) * n_train)
        v, fail, g = grad_eval(theta, k, idx)
        if pending is not None and np.all(np.asarray(fail) >= 0):
            th, out = backtrack(k, partial(grad_eval, k=k, idx=idx))
            if th is None:  # θ stays the gains before the rejected step
                theta, pending = pending[0], None
                save(k)
                break
            theta, (v, fail, g) = th, out
        pending = None
        J, grad, ok, bad = _combine(judge, v, fail, g)
        J, ok, bad = float(J), bool(ok), int(bad)
        gnorm = float(jnp.linalg.norm(grad))
        hist["step"].append(k + 1)
        hist["eps"].append(float(schedule[k]))
        hist["train_surrogate"].append(J)
        hist["grad_norm"].append(gnorm if ok else float("nan"))
        hist["applied"].append(ok)
        if ok:
            upd, opt_state = update(grad, opt_state, jnp.asarray(theta))
            pending = (theta, np.asarray(upd, dtype))
            theta = (theta + pending[1]).astype(dtype)
        else:
            reason = (
                "objective is not finite"
                if not math.isfinite(J)
                else f"non-finite gradient on {bad} sample(s) of the batch"
                if bad
                else "gradient is not finite"
            )
            st["skipped"].append({"step": k + 1, "reason": reason})
            _say(progress, f"  step {k + 1}: skipped ({reason})")
        line = None
        if (k + 1) % eval_every == 0 or k + 1 == steps:
            vt, ft = true_eval(theta)
            label = k + 1
            if k + 1 == steps and pending is not None and np.all(ft >= 0):
                th, out = backtrack(k + 1, true_eval)  # the last step: checked by its score
                if th is None:
                    theta, label = pending[0], k
                    vt, ft = true_eval(theta)
                else:
                    theta, (vt, ft) = th, out
                pending = None
            line = select(label, theta, vt, ft, f"  step {label}/{steps}: ε {schedule[k]:.3g}, "
                                                f"surrogate {J:.4g}, ")  # fmt: skip
        save(k + 1)
        if line:
            _say(progress, line)
    rollouts = st["rollouts"]
    timings = dict(st["timings"])
    theta_best = np.asarray(st["best"]["theta"], dtype)
    gains_tuned = _concrete(space, theta_best, sc.gains)
    gains_final = _concrete(space, theta, sc.gains)

    # -- the gradient-free baseline at the same number of rollouts -----------------------------
    base_info, gains_baseline = None, None
    if baseline == "cma":
        t2 = time.perf_counter()
        # the tuner's rollouts (or baseline_rollouts), the paper's score included
        budget = ((baseline_rollouts or rollouts) - n_train) // n_train
        seen = [(J_paper_train, evals["train_failed"][0], np.asarray(theta0, np.float64))]

        def f(X):
            out = []
            for x in X:
                v, fail, _ = score(x, train_idx, scales_j)
                seen.append((objective_of(v, fail), int((fail >= 0).sum()), np.asarray(x)))
                out.append(seen[-1][0])
            return out

        _, _, bhist, gens = cma_es(f, np.asarray(theta0, np.float64), baseline_sigma, budget,
                                   seed=seed)  # fmt: skip
        # its pick is the tuner's rule: fewest failures first (the paper's gains on a tie)
        rank = (lambda s: s[0]) if selection == "objective" else (lambda s: (s[1], s[0]))
        fx, failed_x, x = min((s for s in seen if math.isfinite(s[0])), key=rank)
        gains_baseline = _concrete(space, np.asarray(x, dtype), sc.gains)
        base_info = {
            "method": f"CMA-ES from the paper's gains in θ, sigma0 = {baseline_sigma:g}, "
            "true controller on the training batch",
            "rollouts": int(n_train * (1 + budget)),
            "candidates": int(budget),
            "generations": int(gens),
            "train_objective": fx,
            "train_failed": failed_x,
            "history": [float(h) for h in bhist],
        }
        timings["baseline"] = time.perf_counter() - t2

    # -- validation on samples the tuner never saw ---------------------------------------------
    t3 = time.perf_counter()
    validation = {}
    sets = {"paper": sc.gains, "tuned": gains_tuned, "final": gains_final}
    if gains_baseline is not None:
        sets["baseline"] = gains_baseline
    done = []  # (gains, validation): a gain set met twice (tuned = final …) runs once
    for name, gains in sets.items():
        same = next((v for g, v in done if _same_gains(g, gains)), None)
        if same is None:
            same = _validate(sc.replace(gains=gains), sampler, key, n_val, judge, scales,
                             metrics, devices)  # fmt: skip
            same["ci95"] = _bootstrap(judge, same["values"], seed=seed)
            done.append((gains, same))
        validation[name] = dict(same)
    timings["validation"] = time.perf_counter() - t3
    pa, tu = validation["paper"]["values"], validation["tuned"]["values"]
    from jaxsmc.reporting.stats import paired_difference

    paired = {
        "objective_difference": validation["tuned"]["objective"] - validation["paper"]["objective"],
        "objective_difference_ci95": _bootstrap(judge, pa, tu, seed=seed),
        "per_sample": paired_difference(tu, pa),
    }
    for name in ("final", "baseline"):
        if name in validation:
            paired[f"{name}_minus_paper_ci95"] = _bootstrap(
                judge, pa, validation[name]["values"], seed=seed
            )
    if "baseline" in validation:
        paired["tuned_minus_baseline_ci95"] = _bootstrap(
            judge, validation["baseline"]["values"], tu, seed=seed
        )
    history = {**hist, "paper_train_true": J_paper_train, "paper_val_true": paper_val_hist}
    _say(progress, f"validation ({n_val} samples): paper {validation['paper']['objective']:.4g}, "
                   f"tuned {validation['tuned']['objective']:.4g}" + (
                       f", baseline {validation['baseline']['objective']:.4g}"
                       if "baseline" in validation else ""))  # fmt: skip
    return TuneResult(
        scenario=sc,
        objective=judge,
        scales=scales,
        space=space,
        seed=seed,
        n_train=n_train,
        n_val=n_val,
        steps=steps,
        fresh=fresh,
        gains_paper=sc.gains,
        gains_tuned=gains_tuned,
        gains_final=gains_final,
        selected_step=int(st["best"]["step"]),
        history=history,
        evals=evals,
        skipped=st["skipped"],
        rollouts_used=int(rollouts),
        validation=validation,
        paired=paired,
        baseline=base_info,
        timings=timings,
        optimizer=opt_text,
        surrogate=surrogate,
        gains_baseline=gains_baseline,
        backtracked=st["backtracked"],
        stopped=st["stopped"],
        selection=selection,
    )


def _same_gains(a, b) -> bool:
    la, ta = jax.tree_util.tree_flatten(a)
    lb, tb = jax.tree_util.tree_flatten(b)
    return ta == tb and all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in zip(la, lb))


def _concrete(space, theta, base):
    """``base`` with the entries of θ, every field as concrete as in ``base`` (a Python float stays
    a float, an array an array of its dtype): what a gains file reads back, bit for bit."""
    new = space.gains(jnp.asarray(theta), base)
    out = {}
    for f in space.fields:
        old, v = getattr(base, f), np.asarray(getattr(new, f))
        out[f] = type(old)(v.item()) if isinstance(old, (int, float)) else jnp.asarray(v)
    return base.replace(**out)


def _validate(sc, sampler, key, n_val, obj, scales, metrics, devices) -> dict:
    """True-controller objective of ``sc`` on validation samples [0, n_val) (the Monte-Carlo path:
    identical to ``monte_carlo(sc, n_val, seed)``)."""
    res, _ = run_batch(sc.core(), sampler, key, np.arange(n_val), metrics=metrics, devices=devices)
    m = {k: jnp.asarray(v) for k, v in res.metrics.items()}
    terms = np.asarray(jax.vmap(obj.term_values)(m), dtype=np.float64)
    w = np.asarray([w for _, w in obj.terms])
    values = terms @ (w / np.asarray(scales, dtype=np.float64))
    failed = np.asarray(res.fail_step) >= 0
    pen = np.asarray(obj.penalty.penalised(jnp.asarray(values), jnp.asarray(failed)), np.float64)
    out = {
        "objective": obj.risk_of(pen),
        "values": pen,
        "failed": int(failed.sum()),
        "terms_mean": {
            n: float(terms[~failed, j].mean()) if (~failed).any() else None
            for j, n in enumerate(obj.names)
        },
        "terms_cvar95": {
            n: float(
                np.sort(terms[~failed, j])[-max(1, math.ceil(0.05 * (~failed).sum())) :].mean()
            )
            if (~failed).any()
            else None
            for j, n in enumerate(obj.names)
        },
    }
    for name in ("iae", "tv_rate"):
        if name in res.metrics:
            tot = np.asarray(res.metrics[name], np.float64).reshape(n_val, -1).sum(axis=1)
            out[f"{name}_mean"] = float(tot[~failed].mean()) if (~failed).any() else None
            out[f"{name}_cvar95"] = (
                float(np.sort(tot[~failed])[-max(1, math.ceil(0.05 * (~failed).sum())) :].mean())
                if (~failed).any()
                else None
            )
            out[f"{name}_per_sample"] = tot
    out["failed_ci95"] = list(wilson_interval(out["failed"], n_val))
    if sc.success is not None:
        ok = ~failed & np.asarray(sc.success(res.metrics), dtype=bool)
        out["success_rate"] = float(ok.mean())
        out["success_ci95"] = list(wilson_interval(int(ok.sum()), n_val))
    return out
