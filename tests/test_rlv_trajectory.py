"""Paper C's offline trajectory design (studies/rlv_trajectory.py) and its shipped nominal
(jaxsmc/systems/reentry/data/rlv_nominal.json, read by jaxsmc.systems.reentry.trajectory)."""

import json
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmc.systems.reentry import trajectory as rt

ROOT = Path(__file__).resolve().parents[1]
DEG = np.pi / 180.0

#: Betts, Practical Methods for Optimal Control and Estimation Using Nonlinear Programming, 2nd
#: ed., SIAM 2010, sec. 6.1: J* = 0.59587608 rad = 34.14118°, t_F* = 2008.5881 s.
BETTS_LAT_DEG = 0.59587608 / DEG
BETTS_TF_S = 2008.5881
#: Tolerances at the study's default 101 mesh points (Hermite–Simpson, error O(h⁴)): the change
#: from 51 to 101 points is 3e-6° and 0.007 s, so the 101-point error is about 1e-6° and 5e-4 s
#: (measured: 34.141184°, 2008.5875 s). The tolerances leave ~100× that for other BLAS/IPOPT builds.
TOL_LAT_DEG = 1e-3
TOL_TF_S = 0.05

#: Table 1 of paper C (English units), written out here independently of the study's code.
RHO0, HR, S_REF, MASS, G0 = 0.002378, 1.0 / 4.20168e-5, 2690.0, 6309.0, 32.174
CL, CD = (-0.207, 1.676), (0.0785, -0.3529, 2.04)
HEAT, HEAT_C, HEAT_N, HEAT_M = (1.067, -1.101, 0.6988, -0.1903), 9.289e-9, 0.5, 3.07
TAEM = {"h": 80_000.0, "V": 2_500.0, "gamma": -5.0 * DEG}
LIMITS = {"qdot": 200.0, "qbar": 280.0, "n": 2.5}
#: Open-loop TAEM tolerances (h ft, V ft/s, γ rad): about 10× the measured difference between the
#: collocation end state and an adaptive integration under the interpolated controls with the
#: shipped 101-point mesh (12 ft, 0.8 ft/s, 0.007°), and 1/10 of the guidance's Bryson scales.
OPEN_LOOP_TOL = {"h": 200.0, "V": 10.0, "gamma": 0.1 * DEG}


def _path(x, u):
    """Heating rate (eq. 13), dynamic pressure (14), load factor (15) at rows of x, u."""
    h, v, a = x[:, 0], x[:, 3], u[:, 0]
    rho = RHO0 * np.exp(-h / HR)
    qbar = 0.5 * rho * v**2
    lift = qbar * S_REF * (CL[0] + CL[1] * a)
    drag = qbar * S_REF * (CD[0] + CD[1] * a + CD[2] * a**2)
    poly = HEAT[0] + HEAT[1] * a + HEAT[2] * a**2 + HEAT[3] * a**3
    qdot = poly * HEAT_C * rho**HEAT_N * v**HEAT_M
    return {"qdot": qdot, "qbar": qbar, "n": np.hypot(lift, drag) / (MASS * G0)}


def test_betts_benchmark_reproduced(tmp_path):
    """Betts's maximum-cross-range shuttle reentry, through the study script as a user types it."""
    pytest.importorskip("casadi", reason="casadi not installed (pip install 'jaxsmc[trajectory]')")
    out = tmp_path / "betts"
    cmd = [sys.executable, "studies/rlv_trajectory.py", "--benchmark", "betts", "--out", str(out)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    res = json.loads((out / "results.json").read_text())
    assert res["solver_success"], res["solver_status"]
    assert res["nodes"] == 101
    assert abs(res["final_latitude_deg"] - BETTS_LAT_DEG) <= TOL_LAT_DEG, res
    assert abs(res["final_time_s"] - BETTS_TF_S) <= TOL_TF_S, res
    assert (out / "report.md").is_file() and list(out.glob("*.png"))


def test_shipped_nominal_meets_taem_and_path_constraints():
    meta = rt.metadata()
    assert meta["solver_success"] and meta["solver_status"] == "Solve_Succeeded"
    nom = rt.load()
    t, x, u = (np.asarray(a, dtype=np.float64) for a in (nom.t, nom.x, nom.u))
    assert t[0] == 0.0 and np.all(np.diff(t) > 0)
    # entry state of paper C sec. 3.1
    np.testing.assert_allclose(x[0], [260_000.0, 0.0, 0.0, 24_061.0, -1.064 * DEG, 0.0], atol=1e-6)
    # TAEM interface
    assert abs(x[-1, 0] - TAEM["h"]) < 1.0
    assert abs(x[-1, 3] - TAEM["V"]) < 0.1
    assert abs(x[-1, 4] - TAEM["gamma"]) < 1e-5
    # path constraints at every collocation point (IPOPT's tolerance on the scaled constraint)
    path = _path(x, u)
    for k, lim in LIMITS.items():
        assert path[k].max() <= lim * (1 + 1e-6), (k, path[k].max(), lim)
        np.testing.assert_allclose(path[k].max(), meta["path_max"][_META_KEY[k]], rtol=1e-6)
    # control bounds
    assert np.all(np.abs(u[:, 0]) <= 90.0 * DEG)
    assert np.all((u[:, 1] >= -89.0 * DEG - 1e-9) & (u[:, 1] <= 1.0 * DEG + 1e-9))


_META_KEY = {"qdot": "qdot_btu_ft2_s", "qbar": "qbar_psf", "n": "n_g"}


def _translational():
    """The JAX plant's translational equations, or None if that module is not there yet."""
    try:
        from jaxsmc.systems.reentry import plant as reentry
    except ImportError:
        return None
    if not hasattr(reentry, "translational"):
        return None
    return reentry


def test_open_loop_integration_reaches_taem():
    """Integrate the plant's eqs. (1)-(6) (jaxsmc.systems.reentry.plant.translational, x64) with
    SciPy's adaptive DOP853 under the shipped α(t), σ(t) (Nominal.at): the end state is in the
    TAEM box. An independent check of the collocation: neither the integrator nor the model code
    is the solver's. (Until the JAX plant lands, the study's model evaluated with NumPy stands
    in.)"""
    from scipy.integrate import solve_ivp

    reentry = _translational()
    with jax.enable_x64(True):
        nom = rt.load()
        assert nom.t.dtype == jnp.float64
        if reentry is not None:
            p = reentry.Params()

            @jax.jit
            def rhs_jax(t, x):
                _, u = nom.at(t)
                return jnp.stack(reentry.translational(x, u[0], u[1], p))

            def rhs(t, x):
                return np.asarray(rhs_jax(t, jnp.asarray(x)))

        else:
            sys.path.insert(0, str(ROOT / "studies"))
            import rlv_trajectory as study

            tn, un = np.asarray(nom.t), np.asarray(nom.u)

            def rhs(t, x):
                u = (np.interp(t, tn, un[:, 0]), np.interp(t, tn, un[:, 1]))
                return np.asarray(study.dynamics(x, u, study.PAPER, np_=np))

        tf = float(nom.t_final)
        sol = solve_ivp(rhs, (0.0, tf), np.asarray(nom.x[0]), method="DOP853", rtol=1e-9, atol=1e-9)
        assert sol.success, sol.message
        xe = sol.y[:, -1]
        xn = np.asarray(nom.x[-1])
    assert abs(xe[0] - TAEM["h"]) <= OPEN_LOOP_TOL["h"], xe[0]
    assert abs(xe[3] - TAEM["V"]) <= OPEN_LOOP_TOL["V"], xe[3]
    assert abs(xe[4] - TAEM["gamma"]) <= OPEN_LOOP_TOL["gamma"], xe[4] / DEG
    # and the ground track ends where the collocation says (0.05° ≈ 3 nmi)
    assert np.all(np.abs(xe[1:3] - xn[1:3]) <= 0.05 * DEG)


def test_nominal_interpolation_jit_and_ends():
    nom = rt.load()
    at = jax.jit(nom.at)
    x0, u0 = at(-5.0)
    np.testing.assert_allclose(x0, nom.x[0], rtol=1e-6)
    xf, uf = at(1e5)
    np.testing.assert_allclose(xf, nom.x[-1], rtol=1e-6)
    tm = 0.5 * (nom.t[10] + nom.t[11])
    xm, um = at(tm)
    np.testing.assert_allclose(xm, 0.5 * (nom.x[10] + nom.x[11]), rtol=1e-5)
    xs, us = at(jnp.array([0.0, 100.0, 200.0]))
    assert xs.shape == (3, 6) and us.shape == (3, 2)
    # the rate is the model's ẋ; h' = V sin γ holds at the nodes
    xd, ud = jax.jit(nom.rate)(nom.t[5])
    np.testing.assert_allclose(xd[0], nom.x[5, 3] * np.sin(nom.x[5, 4]), rtol=1e-4)
    assert ud.shape == (2,)


def test_missing_or_corrupt_data_file(tmp_path):
    with pytest.raises(rt.NominalDataError, match="not found"):
        rt.load(tmp_path / "none.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(rt.NominalDataError, match="not valid JSON"):
        rt.load(bad)
    rec = json.loads(rt.DATA_PATH.read_text())
    rec["x"] = rec["x"][:-1]
    short = tmp_path / "short.json"
    short.write_text(json.dumps(rec))
    with pytest.raises(rt.NominalDataError, match="shape"):
        rt.load(short)
