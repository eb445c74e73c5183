"""Monte-Carlo studies: ``monte_carlo(scenario, n, seed)`` and the ``MonteCarloResult`` it returns.

Samples run in chunks of a fixed size (the last one padded, so one compiled program serves every
chunk). With ``out=DIR`` each finished chunk is written atomically to ``DIR/chunks/`` beside a
manifest that fingerprints the study; ``resume=True`` skips the chunks already there, so an
interrupted run ends with exactly the result of an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
from pathlib import Path

import jax
import numpy as np

from jaxsmc import __version__
from jaxsmc.sim.batch import run_batch
from jaxsmc.sim.scenario import Scenario
from jaxsmc.stats import describe, wilson_interval

__all__ = ["monte_carlo", "MonteCarloResult", "ResultsFolderError"]

MANIFEST = "manifest.json"
FORMAT = "jaxsmc-montecarlo/1"


class ResultsFolderError(ValueError):
    """A results folder that is foreign, corrupted or belongs to another study."""


def _flatten(tree, prefix="") -> dict:
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        name = prefix + "".join(
            f".{k.name}"
            if hasattr(k, "name")
            else f".{k.key}"
            if hasattr(k, "key")
            else f"[{k.idx}]"
            for k in path
        ).lstrip(".")
        flat[name] = np.asarray(leaf)
    return flat


@dataclasses.dataclass
class MonteCarloResult:
    """Per-sample results of a Monte-Carlo study.

    ``metrics[name]``: (n, ...) arrays; ``inputs[name]``: the sampled plant parameters and initial
    state, flattened to dotted names; ``fail_step`` (n,): −1 or the step where the sample diverged;
    ``success`` (n,): the scenario's criterion, False for a diverged sample.
    """

    scenario: str
    controller: str
    n: int
    seed: int
    metrics: dict
    inputs: dict
    fail_step: np.ndarray
    success: np.ndarray
    success_text: str = ""
    error_names: tuple = ()

    @property
    def failed(self) -> np.ndarray:
        return self.fail_step >= 0

    @property
    def params(self) -> dict:
        return self.inputs

    def total(self, metric: str) -> np.ndarray:
        """Per-sample ``metric`` summed over its components (error axes), shape (n,)."""
        if metric not in self.metrics:
            raise ValueError(f"unknown metric {metric!r}; metrics are {sorted(self.metrics)}")
        return np.asarray(self.metrics[metric], dtype=np.float64).reshape(self.n, -1).sum(axis=1)

    def summary(self) -> dict:
        """Statistics of every metric over the samples that did not diverge, plus the success rate.

        A diverged sample is counted (``n_failed``) and excluded from the metric statistics, whose
        values therefore stay finite.
        """
        ok = ~self.failed
        k = int(self.success.sum())
        lo, hi = wilson_interval(k, self.n)
        out = {
            "scenario": self.scenario,
            "controller": self.controller,
            "n": self.n,
            "seed": self.seed,
            "n_failed": int(self.failed.sum()),
            "success": {
                "count": k,
                "rate": k / self.n,
                "wilson95": [lo, hi],
                "criterion": self.success_text,
            },
            "metrics": {},
        }
        for name, values in self.metrics.items():
            v = values[ok]
            if v.ndim == 1:
                out["metrics"][name] = describe(v)
            else:
                cols = v.reshape(v.shape[0], -1)
                labels = self._labels(cols.shape[1])
                out["metrics"][name] = {lab: describe(cols[:, j]) for j, lab in enumerate(labels)}
        return out

    def _labels(self, m):
        return list(self.error_names) if len(self.error_names) == m else [str(j) for j in range(m)]

    # -- persistence --------------------------------------------------------------------------
    def save(self, path) -> Path:
        path = Path(path)
        meta = {
            "format": FORMAT,
            "scenario": self.scenario,
            "controller": self.controller,
            "n": self.n,
            "seed": self.seed,
            "success_text": self.success_text,
            "error_names": list(self.error_names),
        }
        arrays = {f"metrics/{k}": v for k, v in self.metrics.items()}
        arrays |= {f"inputs/{k}": v for k, v in self.inputs.items()}
        tmp = path.with_name(path.name + ".tmp")
        with open(tmp, "wb") as f:
            np.savez(
                f,
                __meta__=np.array(json.dumps(meta)),
                fail_step=self.fail_step,
                success=self.success,
                **arrays,
            )
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path) -> MonteCarloResult:
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["__meta__"]))
                if meta.get("format") != FORMAT:
                    raise ResultsFolderError(f"{path} is not a jaxsmc Monte-Carlo result")
                metrics = {k[8:]: z[k] for k in z.files if k.startswith("metrics/")}
                inputs = {k[7:]: z[k] for k in z.files if k.startswith("inputs/")}
                return cls(
                    meta["scenario"],
                    meta["controller"],
                    meta["n"],
                    meta["seed"],
                    metrics,
                    inputs,
                    z["fail_step"],
                    z["success"],
                    meta["success_text"],
                    tuple(meta["error_names"]),
                )
        except (OSError, KeyError, ValueError) as err:
            if isinstance(err, ResultsFolderError):
                raise
            raise ResultsFolderError(f"cannot read Monte-Carlo result {path}: {err}") from err


def fingerprint(sc: Scenario, sampler, n: int, seed: int, chunk_size: int, metrics) -> str:
    """A hash of everything that determines the per-sample results (not of function addresses)."""
    h = hashlib.sha256()
    parts = [
        __version__,
        jax.__version__,
        sc.name,
        sc.plant.name,
        sc.controller.name,
        sc.task,
        sc.integrator,
        repr(sc.dt),
        repr(sc.t_final),
        repr(sc.control_dt),
        _sampler_id(sampler),
        n,
        seed,
        chunk_size,
        [repr(m) for m in (sc.metric_set if metrics is None else metrics)],
    ]
    h.update(json.dumps(parts, default=str).encode())
    leaves = (sc.params, sc.model, sc.gains, sc.ref_params, sc.x0, sc.sensor_noise)
    for path, leaf in jax.tree_util.tree_flatten_with_path(leaves)[0]:
        a = np.asarray(leaf)
        h.update(jax.tree_util.keystr(path).encode() + str(a.dtype).encode() + a.tobytes())
    return h.hexdigest()


def _qualname(fn) -> str:
    return f"{getattr(fn, '__module__', '?')}.{getattr(fn, '__qualname__', type(fn).__name__)}"


def _sampler_id(sampler) -> str:
    """A process-independent description of a sampler (no object addresses)."""
    if hasattr(sampler, "entries"):
        entries = [dataclasses.asdict(e) for e in sampler.entries]
        return json.dumps(
            [entries, sampler.correlation, _qualname(sampler.finish) if sampler.finish else None],
            default=str,
        )
    return _qualname(sampler)


def _progress(total, enabled, desc):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, unit="sample", file=sys.stderr)


def monte_carlo(
    scenario,
    n: int,
    seed: int = 0,
    *,
    sampler=None,
    chunk_size: int | None = None,
    out=None,
    resume: bool = False,
    progress: bool | None = None,
    metrics=None,
    devices=None,
) -> MonteCarloResult:
    """Run ``n`` dispersed samples of ``scenario`` (a Scenario or a registered name).

    ``sampler`` defaults to the scenario's registered dispersions. Results depend only on
    (scenario, sampler, seed) per sample: not on ``chunk_size``, ``devices`` or interruptions.

    Several machines: start one process per machine with ``jax.distributed.initialize(...)``
    and call ``monte_carlo`` with the same arguments and a shared ``out`` folder. Process p runs
    the chunks c with c mod P = p, all processes wait at a barrier, then every process merges
    all chunks in index order, so each holds the full result, identical to a one-process run.
    """
    from jaxsmc import scenarios

    sc = scenarios.get(scenario) if isinstance(scenario, str) else scenario
    if not isinstance(sc, Scenario):
        raise ValueError(
            f"scenario must be a Scenario or a registered name, got {type(scenario).__name__}"
        )
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n (number of samples) must be a positive integer, got {n!r}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    sc.validate()
    sampler = sampler if sampler is not None else scenarios.sampler(sc.name)
    chunk_size = int(min(n, chunk_size or 1024))
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size!r}")
    key = jax.random.key(seed)
    n_chunks = -(-n // chunk_size)
    n_proc, proc = jax.process_count(), jax.process_index()
    if n_proc > 1 and out is None:
        raise ValueError("a multi-process run needs out=DIR on a filesystem every process shares")
    fp = fingerprint(sc, sampler, n, seed, chunk_size, metrics)
    folder = None
    if out is not None:
        if proc == 0:
            folder = _prepare_folder(out, fp, n, seed, chunk_size, n_chunks, resume)
        if n_proc > 1:
            from jax.experimental import multihost_utils

            # Process 0 creates (or checks) the folder; the others then join it.
            multihost_utils.sync_global_devices(f"jaxsmc-prepare-{fp[:16]}")
            if proc != 0:
                folder = _prepare_folder(out, fp, n, seed, chunk_size, n_chunks, resume=True)
    progress = (sys.stderr.isatty() if progress is None else progress) and proc == 0
    bar = _progress(n, progress, f"{sc.name}/{sc.controller.name}")
    chunks = []
    for c in range(n_chunks):
        idx = np.arange(c * chunk_size, min((c + 1) * chunk_size, n))
        path = folder / "chunks" / f"chunk_{c:06d}.npz" if folder is not None else None
        if c % n_proc != proc:
            chunks.append(None)  # another process's share; read after the barrier
        elif path is not None and path.exists():
            chunks.append(_read_chunk(path, len(idx)))
        else:
            # Pad to the chunk size so every chunk reuses one compiled program.
            padded = np.concatenate([idx, np.full(chunk_size - len(idx), idx[-1])])
            res, inputs = run_batch(sc, sampler, key, padded, metrics=metrics, devices=devices)
            data = {"fail_step": res.fail_step}
            data |= {f"metrics/{k}": v for k, v in res.metrics.items()}
            data |= {f"inputs/{k}": v for k, v in _flatten(inputs).items()}
            data = {k: np.asarray(v)[: len(idx)] for k, v in data.items()}
            if path is not None:
                _write_atomic(path, data)
            chunks.append(data)
        if bar is not None:
            bar.update(len(idx))
    if bar is not None:
        bar.close()
    if n_proc > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(f"jaxsmc-merge-{fp[:16]}")
        chunks = [
            ch
            if ch is not None
            else _read_chunk(
                folder / "chunks" / f"chunk_{c:06d}.npz", min(chunk_size, n - c * chunk_size)
            )
            for c, ch in enumerate(chunks)
        ]
    merged = {k: np.concatenate([ch[k] for ch in chunks]) for k in chunks[0]}
    metrics_out = {k[8:]: v for k, v in merged.items() if k.startswith("metrics/")}
    inputs_out = {k[7:]: v for k, v in merged.items() if k.startswith("inputs/")}
    fail_step = merged["fail_step"]
    ok = fail_step < 0
    success = ok & np.asarray(sc.success(metrics_out), dtype=bool) if sc.success else ok
    result = MonteCarloResult(
        sc.name,
        sc.controller.name,
        int(n),
        int(seed),
        metrics_out,
        inputs_out,
        fail_step,
        success,
        sc.success_text,
        tuple(sc.plant.error_names),
    )
    if folder is not None and proc == 0:
        result.save(folder / "result.npz")
    return result


def _write_atomic(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _read_chunk(path: Path, expected: int) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except (OSError, ValueError) as err:
        raise ResultsFolderError(f"corrupted chunk {path}: {err}; delete it to recompute") from err
    if data.get("fail_step", np.empty(0)).shape != (expected,):
        raise ResultsFolderError(f"corrupted chunk {path}: wrong number of samples")
    return data


def _prepare_folder(out, fp, n, seed, chunk_size, n_chunks, resume) -> Path:
    folder = Path(out)
    manifest = folder / MANIFEST
    want = {
        "format": FORMAT,
        "fingerprint": fp,
        "n": n,
        "seed": seed,
        "chunk_size": chunk_size,
        "n_chunks": n_chunks,
    }
    if manifest.exists():
        try:
            have = json.loads(manifest.read_text())
        except (OSError, ValueError) as err:
            raise ResultsFolderError(f"{manifest} is corrupted ({err}); use another --out") from err
        if have.get("format") != FORMAT:
            raise ResultsFolderError(
                f"{folder} is not a jaxsmc Monte-Carlo folder; use another --out"
            )
        if not resume:
            raise ResultsFolderError(
                f"{folder} already holds a Monte-Carlo run; pass --resume to continue it or choose "
                "another --out"
            )
        if have != want:
            diff = sorted(k for k in want if have.get(k) != want[k])
            raise ResultsFolderError(
                f"{folder} holds a different study (differs in: {', '.join(diff)}); "
                "cannot resume it"
            )
    else:
        if folder.exists() and any(folder.iterdir()):
            raise ResultsFolderError(
                f"{folder} exists, is not empty and is not a jaxsmc results folder; "
                "use another --out"
            )
        (folder / "chunks").mkdir(parents=True, exist_ok=True)
        tmp = manifest.with_name(MANIFEST + ".tmp")
        tmp.write_text(json.dumps(want, indent=2))
        os.replace(tmp, manifest)
    (folder / "chunks").mkdir(exist_ok=True)
    return folder
