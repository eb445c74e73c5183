"""The bit-identity digests: named runs of the paper scenarios, their sha256, and the versions
they were recorded with (tests/data/digests.json, written by ``make digests``).

A digest holds for the jax/jaxlib it was recorded with, on this machine kind (x86 CPU, float32):
XLA's fusion decisions move last bits between releases. When the installed versions differ the
tests that compare digests skip, naming both; regenerate on the commit *before* a change (the
digests are of the code as it was), then make the change and run the tests.
"""

from __future__ import annotations

import hashlib
import json
import platform
from pathlib import Path

import jax.numpy as jnp
import numpy as np

FILE = Path(__file__).parent / "data" / "digests.json"
#: what the digests depend on: another value of any of them, another digest
KEYS = ("jax", "jaxlib", "numpy", "machine")
LV, ARM = "lv-multi-fault", "flexarm-tracking"


def digest(tr) -> str:
    """sha256 (first 20 hex digits) of u_cmd, u, x, metrics and signals of a Trajectory."""
    h = hashlib.sha256()
    for a in (
        tr.u_cmd,
        tr.u,
        tr.x,
        *[tr.metrics[k] for k in sorted(tr.metrics)],
        *[tr.signals[k] for k in sorted(tr.signals)],
    ):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:20]


def scenario(key: str):
    """The scenario of a digest's name: ``NAME/LAW`` (0.4 s; the launch vehicle from its default
    x0 plus body rates (1e-3, −2e-3, 1.5e-3) rad/s) or ``NAME/LAW@T`` (T seconds, as registered)."""
    import jaxsmc as js

    run, _, t = key.partition("@")
    name, law = run.split("/")
    if t:
        return js.scenarios.get(name, controller=law, t_final=float(t))
    sc = js.scenarios.get(name, controller=law, t_final=0.4)
    if name == LV:
        sc = sc.replace(x0=jnp.asarray(sc.x0).at[3:6].add(jnp.asarray((1e-3, -2e-3, 1.5e-3))))
    return sc


#: the recorded runs: the explicit default laws (0.4 s) and the long runs with the 20 s faults
RUNS = (
    f"{LV}/smc",
    f"{LV}/smc-bl",
    f"{LV}/sta",
    f"{ARM}/asmc",
    f"{LV}/adaptive-sta@22",
    f"{ARM}/sosmc@10",
    f"{ARM}/asosmc@10",
)


def installed() -> dict:
    from jaxsmc import versions

    v = versions()
    return {k: v[k] for k in KEYS[:-1]} | {"machine": platform.machine()}


def recorded() -> dict:
    return json.loads(FILE.read_text())


def mismatch() -> str | None:
    """Why the recorded digests do not apply to this install (None: they do)."""
    rec, have = recorded()["versions"], installed()
    diff = [
        f"{k} {rec.get(k)} recorded, {have[k]} installed" for k in KEYS if rec.get(k) != have[k]
    ]
    if diff:
        return (
            "the bit-identity digests hold for the versions they were recorded with ("
            + "; ".join(diff)
            + "): `make digests` on the commit before a change records them for this install"
        )
    return None
