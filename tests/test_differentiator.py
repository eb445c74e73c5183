"""Levant's robust exact differentiator (jaxsmc.controllers.differentiator): convergence on a
known signal, the accuracy asymptotics of Levant (2003) with and without bounded noise, the
Livne-Levant Taylor terms, and channel batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmc.controllers import differentiator as dv

# sin t: |f^(k)| ≤ 1 for every k; L = 2 is twice the bound on |f^(n+1)| (margin: with L equal to
# the bound, n = 2 had not converged after 5 s).
L = 2.0
T_TRANSIENT = 5.0  # measured: errors settle by 2.6 s (n = 2, τ = 1 ms)


def _truth(t, n):
    return np.stack([np.sin(t), np.cos(t), -np.sin(t), -np.cos(t)][: n + 1], axis=-1)


def _run(n, tau, f, taylor=True, lipschitz=L):
    return np.asarray(
        jax.jit(lambda f: dv.run(dv.levant_gains(n, lipschitz, taylor), f, tau))(jnp.asarray(f))
    )


@pytest.mark.parametrize("n", [1, 2])
def test_converges_on_sine_with_sampling_accuracy(n):
    """No noise: after the transient |z_i − f^(i)| ≤ μ L τ^(n−i+1) (Levant 2003, Th. 7), μ = 10,
    for τ = 1 ms and 0.1 ms (so the error shrinks with the predicted power of τ)."""
    with jax.enable_x64(True):
        for tau in (1e-3, 1e-4):
            t = np.arange(0.0, 8.0 + tau / 2, tau)
            z = _run(n, tau, np.sin(t))
            after = t >= T_TRANSIENT
            err = np.abs(z[after] - _truth(t[after], n)).max(axis=0)
            bound = 10.0 * L * tau ** (n + 1 - np.arange(n + 1))
            assert np.all(err <= bound), (tau, err, bound)
            # and it did start wrong: the derivative estimates start at 0, f'(0) = 1
            assert abs(z[0, 1] - 1.0) == 1.0


@pytest.mark.parametrize("n", [1, 2])
def test_bounded_noise_accuracy(n):
    """Uniform noise |η| ≤ ε: |z_i − f^(i)| ≤ μ L^(i/(n+1)) ε^((n+1−i)/(n+1)) (Levant 2003,
    Th. 6) with μ = 3 (measured 0.5-1.6), for ε = 1e-3 and 1e-5, τ = 0.1 ms."""
    rng = np.random.default_rng(7)
    tau = 1e-4
    t = np.arange(0.0, 8.0 + tau / 2, tau)
    i = np.arange(n + 1)
    with jax.enable_x64(True):
        for eps in (1e-3, 1e-5):
            f = np.sin(t) + rng.uniform(-eps, eps, t.shape)
            z = _run(n, tau, f)
            after = t >= T_TRANSIENT
            err = np.abs(z[after] - _truth(t[after], n)).max(axis=0)
            bound = 3.0 * L ** (i / (n + 1)) * eps ** ((n + 1 - i) / (n + 1))
            assert np.all(err <= bound), (eps, err, bound)
            # the noise does matter: the estimates are not exact
            assert err[-1] > 0.01 * bound[-1]


def test_taylor_terms_keep_the_accuracy_of_upper_derivatives():
    """n = 3, τ = 1 ms: with the Livne-Levant Taylor terms z_1 is O(τ³) and z_2 O(τ²), bound
    μ L τ^(n−i+1) with μ = 30 (the μ_i grow with n; measured 13 and 10: 2.7e-8 and 2.0e-5);
    plain Euler leaves an O(τ) error in z_1 (measured 5.0e-4 = 0.5 τ)."""
    tau = 1e-3
    t = np.arange(0.0, 8.0 + tau / 2, tau)
    with jax.enable_x64(True):
        after = t >= T_TRANSIENT
        e_t = np.abs(_run(3, tau, np.sin(t), True)[after] - _truth(t[after], 3)).max(axis=0)
        e_e = np.abs(_run(3, tau, np.sin(t), False)[after] - _truth(t[after], 3)).max(axis=0)
    assert e_t[1] <= 30 * L * tau**3, e_t
    assert e_t[2] <= 30 * L * tau**2, e_t
    assert e_e[1] > 100 * e_t[1] and e_e[1] > 0.1 * tau, e_e


def test_channels_batch_and_vmap():
    """Leading axes are channels (each its own L); equals the channel-by-channel run and vmap."""
    tau = 1e-3
    t = np.arange(0.0, 3.0, tau)
    f = np.stack([np.sin(t), 0.5 * np.cos(2 * t), 0.1 * t**2], axis=1)  # (T, 3)
    lips = jnp.array([2.0, 8.0, 1.0])
    with jax.enable_x64(True):
        g = dv.levant_gains(2, lips)
        zb = np.asarray(jax.jit(lambda f: dv.run(g, f, tau))(f))
        assert zb.shape == (len(t), 3, 3)
        zc = np.asarray(jax.jit(lambda f: dv.run(dv.levant_gains(2, lips[1]), f, tau))(f[:, 1]))
        np.testing.assert_allclose(zb[:, 1], zc, rtol=1e-12, atol=1e-12)
        zv = jax.vmap(lambda lc, fc: dv.run(dv.levant_gains(2, lc), fc, tau), (0, 1), 1)(
            lips, jnp.asarray(f)
        )
        np.testing.assert_allclose(np.asarray(zv), zb, rtol=1e-12, atol=1e-12)
        # the quadratic channel (f''' = 0, L = 1): z_2 → 0.2 within the sampling bound 10 L τ
        assert abs(zb[-1, 2, 2] - 0.2) <= 10 * 1.0 * tau
        # gradients through the state are finite (sig keeps |·|^p finite at 0)
        gL = jax.grad(lambda lc: dv.run(dv.levant_gains(2, lc), f[:200, 0], tau)[-1, 1])(2.0)
        assert np.isfinite(float(gL))


@pytest.mark.parametrize("dtype", [jnp.float32, pytest.param(jnp.float64, marks=pytest.mark.slow)])
def test_buffered_velocities_give_the_same_step(dtype):
    """``update(..., t=t)`` (the velocities computed into a buffer, a kernel boundary) is the
    same Euler step as the fused one: on 512 random states of each order, vmapped and jitted as
    in a rollout, the two agree to 4 ulp of the state's scale on the few elements that differ at
    all (the fused code rounds differently), and a gradient flows through the buffered form."""
    with jax.enable_x64(dtype == jnp.float64):
        for n in (1, 2):
            g = dv.levant_gains(n, 2.0)
            kz, kf = jax.random.split(jax.random.key(n))
            z = jax.random.normal(kz, (512, 3, n + 1), dtype)
            f = jax.random.normal(kf, (512, 3), dtype)

            def step(t, z, f, g=g):
                return dv.update(g, dv.DifferentiatorState(z), f, 1e-3, t=t).z

            fused = jax.jit(jax.vmap(lambda z, f: step(None, z, f)))(z, f)
            buffered = jax.jit(jax.vmap(step, (None, 0, 0)))(jnp.asarray(0.5, dtype), z, f)
            assert buffered.dtype == fused.dtype == dtype
            ulp = float(jnp.finfo(dtype).eps) * float(jnp.abs(fused).max())
            assert float(jnp.abs(buffered - fused).max()) <= 4 * ulp
            assert float(jnp.mean(buffered != fused)) <= 0.01  # measured: 9 of 4 608 at most
            assert not np.array_equal(np.asarray(fused), np.asarray(z))  # the step moved
        grad = jax.grad(lambda f: step(jnp.asarray(0.5, dtype), z[0], f).sum())(f[0])
        assert np.all(np.isfinite(np.asarray(grad))) and float(jnp.abs(grad).sum()) > 0


def test_validation():
    dv.levant_gains(5, 1.0).validate()
    with pytest.raises(ValueError, match="order must be an integer >= 1"):
        dv.levant_gains(0, 1.0)
    with pytest.raises(ValueError, match="tabulated for orders up to 5"):
        dv.levant_gains(6, 1.0)
    with pytest.raises(ValueError, match=r"DifferentiatorGains.L must be > 0, got -1.0"):
        dv.levant_gains(2, -1.0).validate()
    with pytest.raises(ValueError, match=r"DifferentiatorGains.lam must have shape \(3,\)"):
        dv.DifferentiatorGains(L=1.0, lam=jnp.ones(2), order=2).validate()
    st = dv.init(jnp.array([1.0, 2.0]), 3)
    assert st.z.shape == (2, 4)
    assert np.all(np.asarray(st.z[:, 1:]) == 0) and np.all(np.asarray(st.z[:, 0]) == [1.0, 2.0])
