"""The reentry loop of the benchmark (paper C, ``rlv-case1`` with the ``tvhosm`` cascade): its
NumPy and Numba references agree with jaxsmc, and one that drops a physical term does not.

Benchmarks, not timed tests: nothing here asserts a speed.
"""

import dataclasses

import numpy as np
import pytest

from benchmarks import harness
from benchmarks import reference_reentry as ref

pytestmark = pytest.mark.slow  # the long tier: end-to-end (make test-long)

LOOP = harness.LOOPS["reentry"]


def test_reentry_check_covers_dispersed_samples_and_guidance_updates():
    """The check runs 8 dispersed samples (ΔI, ΔD, entry state, aerodynamics, atmosphere)
    without the sensor noise, over a horizon with two guidance updates after the first."""
    sc, sampler = LOOP.build(LOOP.check_t)
    batch = harness.draw_batch(sc, sampler, 8)
    assert batch.sensor_noise is None and batch.controller.name == "tvhosm"
    assert batch.dt == LOOP.dt == 5e-4 and batch.steps_per_control == 1
    p = batch.params
    for leaf in (p.dI[:, 1, 1], p.dist_amp[:, 0], p.dist_amp[:, 2], p.CLa, p.rho0, batch.x0[:, 0]):
        assert len(np.unique(np.asarray(leaf))) == 8
    prob = ref.problem(batch)
    assert prob.kg == 200 and (prob.n_steps - 1) // prob.kg >= 2


def test_reentry_references_agree_with_jaxsmc():
    res = harness.check(LOOP)
    for impl in harness.REF_IMPLS:
        if "skipped" in res[impl]:
            continue
        c = res[impl]
        assert c["ok"] and c["samples"] == 8, (impl, c)
        assert c["rtol"] == (harness.FLOAT32_TOL if impl.endswith("float32") else 1e-8), c


def _drop_inertia_error(prob):
    jt = np.broadcast_to(prob.m["J"], prob.p["Jt"].shape).copy()
    return dataclasses.replace(prob, p={**prob.p, "Jt": jt, "Jti": ref._inv(jt)})


def _drop_earth_rotation(prob):
    return dataclasses.replace(prob, p={**prob.p, "Omega": np.zeros_like(prob.p["Omega"])})


@pytest.mark.parametrize("term", ["disturbance", "inertia error", "earth rotation"])
def test_check_catches_a_reference_without_a_physical_term(monkeypatch, term):
    """ΔD (eq. 47), ΔI (the plant's J + ΔJ) or Ω dropped: the float64 check fails (the ΔI drop
    moves the metrics by ~3e-7 relative over the check's 0.25 s, 30× the tolerance)."""
    if term == "disturbance":
        monkeypatch.setattr(ref, "_disturbance", lambda t, p: np.zeros_like(p["dist_amp"]))
    else:
        real = ref.problem
        drop = _drop_inertia_error if term == "inertia error" else _drop_earth_rotation
        monkeypatch.setattr(ref, "problem", lambda batch: drop(real(batch)))
    res = harness.check(LOOP, impls=("numpy_vectorized",))
    assert not res["numpy_vectorized"]["ok"], res
