"""Engines, allocation and actuator faults of paper A's launch vehicle."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.sim.scenario import Scenario
from jaxsmc.sim.system import Controller
from jaxsmc.systems.launch_vehicle import plant as lv
from jaxsmc.systems.launch_vehicle import scenarios as lvs


def test_design_api_builds_a_schedule():
    faults = lv.FaultSchedule.of(
        lv.bias("booster4", deg=-3.0, onset=20.0),
        lv.bias("booster3", deg=3.0, amp_deg=0.5, freq=0.5, onset=20.0),
        lv.loss("booster2", efficiency=0.5, onset=40.0),
        lv.stuck("core3", onset=15.0),
        lv.floating("core2", onset=30.0),
    ).validate()
    np.testing.assert_array_equal(
        faults.kind, [0, lv.LOSS, lv.BIAS, lv.BIAS, 0, lv.FLOAT, lv.STUCK, 0]
    )
    np.testing.assert_allclose(np.asarray(faults.bias)[[2, 3]], np.radians([3.0, -3.0]), rtol=1e-6)
    np.testing.assert_allclose(faults.amp[2], math.radians(0.5), rtol=1e-6)
    assert float(faults.efficiency[1]) == 0.5 and float(faults.onset[6]) == 15.0
    assert len(faults.describe()) == 5 and faults.describe()[0].startswith("booster2: loss")
    np.testing.assert_array_equal(lv.FaultSchedule.none().kind, np.zeros(8))


def test_schedule_rejects_bad_faults():
    with pytest.raises(ValueError, match="unknown engine 'booster5'"):
        lv.bias("booster5", deg=1.0)
    with pytest.raises(ValueError, match="efficiency must be in"):
        lv.loss("core1", efficiency=1.5)
    with pytest.raises(ValueError, match="onset must be >= 0"):
        lv.stuck("core1", onset=-1.0)
    with pytest.raises(ValueError, match="two faults"):
        lv.FaultSchedule.of(lv.stuck("core1"), lv.floating("core1"))
    bad = lv.FaultSchedule.none().replace(kind=jnp.full(8, 7, jnp.int32))
    with pytest.raises(ValueError, match="FaultSchedule.kind"):
        bad.validate()


@pytest.mark.parametrize("dtype", [jnp.float32, jnp.float64])
def test_allocation_then_fault_free_engines_return_the_command(dtype):
    """A A⁺ = I: the eight fault-free engines produce exactly the commanded equivalent δ."""
    np.testing.assert_array_equal(lv.ALLOCATION @ lv.ALLOCATION_PINV, np.eye(3))
    with jax.enable_x64(dtype == jnp.float64):
        p = lv.LVParams()
        state = lv.actuator_init(p, jnp.zeros(6, dtype))
        eps = np.finfo(dtype).eps
        for delta in np.random.default_rng(1).normal(0.0, 0.05, (20, 3)):
            delta = jnp.asarray(delta, dtype)
            applied, state = lv.actuate(1.0, delta, state, p)
            assert applied.dtype == dtype
            np.testing.assert_allclose(
                applied, delta, rtol=0, atol=4 * eps * float(jnp.max(jnp.abs(delta)))
            )
            # Minimum norm: each of the two engine groups takes half of the equivalent command.
            eng = lv.allocate(delta)
            np.testing.assert_allclose(eng[:4], eng[4:], rtol=0, atol=0)


def _open_loop(delta0, delta1):
    """A 'controller' that commands δ(t) = δ0 + δ1 t whatever the state."""

    def step(gains, model, state, t, y, ref, dt):
        return jnp.asarray(delta0, y.dtype) + jnp.asarray(delta1, y.dtype) * t, state

    return Controller("open-loop", lambda *a: (), step, tuple, lambda task="": ())


DELTA0, DELTA1 = np.array([0.01, -0.02, 0.015]), np.array([0.05, 0.03, -0.04])
OPEN_LOOP = _open_loop(DELTA0, DELTA1)  # one object, so every run shares one compiled rollout
ONSET, T_FINAL, DT = 0.1, 0.2, 1e-3


def _run(faults):
    base = lvs.multi_fault()
    sc = Scenario(
        params=base.params.replace(faults=faults),
        model=base.model,
        gains=(),
        ref_params=base.ref_params,
        x0=base.x0,
        name="lv-open-loop",
        plant=lv.PLANT,
        controller=OPEN_LOOP,
        reference=lv.reference,
        t_final=T_FINAL,
        dt=DT,
        control_dt=DT,
    ).astype(jnp.float64)
    return js.simulate(sc, log_every=1), sc


def _expected_engine_change(fault, t):
    """Δδ_eng(t) (8,) that the fault adds to the fault-free engine deflection at sample time t."""
    eng = lv.ALLOCATION_PINV @ (DELTA0 + DELTA1 * t)
    out = np.zeros(8)
    i = fault.engine
    if t < fault.onset:
        return out
    if fault.kind == lv.BIAS:
        out[i] = fault.bias + fault.amp * math.sin(fault.freq * t + fault.phase)
    elif fault.kind == lv.LOSS:
        out[i] = (fault.efficiency - 1.0) * eng[i]
    elif fault.kind == lv.FLOAT:
        out[i] = -eng[i]
    else:  # locked at the deflection of the last sample before the onset
        t_hold = (math.ceil(fault.onset / DT - 1e-9) - 1) * DT
        out[i] = (lv.ALLOCATION_PINV @ (DELTA0 + DELTA1 * t_hold))[i] - eng[i]
    return out


@pytest.mark.parametrize(
    "fault",
    [
        lv.bias("booster4", deg=-3.0, onset=ONSET),
        lv.bias("booster3", deg=1.0, amp_deg=0.5, freq=20.0, onset=ONSET),
        lv.loss("booster2", efficiency=0.5, onset=ONSET),
        lv.stuck("core3", onset=ONSET),
        lv.floating("core2", onset=ONSET),
    ],
    ids=["bias", "tv-bias", "loss", "stuck", "float"],
)
def test_each_fault_kind_reaches_the_plant(fault):
    with jax.enable_x64(True):
        nominal, sc = _run(lv.FaultSchedule.none())
        faulted, _ = _run(lv.FaultSchedule.of(fault))
        k_on = int(round(ONSET / DT))
        # Identical up to and including the state at the onset, different afterwards.
        np.testing.assert_array_equal(faulted.x[: k_on + 1], nominal.x[: k_on + 1])
        assert np.all(np.abs(faulted.x[k_on + 1 :, 3:] - nominal.x[k_on + 1 :, 3:]).max(axis=1) > 0)
        # The body-rate change is the fault's torque J⁻¹ B A Δδ_eng integrated under the ZOH; the
        # gyroscopic coupling (quadratic in ω ~ 0.02 rad/s over 0.1 s) adds well under 1 %.
        beta = np.asarray(lv.control_effectiveness(sc.params)) / np.asarray(sc.params.inertia)
        n = int(round(T_FINAL / DT))
        dw = sum(
            beta * (lv.ALLOCATION @ _expected_engine_change(fault, k * DT)) * DT for k in range(n)
        )
        got = faulted.x[-1, 3:] - nominal.x[-1, 3:]
        np.testing.assert_allclose(got, dw, rtol=1e-2, atol=1e-3 * np.abs(dw).max())
        assert np.abs(dw).max() > 1e-4


def test_stuck_engine_holds_its_last_deflection_and_limits_clip():
    with jax.enable_x64(True):
        p = lv.LVParams(faults=lv.FaultSchedule.of(lv.stuck("core3", onset=0.5)))
        state = lv.actuator_init(p, jnp.zeros(6))
        for k, t in enumerate(np.arange(0.0, 1.0, 0.1)):
            _, state = lv.actuate(t, jnp.asarray([0.0, 0.01 * k, 0.0]), state, p)
        # core3 (index 6) took A⁺[6, yaw] = 1/2 of the yaw command of t = 0.4 s; core1 follows on.
        assert float(state.deflection[6]) == pytest.approx(0.5 * 0.04, rel=1e-12)
        assert float(state.deflection[4]) == pytest.approx(0.5 * 0.09, rel=1e-12)

        lim = lv.LVParams(limit_engines=True)
        s = lv.actuator_init(lim, jnp.zeros(6))
        _, s = lv.actuate(0.01, jnp.asarray([0.0, 0.0, 1.0]), s, lim)
        np.testing.assert_allclose(jnp.abs(s.deflection).max(), float(lim.max_rate) * 0.01)
        for t in np.arange(0.02, 2.0, 0.01):
            _, s = lv.actuate(t, jnp.asarray([0.0, 0.0, 1.0]), s, lim)
        np.testing.assert_allclose(jnp.abs(s.deflection).max(), float(lim.max_deflection))


@pytest.mark.slow
def test_thousands_of_schedules_vmap_in_one_program():
    sc = lvs.multi_fault()
    keys = jax.random.split(jax.random.PRNGKey(0), 2048)
    draws = jax.jit(jax.vmap(lambda k: lvs.sample(k, sc)))(keys)
    f = draws.params.faults
    n_faulty = np.sum(np.asarray(f.kind) != lv.NONE, axis=1)
    assert set(np.unique(n_faulty)) == {1, 2}
    assert set(np.unique(np.asarray(f.kind))) == {lv.NONE, lv.BIAS, lv.LOSS, lv.STUCK, lv.FLOAT}
    kind = np.asarray(f.kind)
    assert np.all((np.asarray(f.onset) >= 5.0) & (np.asarray(f.onset) <= 50.0))
    bias_deg = np.degrees(np.abs(np.asarray(f.bias)))[kind == lv.BIAS]
    assert np.all((bias_deg >= 0.5 - 1e-4) & (bias_deg <= 3.0 + 1e-4))
    eff = np.asarray(f.efficiency)[kind == lv.LOSS]
    assert np.all((eff >= 0.2) & (eff <= 0.9))
    for field in ("bias", "amp", "freq", "phase"):  # healthy engines carry no fault data
        assert np.all(np.asarray(getattr(f, field))[kind == lv.NONE] == 0.0)
    # Both onsets and the q pulse scale with the horizon / max-q time as documented.
    d = draws.params.disturbance
    width = np.asarray(d.q_width) / np.asarray(d.t_max_q)
    assert np.all((width >= 0.7 - 1e-6) & (width <= 1.0 + 1e-6))
    assert len(lvs.DISPERSION.table()) == len(lvs.DISPERSION)
    ratio = np.asarray(draws.params.inertia) / np.asarray(sc.params.inertia)
    assert np.all((ratio >= 0.9) & (ratio <= 1.1))
    assert draws.params.disturbance.slosh and draws.params.disturbance.aero
    # The controller's model is never dispersed.
    np.testing.assert_array_equal(
        np.asarray(draws.model.inertia), np.broadcast_to(sc.model.inertia, (2048, 3))
    )
    assert np.all(np.asarray(draws.model.faults.kind) == lv.NONE)
    # The same key gives the same sample; every schedule runs through one compiled actuator.
    again = jax.jit(lvs.sample)(keys[7], sc)
    np.testing.assert_array_equal(again.params.faults.kind, f.kind[7])
    astate = jax.vmap(lambda p: lv.actuator_init(p, sc.x0))(draws.params)
    delta = jnp.asarray([0.01, 0.02, -0.01])
    out, _ = jax.jit(jax.vmap(lambda p, a: lv.actuate(60.0, delta, a, p)))(draws.params, astate)
    assert out.shape == (2048, 3) and np.all(np.isfinite(out))
    assert np.sum(np.any(np.abs(np.asarray(out) - np.asarray(delta)) > 1e-6, axis=1)) > 1000


def test_scenario_override_routes_faults_to_the_plant():
    faults = lv.FaultSchedule.of(lv.stuck("core3", onset=15.0), lv.floating("core2", onset=30.0))
    sc = js.scenarios.override(lvs.multi_fault(), "faults", faults)
    sc = js.scenarios.override(sc, "t_final", 45.0).validate()
    assert sc.t_final == 45.0 and sc.n_steps == 45_000
    np.testing.assert_array_equal(sc.params.faults.kind, faults.kind)
    assert np.all(np.asarray(sc.model.faults.kind) == lv.NONE)


def test_registry_get_with_faults():
    assert {"lv-multi-fault", "lv-timevarying-fault"} <= set(js.scenarios.names())
    faults = lv.FaultSchedule.of(lv.bias("booster4", deg=-3.0, onset=20.0))
    sc = js.scenarios.get("lv-multi-fault", faults=faults, t_final=45.0)
    assert sc.t_final == 45.0 and int(sc.params.faults.kind[3]) == lv.BIAS
    tv = js.scenarios.get("lv-timevarying-fault", controller="sta")
    assert tv.controller.name == "sta"
