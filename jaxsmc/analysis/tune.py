"""Differentiable gain tuning over the uncertainty batch, judged on samples the tuner never saw.

``tune(scenario, n_train, n_val, steps, seed, objective=, optimizer=, frozen=, bounds=)``
optimises a controller's gains with optax on a robust objective over a batch of samples of the
scenario's dispersion, then judges the result on other samples of the same dispersion.

This module is the driver: the checks of every argument, the compiled per-sample programs, the
gradient steps and the selection of the best iterate, the result folder and ``resume``. Each other
job has its module: the objective (``TuneObjective``, ``tune_objective``) in
``jaxsmc.analysis.objectives``, the gains as a vector θ in ``jaxsmc.analysis.gain_space``, the
smooth surrogate in ``jaxsmc.analysis.surrogate``, the CMA-ES baseline in
``jaxsmc.analysis.baselines``, the result and its judging on the validation samples in
``jaxsmc.analysis.tune_result``, the bootstrap in ``jaxsmc.stats``.

Samples. Every sample is a Monte-Carlo sample of ``seed``, evaluated through the one per-sample
limit state (``jaxsmc.sim.limit_state``, the gains its own argument, over the per-sample path
``jaxsmc.sim.batch.sample``): validation = samples ``[0, n_val)`` (exactly what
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
import sys
import time
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxsmc import scenarios as registry
from jaxsmc.analysis.baselines import cma_baseline, cma_es
from jaxsmc.analysis.gain_space import GainSpace, gain_space
from jaxsmc.analysis.montecarlo import _differences, check_run_size, prepare, study
from jaxsmc.analysis.objectives import TuneObjective, tune_objective
from jaxsmc.analysis.surrogate import (
    default_width,
    gains_at,
    has_switching,
    training_law,
    width_schedule,
)
from jaxsmc.analysis.tune_result import FORMAT, TuneResult, held_out, jsonable, validate
from jaxsmc.pytree import state_dtype
from jaxsmc.sim.dispersion import as_sampler
from jaxsmc.sim.keys import check_seed, seed_key
from jaxsmc.sim.limit_state import limit_state
from jaxsmc.sim.scenario import Scenario, expect_scenario
from jaxsmc.storage import (
    LOCK,
    ResultsFolderError,
    check_writable,
    folder_lock,
    read_json,
    write_atomic,
)

__all__ = [
    "tune",
    "TuneInterrupted",
    "tuning_loss",
    # what tune takes and returns, defined in the modules of their jobs
    "TuneResult",
    "TuneObjective",
    "tune_objective",
    "GainSpace",
    "gain_space",
    "cma_es",
    "FORMAT",
]

#: An interrupted tuning's finished steps, in its --out folder until the tuning finishes.
STATE = "tune_state.json"
STATE_FORMAT = "jaxsmc-tune-state/1"
#: Halvings a step gets when every training sample diverges after it (1/64 of it at the last).
MAX_HALVINGS = 6


# -- per-sample values and gradients ------------------------------------------------------------
def _sample_value(sc, sampler, key, obj, space, metrics, surrogate, theta, base, eps, scales, i):
    """(value, (fail_step, terms)) of sample i under the gains at θ: the limit state with the
    tuning objective's per-sample value and its terms."""
    gains = gains_at(space, surrogate, theta, base, eps)
    (v, terms), fail = limit_state(
        sc,
        sampler,
        key,
        i,
        lambda m: (obj.per_sample(m, scales), obj.term_values(m)),
        gains=gains,
        metrics=metrics,
    )
    return v, (fail, terms)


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
    eps = default_width(sc.gains) if eps is None else eps

    def loss(theta):
        f = partial(_sample_value, core, sampler, key, obj, space, metrics, surrogate)
        v, (fail, _) = jax.vmap(lambda i: f(theta, core.gains, jnp.asarray(eps, dtype), scales, i))(
            idx
        )
        return obj.reduce(v, fail >= 0)

    return loss, jnp.zeros(space.size, dtype)


# -- tune ---------------------------------------------------------------------------------------
def _check_int(name, v, low=1):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
    return int(v)


def _placement(n: int, devices):
    devices = list(devices if devices is not None else jax.local_devices())
    if len(devices) > 1 and n % len(devices) == 0:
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
    # -- every argument is checked before the first rollout ------------------------------------
    sc = expect_scenario(scenario)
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
    if eps is not None and not has_switching(sc.gains):
        raise ValueError(
            f"eps (surrogate width) = {eps!r} would have no effect: {sc.controller.name} has no "
            "switching terms to smooth; leave it out"
        )
    # Only the sign law needs a surrogate (its derivative is 0). A law whose switching is already
    # continuous (sat, tanh: the design, not a stand-in for sign) trains as deployed, at its own
    # width, unless eps= asks for a surrogate schedule.
    as_deployed = not has_switching(sc.gains) or (sc.gains.switching.kind != "sign" and eps is None)
    smooth = surrogate is not None and not as_deployed
    eps0 = default_width(sc.gains)
    schedule = width_schedule(
        eps0 if as_deployed else (eps0, eps0 / 100) if eps is None else eps, steps
    )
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
    sampler = as_sampler(sampler if sampler is not None else registry.sampler(sc.name))
    prepare(sc, sampler)
    space = gain_space(sc.gains, frozen=frozen, bounds=bounds)
    _check_terms(sc, sampler, obj, metrics)
    train_metrics = _needed_metrics(sc, obj, metrics)
    plan = None
    if out is not None:  # what the kept state must have been made by to be continued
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
        plan = jsonable({"study": study(sc, sampler, n_study, seed, 0, metrics), "tuning": tuning})
        plan = json.loads(json.dumps(plan))
    with contextlib.ExitStack() as stack:
        state, keep = None, None
        if out is not None:  # checked and locked before any rollout
            state = stack.enter_context(_result_folder(out, plan, resume))
            keep = partial(_keep, Path(out), plan)
        try:
            result = _tune(
                problem=_Problem(sc=sc, sampler=sampler, obj=obj, space=space, metrics=metrics,
                                 train_metrics=train_metrics, devices=devices),
                samples=_Samples(seed=seed, n_train=n_train, n_val=n_val, steps=steps,
                                 fresh=fresh),
                training=_Training(optimizer=optimizer, opt_text=opt_text,
                                   surrogate=surrogate if smooth else None, schedule=schedule,
                                   eval_every=eval_every, val_history=val_history,
                                   selection=selection),
                baseline=_Baseline(method=baseline, sigma=baseline_sigma,
                                   rollouts=baseline_rollouts),
                progress=progress, keep=keep, state=state,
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
        return limit_state(core, sampler, seed_key(0), 0, obj.term_values, metrics=metrics)[0]

    try:
        jax.eval_shape(one)
    except ValueError as err:
        raise ValueError(f"objective {obj.spec!r}: {err}") from None


@contextlib.contextmanager
def _result_folder(out, plan, resume):
    """Check and lock ``out``; yields the kept state to continue (``resume``) or None."""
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


# -- the tuning, its arguments checked by tune ---------------------------------------------------
@dataclasses.dataclass(frozen=True)
class _Problem:
    """What is tuned, on which samples' dispersion, and how it is judged."""

    sc: Scenario
    sampler: object
    obj: TuneObjective
    space: GainSpace
    metrics: tuple | None  # of the true-controller scores and the validation (None: the scenario's)
    train_metrics: tuple | None  # of the gradient rollouts: those the objective reads
    devices: object = None


@dataclasses.dataclass(frozen=True)
class _Samples:
    """Validation = samples [0, n_val) of ``seed``, training = [n_val, n_val + n_train) (``fresh``:
    step k trains on the k-th batch after them)."""

    seed: int
    n_train: int
    n_val: int
    steps: int
    fresh: bool


@dataclasses.dataclass(frozen=True)
class _Training:
    """How the gradient steps run and which iterate is kept."""

    optimizer: object
    opt_text: str
    surrogate: str | None  # the switching the steps train on (None: the law as deployed)
    schedule: np.ndarray  # its width ε_k per step
    eval_every: int
    val_history: int
    selection: str


@dataclasses.dataclass(frozen=True)
class _Baseline:
    """The gradient-free baseline: ``method`` "cma" or None, σ0, rollouts (None: the tuner's)."""

    method: str | None
    sigma: float
    rollouts: int | None


def _tune(*, problem: _Problem, samples: _Samples, training: _Training, baseline: _Baseline,
          progress=None, keep=None, state=None) -> TuneResult:  # fmt: skip
    """The tuning. ``keep(state)``: called with the JSON state after the start's score and each
    finished step (``tune`` writes it to DIR/tune_state.json); ``state``: such a state to
    continue from."""
    sc, sampler, obj, space = problem.sc, problem.sampler, problem.obj, problem.space
    metrics, train_metrics, devices = problem.metrics, problem.train_metrics, problem.devices
    n_train, n_val, fresh = samples.n_train, samples.n_val, samples.fresh
    seed, steps = samples.seed, samples.steps
    optimizer, opt_text = training.optimizer, training.opt_text
    surrogate, schedule = training.surrogate, training.schedule
    eval_every, val_history = training.eval_every, training.val_history
    selection = training.selection
    key = seed_key(seed)
    dtype = state_dtype(sc.x0)
    # The paper's gains as every other gain set is held (concrete, strongly typed arrays; θ = 0
    # is them exactly): one compiled Monte-Carlo program then serves all (a weakly typed default
    # such as jnp.full((3,), 88.0) would compile its own).
    sc = sc.replace(gains=space.concrete(np.zeros(space.size, dtype), sc.gains))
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
        gains = space.concrete(np.asarray(theta, dtype), sc.gains)
        return validate(
            sc.replace(gains=gains),
            sampler=sampler,
            key=key,
            n_val=val_history,
            obj=judge,
            scales=scales,
            metrics=metrics,
            devices=devices,
        )["objective"]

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
            keep(jsonable(st))

    clock = [t0]
    if state is None:
        if val_history:
            st["paper_val_true"] = val_score(theta0)
            st["evals"]["val_true"].append(st["paper_val_true"])
        save()
    paper_val_hist = st["paper_val_true"]
    _say(progress, f"tune {sc.name}/{sc.controller.name}: {space.describe()}")
    _say(progress, "  " + training_law(sc.gains, surrogate, schedule)["text"])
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
    gains_tuned = space.concrete(theta_best, sc.gains)
    gains_final = space.concrete(theta, sc.gains)

    # -- the gradient-free baseline at the same number of rollouts -----------------------------
    base_info, gains_baseline = None, None
    if baseline.method == "cma":
        t2 = time.perf_counter()

        def candidate(x):  # the true controller on the training batch
            v, fail, _ = score(x, train_idx, scales_j)
            return objective_of(v, fail), int((fail >= 0).sum())

        # the tuner's rollouts (or baseline.rollouts), the paper's score included; its pick is the
        # tuner's rule: fewest failures first (the paper's gains on a tie)
        base_info, x = cma_baseline(
            candidate, theta0, start=(J_paper_train, evals["train_failed"][0]), n_train=n_train,
            rollouts=baseline.rollouts or rollouts, sigma=baseline.sigma, seed=seed,
            selection=selection,
        )  # fmt: skip
        gains_baseline = space.concrete(np.asarray(x, dtype), sc.gains)
        timings["baseline"] = time.perf_counter() - t2

    # -- validation on samples the tuner never saw ---------------------------------------------
    t3 = time.perf_counter()
    sets = {"paper": sc.gains, "tuned": gains_tuned, "final": gains_final}
    if gains_baseline is not None:
        sets["baseline"] = gains_baseline
    validation, paired = held_out(
        sc, sets, sampler=sampler, key=key, n_val=n_val, obj=judge, scales=scales,
        metrics=metrics, devices=devices, seed=seed,
    )  # fmt: skip
    timings["validation"] = time.perf_counter() - t3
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
