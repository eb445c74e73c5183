"""Metrics: each streaming accumulator equals its pure form; closed forms; jit/vmap/grad; dtypes."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.signal
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxsmc.metrics as M


def all_metrics(n_e):
    """Every metric with every setting exercised, so a comparison covers all their branches."""
    return (
        M.IntegralErrors(),
        M.PeakError(windows=((0.5, 1.0), (0.0, 0.0), (1.2, 9.0))),
        M.SettlingTime(band=tuple(0.4 + 0.2 * i for i in range(n_e)), rel_band=0.3),
        M.ControlEffort(),
        M.Chattering(cutoff=7.0),
        M.Lag(n_lags=25),
    )


@pytest.fixture
def x64():
    with jax.enable_x64(True):
        yield


@functools.partial(jax.jit, static_argnums=(0, 5))
def stream(metrics, t, e, r, u, dt):
    """Run ``streaming(metrics)`` over the samples in a lax.scan, as the rollout does."""
    s = M.streaming(metrics)
    n = e.shape[0]

    def body(acc, xs):
        k, tk, ek, rk, uk = xs
        return s.update(acc, k, tk, ek, rk, uk, dt), None

    acc, _ = jax.lax.scan(
        body, s.init(e.shape[1], u.shape[1], e.dtype), (jnp.arange(n), t, e, r, u)
    )
    return s.finalize(acc, n, dt)


pure = jax.jit(M.evaluate, static_argnums=(0, 5))


def random_signals(seed, n, n_e, n_u, dt, dtype=np.float64, delay=7):
    """A random-walk command (offset growing with the component), the output following it ``delay``
    samples late plus a decaying noise, and a noisy control."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    r = np.cumsum(rng.normal(size=(n + delay, n_e)), axis=0) * 0.2 + 1.5 * np.arange(n_e)
    noise = rng.normal(size=(n, n_e)) * np.exp(-t / (n * dt / 3))[:, None]
    e = r[:n] + noise - r[delay:]
    u = rng.normal(size=(n, n_u)) + np.sin(3 * t)[:, None]
    return tuple(jnp.asarray(a, dtype) for a in (t, e, r[delay:], u))


def assert_same(a: dict, b: dict, rtol=1e-10, atol=1e-12):
    assert a.keys() == b.keys()
    for key in a:
        assert a[key].shape == b[key].shape, key
        np.testing.assert_allclose(
            np.asarray(a[key]), np.asarray(b[key]), rtol=rtol, atol=atol, err_msg=key
        )


# -- streaming == pure ----------------------------------------------------------------------------
@pytest.mark.parametrize("seed,n,n_e,n_u", [(0, 400, 2, 3), (1, 257, 1, 1), (2, 150, 3, 2)])
def test_streaming_equals_pure(x64, seed, n, n_e, n_u):
    dt = 0.01
    sig = random_signals(seed, n, n_e, n_u, dt)
    metrics = all_metrics(n_e)
    with jax.numpy_rank_promotion("raise"):
        by_arrays = pure(metrics, *sig, dt)
        streamed = stream(metrics, *sig, dt)
    assert_same(by_arrays, streamed)
    # the lag is found away from shift 0, so the window corrections of every shift are exercised
    np.testing.assert_allclose(by_arrays["lag"], 7 * dt, atol=1e-12)
    expected = {
        "iae",
        "ise",
        "itae",
        "itse",
        "mse",
        "mae",
        "peak",
        "peak_windows",
        "settling_time",
        "effort_sq",
        "effort_abs",
        "u_peak",
        "tv_rate",
        "hf_share",
        "lag",
        "lag_corr",
        "lag_raw",
    }
    assert set(by_arrays) == expected
    assert by_arrays["peak_windows"].shape == (3, n_e)
    assert by_arrays["settling_time"].shape == by_arrays["lag"].shape == (n_e,)
    assert by_arrays["hf_share"].shape == by_arrays["effort_sq"].shape == (n_u,)


@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(30, 200),
    n_e=st.integers(1, 3),
    dt=st.sampled_from([1e-3, 0.01, 0.05]),
    n_lags=st.integers(1, 30),
    delay=st.integers(0, 30),
    band=st.floats(0.0, 1.0),
    cutoff_frac=st.floats(0.01, 0.9),
)
@pytest.mark.slow
def test_streaming_equals_pure_property(seed, n, n_e, dt, n_lags, delay, band, cutoff_frac):
    metrics = (
        M.IntegralErrors(),
        M.PeakError(windows=((0.0, n * dt / 2),)),
        M.SettlingTime(band=band),
        M.Chattering(cutoff=cutoff_frac * 0.5 / dt),
        M.Lag(n_lags=n_lags),
    )
    with jax.enable_x64(True):
        sig = random_signals(seed, n, n_e, 2, dt, delay=delay)
        assert_same(pure(metrics, *sig, dt), stream(metrics, *sig, dt), rtol=1e-9, atol=1e-11)


# -- closed forms ---------------------------------------------------------------------------------
def test_integral_indices_closed_form(x64):
    dt, n = 1e-3, 5000
    t = jnp.arange(n) * dt
    horizon = n * dt
    e = jnp.stack([jnp.exp(-t), jnp.full((n,), -0.5)], axis=1)
    z = jnp.zeros((n, 1))
    out = pure((M.IntegralErrors(),), t, e, e, z, dt)
    q, q2 = math.exp(-dt), math.exp(-2 * dt)
    # left rectangle rule of ∫ e^{−t}: a geometric sum, within O(dt) of 1 − e^{−T}
    np.testing.assert_allclose(out["iae"][0], dt * (1 - q**n) / (1 - q), rtol=1e-12)
    assert abs(out["iae"][0] - (1 - math.exp(-horizon))) < dt
    np.testing.assert_allclose(out["ise"][0], dt * (1 - q2**n) / (1 - q2), rtol=1e-12)
    # constant |e| = 0.5: ITAE = 0.5 Σ k dt² = 0.5 dt² N(N−1)/2, ITSE with 0.25
    np.testing.assert_allclose(out["itae"][1], 0.5 * dt**2 * n * (n - 1) / 2, rtol=1e-12)
    np.testing.assert_allclose(out["itse"][1], 0.25 * dt**2 * n * (n - 1) / 2, rtol=1e-12)
    np.testing.assert_allclose(out["mae"][1], 0.5, rtol=1e-12)
    np.testing.assert_allclose(out["mse"][1], 0.25, rtol=1e-12)
    np.testing.assert_allclose(out["mse"][0], out["ise"][0] / horizon, rtol=1e-12)


def numpy_lags(y, r, n_lags):
    """Reference: argmax over shifts of np.corrcoef and of the raw sum, one shift at a time."""
    n = len(r)
    rho = [np.corrcoef(y[j:], r[: n - j])[0, 1] for j in range(n_lags)]
    raw = [np.sum(y[j:] * r[: n - j]) for j in range(n_lags)]
    return int(np.argmax(rho)), float(np.max(rho)), int(np.argmax(raw))


def test_lag_of_delayed_sine_is_the_delay(x64):
    dt, n = 1e-3, 8000
    t = np.arange(n) * dt
    delays = (0.037, 0.15)
    r = np.stack([np.sin(2 * np.pi * t), 10 + np.sin(3 * t)], axis=1)
    y = np.stack([np.sin(2 * np.pi * (t - delays[0])), 10 + np.sin(3 * (t - delays[1]))], axis=1)
    lag = M.Lag.up_to(0.3, dt)
    assert lag.n_lags == 301
    ref = [numpy_lags(y[:, i], r[:, i], lag.n_lags) for i in range(2)]
    sig = tuple(jnp.asarray(a) for a in (t, y - r, r, np.zeros((n, 1))))
    for out in (pure((lag,), *sig, dt), stream((lag,), *sig, dt)):
        np.testing.assert_allclose(out["lag"], delays, atol=1e-12)
        np.testing.assert_allclose(out["lag"], [ref[0][0] * dt, ref[1][0] * dt], atol=1e-12)
        np.testing.assert_allclose(out["lag_corr"], [ref[0][1], ref[1][1]], rtol=1e-10)
        np.testing.assert_allclose(out["lag_raw"], [ref[0][2] * dt, ref[1][2] * dt], atol=1e-12)
        # the unnormalised sum finds a zero-mean sine's delay but is pulled to shift 0 by the
        # command's offset of 10
        assert abs(out["lag_raw"][0] - delays[0]) < 0.005
        assert out["lag_raw"][1] == 0.0


def test_lag_float32_resolves_one_sample_on_slow_command():
    # paper B's pitch command at dt = 1 ms: neighbouring shifts differ in ρ by ~1e-7
    dt, n = 1e-3, 30000
    t = np.arange(n) * dt

    def cmd(s):
        return np.deg2rad(5 * np.sin(2 * np.pi * s / 10) + 5 * np.sin(np.pi * s / 10))

    r = cmd(t)[:, None]
    e = (cmd(t - 0.02) + np.deg2rad(0.01) * np.sin(7 * t))[:, None] - r
    sig = tuple(jnp.asarray(a, jnp.float32) for a in (t, e, r, np.zeros((n, 1))))
    lag = M.Lag.up_to(0.1, dt)
    for out in (pure((lag,), *sig, dt), stream((lag,), *sig, dt)):
        assert out["lag"].dtype == jnp.float32
        np.testing.assert_allclose(out["lag"], [0.02], atol=1e-6)


def test_lag_of_constant_command_is_zero(x64):
    dt, n = 0.01, 300
    t = jnp.arange(n) * dt
    r = jnp.full((n, 1), 0.7)
    e = jnp.sin(5 * t)[:, None]
    for out in (pure((M.Lag(20),), t, e, r, r, dt), stream((M.Lag(20),), t, e, r, r, dt)):
        assert out["lag"][0] == 0.0 and out["lag_corr"][0] == 0.0


def test_settling_time_of_decaying_error(x64):
    dt, n = 0.01, 1000
    t = np.arange(n) * dt
    e = np.stack([2 * np.exp(-t), 0.01 * np.ones(n), np.where(t < 9.99, 0.0, 1.0)], axis=1)
    sig = tuple(jnp.asarray(a) for a in (t, e, e, e[:, :1]))
    metric = M.SettlingTime(band=0.05, rel_band=0.0)
    for out in (pure((metric,), *sig, dt), stream((metric,), *sig, dt)):
        # 2 e^{−t} ≤ 0.05 from t = ln 40 on: the first grid time at or after it
        expected = math.ceil(math.log(40) / dt - 1e-9) * dt
        np.testing.assert_allclose(out["settling_time"], [expected, 0.0, n * dt], atol=1e-12)
    # the relative band (2 % of |e(0)| = 0.04) wins over a smaller absolute one
    out = pure((M.SettlingTime(band=0.001, rel_band=0.02),), *sig, dt)
    np.testing.assert_allclose(
        out["settling_time"][0], math.ceil(math.log(50) / dt - 1e-9) * dt, atol=1e-12
    )


def test_peak_windows_include_grid_bounds_in_float32():
    dt, n = 1e-3, 100_000
    t = jnp.arange(n, dtype=jnp.float32) * jnp.float32(dt)
    k_spike = 73_210  # t = 73.21 s, not exactly representable: rounding must not drop it
    e = jnp.zeros((n, 1), jnp.float32).at[k_spike, 0].set(4.0).at[10, 0].set(-9.0)
    metric = M.PeakError(windows=((73.21, 80.0), (50.0, 73.209), (0.0, 0.0)))
    for out in (pure((metric,), t, e, e, e, dt), stream((metric,), t, e, e, e, dt)):
        np.testing.assert_allclose(out["peak"], [9.0])
        np.testing.assert_allclose(out["peak_windows"][:, 0], [4.0, 0.0, 0.0])


def test_butterworth_matches_scipy(x64):
    dt, fc = 1e-3, 20.0
    b, a = scipy.signal.butter(2, fc, btype="high", fs=1 / dt)
    b0, b1, b2, a1, a2 = M.butter2_highpass(fc, dt)
    np.testing.assert_allclose([b0, b1, b2, 1.0, a1, a2], np.r_[b, a], rtol=1e-12)
    u = np.random.default_rng(3).normal(size=(600, 2)) + 3.0
    zi = scipy.signal.lfilter_zi(b, a)
    ref = np.stack(
        [scipy.signal.lfilter(b, a, u[:, i], zi=zi * u[0, i])[0] for i in range(2)], axis=1
    )
    np.testing.assert_allclose(M.highpass(jnp.asarray(u), fc, dt), ref, rtol=1e-10, atol=1e-12)


def test_chattering_share_and_total_variation(x64):
    dt, n, fc = 1e-3, 10_000, 20.0
    t = jnp.arange(n) * dt
    u = jnp.stack(
        [2 + jnp.sin(2 * jnp.pi * 0.5 * t), jnp.sin(2 * jnp.pi * 200 * t), 3 * jnp.ones(n)], axis=1
    )
    for out in (
        pure((M.Chattering(fc),), t, u, u, u, dt),
        stream((M.Chattering(fc),), t, u, u, u, dt),
    ):
        assert out["hf_share"][0] < 1e-5  # slow sine on an offset: no energy above 20 Hz
        assert out["hf_share"][1] > 0.99  # 200 Hz sine: all of it
        assert out["hf_share"][2] == 0.0  # constant: the filter starts at rest
        # a 0.5 Hz unit sine varies by 4 per period: 2 per second
        np.testing.assert_allclose(out["tv_rate"][0], 2.0, rtol=1e-3)
        assert out["tv_rate"][2] == 0.0


def test_control_effort_closed_form(x64):
    dt, n = 0.01, 500
    t = jnp.arange(n) * dt
    u = jnp.stack([jnp.full((n,), -3.0), jnp.where(t < 2.0, 1.0, 0.0)], axis=1)
    for out in (
        pure((M.ControlEffort(),), t, u, u, u, dt),
        stream((M.ControlEffort(),), t, u, u, u, dt),
    ):
        np.testing.assert_allclose(out["effort_sq"], [9.0 * n * dt, 2.0], rtol=1e-12)
        np.testing.assert_allclose(out["effort_abs"], [3.0 * n * dt, 2.0], rtol=1e-12)
        np.testing.assert_allclose(out["u_peak"], [3.0, 1.0])


# -- jit, vmap, grad, dtypes ---------------------------------------------------------------------
def test_jit_vmap_batches_agree_with_single_runs():
    dt, n, batch = 0.01, 130, 3
    sigs = [random_signals(s, n, 2, 2, dt, np.float32) for s in range(batch)]
    stacked = tuple(jnp.stack(x) for x in zip(*sigs, strict=True))
    metrics = all_metrics(2)
    batched = jax.jit(jax.vmap(lambda *a: M.evaluate(metrics, *a, dt)))(*stacked)
    streamed = jax.jit(jax.vmap(lambda *a: stream(metrics, *a, dt)))(*stacked)
    for i, sig in enumerate(sigs):
        single = pure(metrics, *sig, dt)
        for key in single:
            assert batched[key].dtype == streamed[key].dtype == jnp.float32, key
            np.testing.assert_allclose(
                batched[key][i], single[key], rtol=1e-5, atol=1e-6, err_msg=key
            )
            np.testing.assert_allclose(
                streamed[key][i], single[key], rtol=1e-4, atol=1e-5, err_msg=key
            )


def test_carry_keeps_its_dtype_under_x64(x64):
    # float32 signals and a float64 dt under x64 must not promote the scan carry
    dt = np.float64(0.01)
    sig = random_signals(0, 200, 2, 2, 0.01, np.float32)
    metrics = all_metrics(2)
    s = M.streaming(metrics)
    acc = s.init(2, 2, jnp.float32)
    new = s.update(acc, jnp.int32(3), sig[0][3], sig[1][3], sig[2][3], sig[3][3], dt)
    assert jax.tree_util.tree_structure(new) == jax.tree_util.tree_structure(acc)
    assert all(leaf.dtype == jnp.float32 for leaf in jax.tree_util.tree_leaves(new))
    assert all(v.dtype == jnp.float32 for v in stream(metrics, *sig, dt).values())


@pytest.mark.parametrize("form", ["pure", "streaming"])
def test_gradients_finite_at_zero_error_and_held_control(x64, form):
    dt, n = 0.01, 200
    t = jnp.arange(n) * dt
    r = jnp.stack([jnp.sin(t), jnp.zeros(n)], axis=1)

    def total(e, u):
        run = M.evaluate if form == "pure" else stream
        return sum(jnp.sum(v) for v in run(all_metrics(2), t, e, r, u, dt).values())

    # e ≡ 0 (|e| at its kink, y = r exactly) and u held constant (|Δu| at its kink)
    grads = jax.jit(jax.grad(total, argnums=(0, 1)))(jnp.zeros((n, 2)), jnp.ones((n, 2)))
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in grads)
    g_iae = jax.grad(lambda e: M.integral_errors(t, e, r, r, dt)["iae"][0])(jnp.full((n, 2), 0.3))
    np.testing.assert_allclose(g_iae[:, 0], dt)


# -- settings are checked ------------------------------------------------------------------------
def test_invalid_settings_raise():
    dt, n = 0.01, 100
    sig = random_signals(0, n, 1, 1, dt, np.float32)
    with pytest.raises(ValueError, match="Nyquist"):
        M.Chattering(cutoff=60.0).evaluate(*sig, dt)
    s = M.streaming((M.Chattering(cutoff=60.0),))
    with pytest.raises(ValueError, match="Nyquist"):
        s.finalize(s.init(1, 1, jnp.float32), n, dt)
    with pytest.raises(ValueError, match="n_lags"):
        M.Lag(n_lags=n + 1).evaluate(*sig, dt)
    with pytest.raises(ValueError, match="no sample"):
        M.PeakError(windows=((5.0, 6.0),)).evaluate(*sig, dt)
    with pytest.raises(ValueError, match="t0 <= t1"):
        M.PeakError(windows=((2.0, 1.0),))
    with pytest.raises(ValueError, match="band"):
        M.SettlingTime(band=-0.1)
    with pytest.raises(ValueError, match="2 entries"):
        M.SettlingTime(band=(0.1, 0.2)).init(3, 1, jnp.float32)
    with pytest.raises(ValueError, match="n_lags"):
        M.Lag(n_lags=0)
    with pytest.raises(ValueError, match="repeats the key 'peak'"):
        M.evaluate((M.PeakError(), M.PeakError()), *sig, dt)


def test_default_metrics_are_hashable_and_complete():
    assert len(set(M.DEFAULT_METRICS)) == len(M.DEFAULT_METRICS)
    hash(M.streaming(M.DEFAULT_METRICS))
    sig = random_signals(1, 80, 2, 1, 1e-3, np.float32)
    out = pure(M.DEFAULT_METRICS, *sig, 1e-3)
    assert {
        "iae",
        "ise",
        "itae",
        "itse",
        "mse",
        "mae",
        "peak",
        "settling_time",
        "tv_rate",
        "hf_share",
    } <= set(out)
