"""The nominal reentry trajectory of paper C (sec. 3.1), shipped as package data.

``data/rlv_nominal.json`` beside this module holds the offline maximum-cross-range solution of
paper C's problem (entry h = 260 000 ft, V = 24 061 ft/s, γ = −1.064°, χ = 0; TAEM h = 80 000 ft,
V = 2 500 ft/s, γ = −5°; Q̇ ≤ 200 BTU/ft²/s, q ≤ 280 lbf/ft², n ≤ 2.5; rotating Earth), computed by
Hermite–Simpson collocation with CasADi + IPOPT in ``studies/rlv_trajectory.py
--write-package-data``. This module reads it with NumPy only (CasADi is not needed at run time).

Conventions (those of ``jaxsmc.systems.reentry.plant.translational``): x = (h ft, θ longitude rad,
φ latitude rad, V ft/s, γ rad, χ heading from north rad), u = (α rad, σ rad), β = 0; σ > 0 turns
right. Time starts at 0 at the entry point.

    from jaxsmc.systems.reentry import trajectory as rt
    nom = rt.load()                 # Nominal pytree: t (n,), x (n, 6), u (n, 2), xdot (n, 6)
    x, u = nom.at(100.0)            # jittable, linear interpolation, clamped at the ends
    xdot, udot = nom.rate(100.0)    # the model's ẋ interpolated; u̇ of the piecewise-linear u
    rt.metadata()["path_max"]       # problem, method, nodes, solver status, path maxima, ...
"""

from __future__ import annotations

import functools
import json
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np

from jaxsmc.pytree import pytree_dataclass

__all__ = [
    "DATA_PATH",
    "STATE_NAMES",
    "CONTROL_NAMES",
    "Nominal",
    "NominalDataError",
    "load",
    "final_time",
    "metadata",
]

DATA_PATH = Path(__file__).with_name("data") / "rlv_nominal.json"
STATE_NAMES = ("h", "theta", "phi", "V", "gamma", "chi")
CONTROL_NAMES = ("alpha", "sigma")
FORMAT = "jaxsmc.rlv_nominal/1"
_REGENERATE = (
    "regenerate it with `python studies/rlv_trajectory.py --write-package-data` (needs casadi)"
)


class NominalDataError(ValueError):
    """The nominal-trajectory data file is missing or malformed."""


def _interp(t, tp, fp):
    """``jnp.interp`` of every column of fp (n, k) at t (any shape) -> t.shape + (k,)."""
    t = jnp.asarray(t, dtype=tp.dtype)
    return jnp.stack([jnp.interp(t, tp, fp[:, j]) for j in range(fp.shape[1])], axis=-1)


@pytree_dataclass
class Nominal:
    """The nominal trajectory at its collocation points: ``t`` (n,) s, ``x`` (n, 6),
    ``u`` (n, 2), ``xdot`` (n, 6) = f(x, u) of the collocation model at those points."""

    t: Any
    x: Any
    u: Any
    xdot: Any

    @property
    def t_final(self):
        return self.t[-1]

    def at(self, t):
        """(x(t), u(t)) by linear interpolation per component, clamped at the ends (jittable;
        t of any shape gives t.shape + (6,) and t.shape + (2,))."""
        return _interp(t, self.t, self.x), _interp(t, self.t, self.u)

    def rate(self, t):
        """(ẋ(t), u̇(t)): the model's state derivative interpolated linearly, and the slope of the
        piecewise-linear u of :meth:`at` (the segment's slope; 0 outside [0, t_final])."""
        xdot = _interp(t, self.t, self.xdot)
        t = jnp.asarray(t, dtype=self.t.dtype)
        n = self.t.shape[0]
        i = jnp.clip(jnp.searchsorted(self.t, t, side="right") - 1, 0, n - 2)
        slope = (self.u[i + 1] - self.u[i]) / (self.t[i + 1] - self.t[i])[..., None]
        inside = ((t >= self.t[0]) & (t <= self.t[-1]))[..., None]
        return xdot, jnp.where(inside, slope, 0.0)


@functools.lru_cache(maxsize=4)
def _read(path: str) -> dict:
    p = Path(path)
    if not p.is_file():
        raise NominalDataError(f"nominal reentry trajectory {p} not found; {_REGENERATE}")
    try:
        rec = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise NominalDataError(f"{p} is not valid JSON ({exc}); {_REGENERATE}") from exc
    if not isinstance(rec, dict) or rec.get("format") != FORMAT:
        raise NominalDataError(f"{p} is not a {FORMAT} record; {_REGENERATE}")
    missing = [k for k in ("t", "x", "u", "xdot") if k not in rec]
    if missing:
        raise NominalDataError(f"{p} lacks {missing}; {_REGENERATE}")
    try:
        arr = {k: np.asarray(rec[k], dtype=np.float64) for k in ("t", "x", "u", "xdot")}
    except (TypeError, ValueError) as exc:
        raise NominalDataError(f"{p}: arrays are not numeric ({exc}); {_REGENERATE}") from exc
    n = arr["t"].shape[0] if arr["t"].ndim == 1 else -1
    shapes = {"t": (n,), "x": (n, 6), "u": (n, 2), "xdot": (n, 6)}
    for k, shape in shapes.items():
        if n < 2 or arr[k].shape != shape:
            raise NominalDataError(
                f"{p}: {k} has shape {arr[k].shape}, expected {shape} with n ≥ 2; {_REGENERATE}"
            )
        if not np.all(np.isfinite(arr[k])):
            raise NominalDataError(f"{p}: {k} has non-finite values; {_REGENERATE}")
    if not np.all(np.diff(arr["t"]) > 0):
        raise NominalDataError(f"{p}: t is not strictly increasing; {_REGENERATE}")
    meta = {k: v for k, v in rec.items() if k not in arr}
    return {"arrays": arr, "meta": meta}


def load(path: str | Path | None = None) -> Nominal:
    """The shipped nominal (or the record at ``path``) as a :class:`Nominal` of jnp arrays (float64
    where x64 is enabled, float32 otherwise). Raises :class:`NominalDataError` if the file is
    missing or malformed."""
    arr = _read(str(path or DATA_PATH))["arrays"]
    return Nominal(**{k: jnp.asarray(v) for k, v in arr.items()})


def final_time(path: str | Path | None = None) -> float:
    """The nominal's final time (s), read with NumPy only (no JAX computation)."""
    return float(_read(str(path or DATA_PATH))["arrays"]["t"][-1])


def metadata(path: str | Path | None = None) -> dict:
    """The record's metadata: problem, objective, method, nodes, solver status and iterations,
    path-constraint maxima and limits, TAEM errors, units, conventions, generator command."""
    return dict(_read(str(path or DATA_PATH))["meta"])
