"""Paper C's closed loop: the TV-LQR guidance brings a dispersed reentry to TAEM, the signal metrics
agree with their pure forms, and the rlv scenarios are well formed."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.metrics import evaluate, streaming
from jaxsmc.metrics.signals import SignalPeak, SignalSettling, Terminal
from jaxsmc.systems.reentry import guidance as gd
from jaxsmc.systems.reentry import plant as rv
from jaxsmc.systems.reentry import scenarios as rs


def _fly(p, x0, k_scale, step=0.25):
    """The translational model under the guidance law with a perfect attitude loop (α, σ = the
    commands), RK4 at ``step`` s, the law sampled every step; the state at the nominal's end."""
    table = rs.guidance_table()
    gains = gd.GuidanceGains(k_scale=k_scale)
    n = int(rs.T_FINAL / step)

    def body(x, k):
        t = k * step
        ref = gd.reference(t, x, table)
        cmd, _ = gd.GUIDANCE.step(gains, None, (), t, x, ref, step)
        f = lambda xx: rv.translational(xx, cmd[0], cmd[2], p)  # noqa: E731
        k1 = f(x)
        k2 = f(x + 0.5 * step * k1)
        k3 = f(x + 0.5 * step * k2)
        k4 = f(x + step * k3)
        return x + step / 6 * (k1 + 2 * k2 + 2 * k3 + k4), None

    with jax.enable_x64(True):
        xf, _ = jax.lax.scan(body, jnp.asarray(x0, jnp.float64), jnp.arange(n, dtype=jnp.float64))
        return np.asarray(xf)


def _miss(xf):
    return np.array(
        [xf[0] - rv.TAEM_ALTITUDE, xf[3] - rv.TAEM_SPEED, math.degrees(xf[4] - rv.TAEM_GAMMA)]
    )


def test_guidance_brings_a_dispersed_entry_to_taem():
    """Denser air (+10 %), 2 % less lift slope and an entry 1000 ft high and 50 ft/s fast: with the
    guidance the vehicle ends in the TAEM box of the scenarios' success criterion; flying the
    nominal α(t), σ(t) open loop it does not."""
    p = rv.Params().replace(rho0=1.1 * rv.RHO0, CLa=0.98 * 1.676)
    x0 = np.asarray(rv.X0[:6]).copy()
    x0[0] += 1000.0
    x0[3] += 50.0
    closed = _miss(_fly(p, x0, 1.0))
    open_ = _miss(_fly(p, x0, 0.0))
    nominal = _miss(_fly(rv.Params(), np.asarray(rv.X0[:6]), 1.0))
    assert np.all(np.abs(nominal) < [500.0, 20.0, 0.3]), nominal
    box = np.array(rs.TAEM_BOX) * [1, 1, 180 / math.pi]
    assert np.all(np.abs(closed) < box), closed
    assert not np.all(np.abs(open_) < box), open_
    # the open-loop miss is an order of magnitude larger in altitude or speed
    assert abs(open_[0]) > 5 * abs(closed[0]) or abs(open_[1]) > 5 * abs(closed[1]), open_


def _signals(n=50):
    t = jnp.arange(n) * 0.1
    return t, {
        "a": jnp.sin(t),
        "v": jnp.stack([jnp.exp(-t), 0.01 * jnp.cos(3 * t), 2e-3 * (t < 2.0)], axis=-1),
    }


def test_signal_metrics_stream_like_their_pure_form():
    t, sig = _signals()
    e = jnp.stack([t, -t], axis=-1)
    r = jnp.zeros_like(e)
    u = jnp.zeros((t.shape[0], 1))
    metrics = (
        SignalPeak(("a", "v"), shapes=((), (3,))),
        SignalSettling("v", tol=1e-3, t_end=4.0, shape=(3,)),
        Terminal(),
    )
    acc_fns = streaming(metrics)
    acc = acc_fns.init(2, 1, jnp.float32)
    for k in range(t.shape[0]):
        acc = acc_fns.update(
            acc, k, t[k], e[k], r[k], u[k], 0.1, {key: v[k] for key, v in sig.items()}
        )
    streamed = acc_fns.finalize(acc, t.shape[0], 0.1)
    pure = evaluate(metrics, t, e, r, u, 0.1, signals=sig)
    for key in pure:
        np.testing.assert_allclose(streamed[key], pure[key], rtol=1e-6, err_msg=key)
    np.testing.assert_allclose(streamed["peak_a"], np.max(np.sin(np.arange(50) * 0.1)), rtol=1e-6)
    # exp(−t) ≤ 1e-3 from t = 6.9 s, beyond the window: the first sample after t_end (4.0 + dt)
    settle = np.asarray(streamed["settle_v"])
    assert settle[0] == pytest.approx(4.1, abs=1e-5)
    assert settle[1] == pytest.approx(4.1, abs=1e-5)  # 0.01 cos(3t) is above 1e-3 up to t_end
    assert settle[2] == pytest.approx(2.0, abs=1e-5)  # 2e-3 until t = 1.9: settled from 2.0
    np.testing.assert_array_equal(streamed["terminal"], e[-1])


def test_rlv_scenarios_are_registered_with_their_dispersion():
    for name, task, r in (("rlv-case1", "case1", 2), ("rlv-case2", "case2", 3)):
        sc = js.scenarios.get(name)
        sc.validate()
        assert sc.task == task and sc.gains.inner.r == r
        assert sc.t_final == rs.T_FINAL and sc.dt == rs.DT
        disp = js.scenarios.sampler(name)
        drawn = js.sim.batch.draw(sc, disp, jax.random.key(0), 3)
        assert float(drawn.params.rho0) != float(sc.params.rho0)
        assert drawn.sensor_noise.shape == (15,)
    sc = js.scenarios.get("rlv-case2", **{"gains.inner.tf": 5.0})
    assert float(sc.gains.inner.tf) == 5.0
    # switching options reach the attitude loop inside the cascade
    sc = js.scenarios.get("rlv-case1", switching="tanh", switching_eps=0.02)
    assert sc.gains.inner.switching.kind == "tanh" and float(sc.gains.inner.switching.eps) == 0.02
    with pytest.raises(ValueError, match="TVHOSMGains.tf"):
        js.scenarios.get("rlv-case2", **{"gains.inner.tf": -1.0}).validate()


def test_guidance_period_is_in_seconds_at_any_control_period():
    """The cascade's guidance runs every 0.1 s whatever ``control_dt`` (it was a fixed count of
    control samples, which a changed dt would have silently stretched or shrunk)."""
    assert rs._guidance_periods(None, rs.DT) == 200
    assert rs._guidance_periods(None, 2.5e-4) == 400
    assert rs._guidance_periods(None, 1e-3) == 100
    with pytest.raises(ValueError, match="control_dt = 0.0003 s"):
        rs._guidance_periods(None, 3e-4)


@pytest.mark.slow
def test_float32_closed_loop_follows_float64_thanks_to_compensated_summation():
    """At entry V ≈ 2.4e4 ft/s changes by ~3e-4 ft/s per 0.5 ms step, under half its float32 ulp
    (1e-3): plain x + Δx leaves V frozen, 4 ft/s off float64 after 10 s. With the plant's
    compensated summation (``Plant.compensated``, the RLV's default) the float32 closed loop
    stays within 0.05 ft and 0.01 ft/s of float64, and its metrics within 2e-3."""
    with jax.enable_x64(True):
        sc = js.scenarios.get("rlv-case2", t_final=10.0)
        assert sc.plant.compensated
        plain = sc.replace(plant=dataclasses.replace(sc.plant, compensated=False))
        ref = js.simulate(sc.astype(jnp.float64), log_every=2000)
        got = {
            name: js.simulate(s.astype(jnp.float32), log_every=2000)
            for name, s in (("compensated", sc), ("plain", plain))
        }
    x64 = np.asarray(ref.x)
    dev = {n: np.abs(np.asarray(r.x, np.float64) - x64).max(axis=0) for n, r in got.items()}
    assert dev["compensated"][0] < 0.05 and dev["compensated"][3] < 0.01, dev["compensated"]
    assert dev["plain"][3] > 1.0, dev["plain"]  # the defect this guards against
    # The trajectory-error and path metrics within 2e-3 relative (without compensation the IAE
    # of h was off by 27 % on a dispersed sample at 10 s). The moments' effort is left out: the
    # TV-HOSM's boundary layer amplifies last-bit state differences in M (1 % in ∫|M|).
    for k in ("iae", "ise", "itae", "itse", "peak", "terminal", "peak_outer.dynamic_pressure"):
        v = np.asarray(ref.metrics[k], np.float64)
        err = np.abs(np.asarray(got["compensated"].metrics[k], np.float64) - v)
        assert np.all(err <= 2e-3 * np.abs(v)), (k, err / np.abs(v))


def test_guidance_table_is_float64_whatever_ran_first():
    """The guidance table is cached per precision: a float64 run after a float32 one carries no
    float32-rounded references, and a float32 run's table is the one it always had."""
    rs._table_in.cache_clear()
    js.scenarios.get("rlv-case1")  # float32 first
    with jax.enable_x64(True):
        sc = js.scenarios.get("rlv-case1").astype(jnp.float64)
        assert [p for p, _, _ in sc.float32_rounded() if p.startswith("ref_params")] == []
