"""Batched rollouts: ``vmap`` over Monte-Carlo samples, sharded over every local device.

Sample i is drawn from ``fold_in(key, i)``, so it depends on nothing but the key and its index: the
same whether it runs alone, in a batch of any size, in any chunk or on any device. ``sample`` is the
one per-sample path (key → inputs → scenario, with the sample's own sensor-noise stream) that every
batched entry point goes through: Monte Carlo, comparison, and through the limit state
(``jaxsmc.sim.limit_state``) sensitivity, worst case and tuning.

A sampler is a ``Dispersion`` or a ``FunctionSampler`` (``jaxsmc.sim.dispersion``); the entry
points here take a plain function ``fn(key, sc) -> sc`` too and wrap it (``as_sampler``).
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxsmc.pytree import state_dtype
from jaxsmc.sim.dispersion import Dispersion, as_sampler
from jaxsmc.sim.rollout import rollout
from jaxsmc.sim.scenario import Scenario

__all__ = [
    "sample",
    "sample_unit",
    "sample_values",
    "draw",
    "replay",
    "metrics_difference",
    "batch_rollout",
    "chunked_rollout",
    "run_batch",
    "run_blocks",
    "block_program",
    "block_size",
    "count_blocks",
    "lanes_computed",
]

_NOISE_STREAM = 0x5E15E


def sample_unit(sc: Scenario, dispersion: Dispersion, key, index):
    """The unit coordinates u (d,) of sample ``index`` of a ``Dispersion``."""
    return dispersion.unit(jax.random.fold_in(key, index), state_dtype(sc.x0))


def sample_values(sc: Scenario, dispersion: Dispersion, key, index):
    """The named input values (d,) of sample ``index`` of a ``Dispersion``."""
    return dispersion.values(sample_unit(sc, dispersion, key, index))


def sample(sc: Scenario, sampler, key, index, values=None):
    """Sample ``index`` around the nominal ``sc``: (scenario, inputs).

    ``sampler`` is a ``Dispersion`` (inputs: its named values; ``values`` may replace the drawn
    ones, so sensitivity and worst-case search differentiate through this same path) or a
    ``FunctionSampler`` or plain function ``sampler(key, sc) -> sc`` (inputs: the sampled plant
    parameters and initial state). Each sample's sensor noise gets its own stream, independent of
    the draws of its inputs.
    """
    sampler = as_sampler(sampler)
    k = jax.random.fold_in(key, index)
    if isinstance(sampler, Dispersion):
        v = sample_values(sc, sampler, key, index) if values is None else values
        s = sampler.apply(sc, v)
        inputs = {name: v[i] for i, name in enumerate(sampler.names)}
    else:
        s = sampler(k, sc)
        inputs = {"params": s.params, "x0": s.x0}
    s = s.replace(noise_key=jax.random.key_data(jax.random.fold_in(k, _NOISE_STREAM)))
    return s, inputs


def draw(sc: Scenario, sampler, key, index) -> Scenario:
    """The scenario of sample ``index``: its inputs and sensor noise, bit for bit. ``js.simulate``
    of it is a program of its own, whose metrics differ from the study's by rounding (``replay``
    gives the study's)."""
    return sample(sc, sampler, key, index)[0]


def replay(sc: Scenario, sampler, key, index: int, log_every=1, metrics=None, devices=None):
    """Sample ``index`` of a study of ``sc``: a logged ``Trajectory`` whose ``metrics`` and
    ``fail_step`` are the study's, bit for bit (on the study's platform: a CPU's blocks and an
    accelerator's are other programs).

    They come from ``run_batch`` of that one index: the study's compiled block program, the
    sample in its own lane (XLA rounds some lanes otherwise), so this costs one block
    (``block_size`` samples per device) like a chunk of the study. The logged rows come from
    ``js.simulate`` of the drawn scenario, a program of its own: a chattering law amplifies its
    one-ulp differences, so its metrics (``log_metrics``; ``metrics_difference`` measures them)
    differ from the study's, 2.8e-2 relative on the arm's SMC in float32, and near a bound its
    failure step (``log_fail_step``) may too. ``metrics``: the study's metric set (None: the
    scenario's own).
    """
    from jaxsmc.sim.rollout import simulate

    sampler = as_sampler(sampler)
    tr = simulate(draw(sc, sampler, key, index), log_every=log_every, metrics=metrics)
    res, _ = run_batch(sc, sampler, key, np.asarray([index]), metrics=metrics, devices=devices)
    study = {k: np.asarray(v[0]) for k, v in res.metrics.items()}
    return dataclasses.replace(
        tr,
        metrics=study,
        fail_step=int(res.fail_step[0]),
        log_metrics=tr.metrics,
        log_fail_step=tr.fail_step,
    )


def metrics_difference(a: dict, b: dict) -> float:
    """The largest relative difference |x − y| / max(|x|, |y|) between two metric dicts, over
    every metric and component: 0 where the two are equal (both NaN, or the same infinity
    included), inf where only one is finite or NaN."""
    worst = 0.0
    for k in a:
        x = np.asarray(a[k], np.float64)
        y = np.asarray(b[k], np.float64)
        same = (x == y) | (np.isnan(x) & np.isnan(y))
        finite = np.isfinite(x) & np.isfinite(y)
        den = np.where(finite & ~same, np.maximum(np.abs(x), np.abs(y)), 1.0)
        with np.errstate(invalid="ignore"):  # inf - inf, masked out below
            gap = np.abs(x - y) / den
        rel = np.where(same, 0.0, np.where(finite, gap, np.inf))
        worst = max(worst, float(np.max(rel, initial=0.0)))
    return worst


def _one(sc, sampler, key, index, metrics, log_every):
    s, inputs = sample(sc, sampler, key, index)
    return rollout(s, metrics=metrics, log_every=log_every), inputs


@partial(jax.jit, static_argnames=("sampler", "metrics", "log_every"))
def batch_rollout(sc, sampler, key, indices, metrics=None, log_every=None):
    """Rollouts of samples ``indices`` (int array) -> (batched RolloutResult, sampled inputs)."""
    return jax.vmap(lambda i: _one(sc, sampler, key, i, metrics, log_every))(indices)


@partial(jax.jit, static_argnames=("sampler", "metrics", "log_every"))
def chunked_rollout(sc, sampler, key, indices, metrics=None, log_every=None):
    """``batch_rollout`` of the rows of ``indices`` (C, B), one after the other in one program
    (``lax.map``); results flattened to C·B samples in row order. Each row runs the code of one
    ``batch_rollout`` block, so sample i's result is bit-identical to its block's."""
    out = jax.lax.map(
        lambda row: jax.vmap(lambda i: _one(sc, sampler, key, i, metrics, log_every))(row), indices
    )
    return jax.tree_util.tree_map(lambda a: a.reshape((-1,) + a.shape[2:]), out)


#: Consecutive aligned blocks that ``run_batch`` runs as one call of ``chunked_rollout`` on a CPU
#: (when all of them are asked for): fewer dispatches and host round trips per sample, the same
#: per-block code (docs/performance.md, "Performance II": +3-7 % sample-steps per CPU-second).
CHUNKS = 4

#: Samples per device in one call of the compiled batch on a CPU. Every batch runs as whole blocks
#: of this shape, so sample i meets the same compiled code at any batch size or device count: XLA's
#: fusion (and with it FMA contraction and rounding) depends on the array shape, and a chattering
#: closed loop amplifies a one-ulp difference into a visibly different trajectory. 256 keeps a
#: block's working set in a core's L2 cache (measurements: docs/performance.md, "Block size").
BLOCK = 256
#: The same on an accelerator, which needs wide batches to fill its cores.
BLOCK_ACCELERATOR = 65536


def block_size(device) -> int:
    """Samples per device and call of ``run_batch`` on ``device``'s platform."""
    return BLOCK if device.platform == "cpu" else BLOCK_ACCELERATOR


def run_batch(sc, sampler, key, indices, metrics=None, log_every=None, devices=None):
    """``batch_rollout`` sharded over ``devices`` (default: all local ones); host NumPy results.

    The samples run in blocks aligned on the sample index (see ``run_blocks``), so the result of
    sample i is bit-identical whatever the batch size, chunking or number of devices (of one
    platform).
    """

    core = sc.core()
    sampler = as_sampler(sampler)

    def call(idx):
        return batch_rollout(core, sampler, key, idx, metrics=metrics, log_every=log_every)

    def chunk_call(idx):
        return chunked_rollout(core, sampler, key, idx, metrics=metrics, log_every=log_every)

    return run_blocks(call, indices, devices, chunk_call=chunk_call)


def block_program(sc, sampler, key, metrics=None, log_every=None, devices=None):
    """The program of one aligned block on the first of ``devices``, lowered (traced, not
    compiled): what ``run_batch`` calls there with the same arguments, so that the call after
    it reuses this trace and lowering. Its ``as_text()`` is the computation itself (plant, law,
    metrics, sampler, every constant they hold); ``out_info`` the per-lane output shapes."""
    from jax.sharding import SingleDeviceSharding

    sampler = as_sampler(sampler)
    devices, _ = _layout(devices)
    lanes = jax.ShapeDtypeStruct(
        (block_size(devices[0]),), jnp.int32, sharding=SingleDeviceSharding(devices[0])
    )
    return batch_rollout.lower(sc.core(), sampler, key, lanes, metrics=metrics, log_every=log_every)


def _layout(devices):
    """(devices as a list, lanes of one aligned block over all of them)."""
    devices = list(devices if devices is not None else jax.local_devices())
    return devices, block_size(devices[0]) * len(devices)


def count_blocks(indices, devices=None) -> int:
    """How many aligned blocks ``run_blocks`` runs for ``indices`` on ``devices``: each is one
    sweep of the steps on every device, one after another (``sim.progress.steps_done``)."""
    _, block = _layout(devices)
    return len(np.unique(np.asarray(indices, dtype=np.int64) // block))


def lanes_computed(indices, devices=None) -> int:
    """How many samples ``run_blocks`` computes for ``indices``: its whole aligned blocks."""
    return count_blocks(indices, devices) * _layout(devices)[1]


def run_blocks(call, indices, devices=None, chunk_call=None, chunks=None):
    """``call(block)`` over the aligned blocks that hold ``indices``; host results in their order.

    Block b is the samples ``b·B … b·B + B − 1`` (B = ``block_size`` × devices), each block's index
    array placed (sharded) on ``devices``. Sample i therefore always sits in lane i mod B of the
    same compiled program: XLA's code differs between lanes (the last lanes of a block run a
    vector-remainder path), so a sample placed in another lane, as an unaligned chunk would place
    it, rounds differently. Samples of a block that were not asked for are computed and dropped.

    ``call`` is ``batch_rollout`` with everything but the indices bound, or its compiled form.
    ``chunk_call`` (optional) is the same for ``chunked_rollout``: every run of ``chunks``
    (default ``CHUNKS`` on a CPU, 1 elsewhere) consecutive blocks that are all asked for and start
    at a multiple of ``chunks`` then goes in one call, its (chunks, B) lanes sharded along B, so
    each block still meets the same per-block code.
    """
    devices, block = _layout(devices)
    indices = np.asarray(indices, dtype=np.int64)
    if indices.ndim != 1 or indices.shape[0] == 0:
        raise ValueError(f"indices must be a non-empty 1-D array, got shape {indices.shape}")
    if len(devices) > 1:
        mesh = Mesh(np.array(devices), ("batch",))
        place = NamedSharding(mesh, PartitionSpec("batch"))
        place2 = NamedSharding(mesh, PartitionSpec(None, "batch"))
    else:
        place = place2 = devices[0]
    if chunks is None:
        chunks = CHUNKS if devices[0].platform == "cpu" else 1
    blocks, where = np.unique(indices // block, return_inverse=True)
    needed = set(blocks.tolist())
    parts = []
    i = 0
    while i < len(blocks):
        b = int(blocks[i])
        if (
            chunk_call is not None
            and chunks > 1
            and b % chunks == 0
            and all(b + j in needed for j in range(chunks))
        ):
            lanes = np.arange(b * block, (b + chunks) * block, dtype=np.int32)
            parts.append(
                chunk_call(jax.device_put(jnp.asarray(lanes.reshape(chunks, block)), place2))
            )
            i += chunks
            continue
        lanes = np.arange(b * block, (b + 1) * block, dtype=np.int32)
        parts.append(call(jax.device_put(jnp.asarray(lanes), place)))
        i += 1
    host = [jax.tree_util.tree_map(np.asarray, part) for part in parts]
    merged = jax.tree_util.tree_map(lambda *a: np.concatenate(a), *host)
    rows = where * block + indices % block
    return jax.tree_util.tree_map(lambda a: a[rows], merged)
