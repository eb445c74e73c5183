"""Fast paths of "Performance II" (docs/performance.md): the reduction-free state checks against
the reductions they replace, ``run_batch``'s chunked blocks against single blocks (bit for bit),
the flexible arm's ``fast_math`` (angle-addition) disturbance, its default, against the direct
``A sin(ωt + φ)``, and the RLV plant's ``fast_math`` (the polynomial ``sincos``) against
``jnp.sin``/``jnp.cos``."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmc import scenarios
from jaxsmc.sim import batch
from jaxsmc.sim.batch import run_batch
from jaxsmc.sim.fastmath import EXACT_RANGE, MAX_ABS_ERROR, sincos
from jaxsmc.sim.fusion import materialize
from jaxsmc.sim.integrators import INTEGRATOR_FNS, stage_offsets, stage_times
from jaxsmc.sim.rollout import _all_finite, rollout
from jaxsmc.systems.flexible_arm import plant as arm
from jaxsmc.systems.hypersonic import plant as hsv
from jaxsmc.systems.launch_vehicle import plant as lv
from jaxsmc.systems.reentry import plant as reentry

KEY = jax.random.key(11)


def _arm(t_final=0.05, fast=True, controller="asosmc"):
    sc = scenarios.get("flexarm-tracking", controller=controller, t_final=t_final)
    sc = sc.replace(params=sc.params.replace(fast_math=fast))
    return sc, scenarios.sampler("flexarm-tracking")


@pytest.mark.slow
def test_chunked_blocks_bit_identical_to_single_blocks():
    """A run of CHUNKS aligned blocks goes in one lax.map call; each block meets the same code."""
    sc, samp = _arm(controller="smc")
    one = jax.devices()[:1]
    chunk = batch.CHUNKS * batch.block_size(one[0])
    idx = np.arange(chunk + 40)  # one chunked call, then a single block
    big, big_in = run_batch(sc, samp, KEY, idx, devices=one)
    core = sc.core()

    def call(i):
        return batch.batch_rollout(core, samp, KEY, i)

    single, _ = batch.run_blocks(call, idx, one)  # no chunk_call: block by block
    for name in big.metrics:
        np.testing.assert_array_equal(big.metrics[name], single.metrics[name])
    np.testing.assert_array_equal(big.x_final, single.x_final)
    np.testing.assert_array_equal(big.fail_step, single.fail_step)
    sub = np.array([3, chunk - 1, chunk + 7])
    small, small_in = run_batch(sc, samp, KEY, sub, devices=one)
    np.testing.assert_array_equal(small.x_final, big.x_final[sub])
    for name in big_in:
        np.testing.assert_array_equal(np.asarray(big_in[name])[sub], np.asarray(small_in[name]))


def _fast_close_to_plain_and_block_invariant(fast, plain, samp, n, rtol, alone):
    """``fast`` and ``plain`` run on the same n samples: the same fail steps, every metric within
    ``rtol`` of the batch's largest value; sample ``alone`` run by itself gives the bits it has
    in the batch."""
    idx = np.arange(n)
    got, _ = run_batch(fast, samp, KEY, idx)
    ref, _ = run_batch(plain, samp, KEY, idx)
    assert (np.asarray(got.fail_step) == np.asarray(ref.fail_step)).all()
    for name, a in ref.metrics.items():
        a, b = np.asarray(a), np.asarray(got.metrics[name])
        scale = np.max(np.abs(a), axis=0, keepdims=True) + 1e-30
        assert np.max(np.abs(a - b) / scale) < rtol, name
    one, _ = run_batch(fast, samp, KEY, np.array([alone]))
    for name, a in one.metrics.items():
        np.testing.assert_array_equal(np.asarray(a)[0], np.asarray(got.metrics[name])[alone])


@pytest.mark.slow
def test_arm_fast_math_close_to_default_and_block_invariant():
    sc, samp = _arm(t_final=0.05, fast=False)
    scf, _ = _arm(t_final=0.05)
    # The disturbance itself: a few ulp (angle addition instead of sin(ωt + φ)).
    p = scf.params.replace(dist_amp=jnp.ones(2), dist_phase=jnp.array([0.3, 5.9]))
    t = jnp.linspace(0.0, 80.0, 20001)
    d_fast = jax.vmap(lambda tt: arm.disturbance(tt, p))(t)
    d_ref = jax.vmap(lambda tt: arm.disturbance(tt, p.replace(fast_math=False)))(t)
    assert float(jnp.max(jnp.abs(d_fast - d_ref))) < 3e-5  # |ωt| <= 754 rad: ulp(754) ~ 6e-5
    # The chattering loop amplifies last-bit differences (docs/performance.md, Performance II).
    _fast_close_to_plain_and_block_invariant(scf, sc, samp, 32, 1e-3, alone=9)


def _random_states(n, dim, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(-8.0, 8.0, size=(n, dim)).astype(np.float32)
    x[rng.random((n, dim)) < 0.05] = np.nan
    x[rng.random((n, dim)) < 0.05] = np.inf
    return x


def test_reduction_free_checks_match_the_reductions():
    p_arm, p_lv = arm.Params(), lv.LVParams()
    xa = _random_states(4000, 8, 0)
    got = jax.vmap(lambda x: arm.within_bounds(x, p_arm))(xa)
    want = np.all(np.abs(xa[:, [0, 4]]) < arm.ANGLE_BOUND, axis=1) & np.all(
        np.abs(xa[:, [1, 5]]) < arm.DEFLECTION_BOUND, axis=1
    )
    assert (np.asarray(got) == want).all()
    xl = _random_states(4000, 6, 1) / 4.0
    got = jax.vmap(lambda x: lv.within_bounds(x, p_lv))(xl)
    want = (np.abs(xl[:, 1]) < float(p_lv.psi_limit)) & np.all(
        np.abs(xl[:, 3:]) < float(p_lv.rate_bound), axis=1
    )
    assert (np.asarray(got) == want).all()
    tree = {"a": jnp.asarray(xa[:, :3]), "b": jnp.asarray(xa[:, 3:])}
    got = jax.vmap(_all_finite)(tree)
    assert (np.asarray(got) == np.all(np.isfinite(xa), axis=1)).all()


@pytest.mark.parametrize("shape", [(), (3,), (40,), (2, 3)])
def test_all_finite_any_leaf_shape(shape):
    a = np.ones(shape, np.float32)
    assert bool(_all_finite({"a": jnp.asarray(a), "b": jnp.ones(2)}))
    if a.size:
        a.reshape(-1)[-1] = np.nan
        assert not bool(_all_finite({"a": jnp.asarray(a), "b": jnp.ones(2)}))


# --- the plant forcing hook: evaluated once per stage time, carried (Performance II) -------------
_FORCED = {"lv-multi-fault": 3, "flexarm-tracking": 2, "hsv-case3": 3, "rlv-case1": 3}


@pytest.mark.parametrize("name", sorted(_FORCED))
def test_forcing_gives_the_dynamics_exactly_and_at_the_integrators_stage_times(name):
    """``dynamics(t, x, u, p, forcing(t, p))`` is ``dynamics(t, x, u, p)`` bit for bit, and the
    forcing at ``stage_times`` reproduces RK4 and Euler bit for bit (op by op, no fusion)."""
    sc = batch.draw(scenarios.get(name), scenarios.sampler(name), KEY, 5)
    plant, p = sc.plant, sc.params
    assert plant.forcing is not None
    x = jnp.asarray(sc.x0) * (1.0 + 1e-3 * jnp.arange(jnp.size(sc.x0)))
    u = jnp.full((_FORCED[name],), 0.01, x.dtype)
    t, dt = jnp.asarray(12.3456789, x.dtype), sc.dt
    with jax.disable_jit():
        np.testing.assert_array_equal(
            plant.dynamics(t, x, u, p), plant.dynamics(t, x, u, p, plant.forcing(t, p))
        )
        for integ in ("rk4", "euler"):
            f = tuple(plant.forcing(s, p) for s in stage_times(integ, t, dt))
            fn = INTEGRATOR_FNS[integ]
            np.testing.assert_array_equal(
                fn(plant.dynamics, t, x, u, p, dt), fn(plant.dynamics, t, x, u, p, dt, forcing=f)
            )


@pytest.mark.slow
@pytest.mark.parametrize("name", ["lv-multi-fault", "flexarm-tracking"])
def test_carried_forcing_matches_the_inline_dynamics_in_float64(name):
    """The rollout with the hook against the same plant without it (forcing computed inside
    ``dynamics``): only the kernel boundaries differ (and the launch vehicle's angle addition,
    ``stage_forcing``), so in float64 the metrics agree to rounding.
    Forcing from the wrong step (k instead of k + 1) moves them by 1e-5 (lv) to 1e-4 (arm) and
    fails this."""
    from benchmarks.harness import BENCH_METRICS, draw_batch

    sc = scenarios.get(name, t_final=0.3)
    inline = sc.replace(plant=dataclasses.replace(sc.plant, forcing=None, stage_forcing=None))
    run = jax.jit(jax.vmap(lambda s: rollout(s, metrics=BENCH_METRICS)))
    with jax.enable_x64(True):
        got = [
            run(draw_batch(s, scenarios.sampler(name), 8).astype(jnp.float64)) for s in (sc, inline)
        ]
    assert (np.asarray(got[0].fail_step) == -1).all()
    for key in ("iae", "ise", "peak"):
        a, b = (np.asarray(r.metrics[key]) for r in got)
        assert np.max(np.abs(a - b)) <= 1e-10 * np.max(np.abs(a)), key


@pytest.mark.slow
def test_lv_stage_forcing_is_the_forcing_at_each_stage_time():
    """The launch vehicle's ``stage_forcing`` (D's harmonics by angle addition from the step's
    start; sloshing and aerodynamics on, as the sampler draws them) against ``forcing`` at each
    stage time, t up to 80 s. Float64: to 1e-12 of max |D|. Float32: against float64 on the same
    float32 inputs it errs no more than the direct form does (both round w·t, ~1e-5 rad at
    w t ≈ 330 rad) plus a few ulp. The offsets' order matters (the wrong δ fails this);
    ``fast_math=False`` gives the stage times' forcing bit for bit."""
    sc = batch.draw(scenarios.get("lv-multi-fault"), scenarios.sampler("lv-multi-fault"), KEY, 5)
    p32 = sc.astype(jnp.float32).params
    assert p32.fast_math and p32.disturbance.slosh and p32.disturbance.aero
    offsets = stage_offsets("rk4", sc.dt)

    def pair(p, t):
        fast = lv.stage_forcing(t, offsets, p)
        direct = tuple(lv.forcing(s, p) for s in stage_times("rk4", t, sc.dt))
        return fast, direct

    for t in (0.0, 12.3456789, 49.5, 80.0):
        t32 = jnp.asarray(t, jnp.float32)
        fast, direct = pair(p32, t32)
        with jax.enable_x64(True):
            p64 = jax.tree_util.tree_map(
                lambda a: (
                    jnp.asarray(a, jnp.float64) if jnp.issubdtype(a.dtype, jnp.floating) else a
                ),
                p32,
            )
            fast64, exact = pair(p64, jnp.asarray(t32, jnp.float64))
            scale = max(float(jnp.max(jnp.abs(e[2]))) for e in exact)
            for g, e in zip(fast64, exact, strict=True):
                assert float(jnp.max(jnp.abs(g[2] - e[2]))) <= 1e-12 * scale
            for g, d, e in zip(fast, direct, exact, strict=True):
                np.testing.assert_array_equal(g[0], d[0])  # J(t), J̇(t): evaluated directly
                np.testing.assert_array_equal(g[1], d[1])
                err_fast = float(jnp.max(jnp.abs(g[2].astype(jnp.float64) - e[2])))
                err_direct = float(jnp.max(jnp.abs(d[2].astype(jnp.float64) - e[2])))
                bound = 2.0 * err_direct + 8 * 2.0**-24 * scale
                assert err_fast <= bound, (t, err_fast, err_direct)
            # The last stage's δ for the first: D moves ~5e-4 of itself over one 1 ms step.
            swapped = lv.stage_forcing(t32, offsets[::-1], p32)[0][2].astype(jnp.float64)
            assert float(jnp.max(jnp.abs(swapped - exact[0][2]))) > 10 * bound
    plain = p32.replace(fast_math=False)
    t = jnp.asarray(12.3456789, jnp.float32)
    for g, w in zip(
        lv.stage_forcing(t, offsets, plain),
        (lv.forcing(s, plain) for s in stage_times("rk4", t, sc.dt)),
        strict=True,
    ):
        for a, b in zip(g, w, strict=True):
            np.testing.assert_array_equal(a, b)


def test_stage_forcing_without_forcing_is_refused():
    with pytest.raises(ValueError, match="stage_forcing is set but forcing is None"):
        dataclasses.replace(lv.PLANT, forcing=None)


def _fast_option_reaches_the_program_and_stays_close(name):
    """``name`` (1 s) has ``fast_math`` on by default in the plant's params and the controller's
    model; each flag, off, adds sines to the compiled rollout; the fast run stays within 1e-4 of
    the plain one."""
    sc = scenarios.get(name, t_final=1.0)
    samp = scenarios.sampler(name)
    assert sc.params.fast_math and sc.model.fast_math
    plain = sc.replace(
        params=sc.params.replace(fast_math=False), model=sc.model.replace(fast_math=False)
    )
    plant_only = sc.replace(model=plain.model)
    sines = [
        jax.jit(rollout).lower(s).as_text().count("stablehlo.sine") for s in (sc, plant_only, plain)
    ]
    assert sines[0] < sines[1] < sines[2], sines
    _fast_close_to_plain_and_block_invariant(sc, plain, samp, 16, 1e-4, alone=5)


@pytest.mark.slow
def test_lv_fast_math_close_to_jnp_trig_and_block_invariant():
    """The launch vehicle's float32 fast path (its default) against ``fast_math=False``: the
    attitude trig and the bias faults within the polynomial's bound; the option reaches the
    compiled program (plant and controller model each); through the faulted, adaptive
    super-twisting loop the same fail steps and metrics within 1e-4 of the batch's largest value;
    sample i alone equals sample i in the batch."""
    x = jnp.asarray(np.random.default_rng(5).uniform(-7.0, 7.0, size=(4096, 6)), jnp.float32)
    fast = jax.vmap(lambda xx: lv._trig(xx, True))(x)
    slow = jax.vmap(lambda xx: lv._trig(xx, False))(x)
    for f, g in zip(fast, slow, strict=True):
        assert 0.0 < float(jnp.max(jnp.abs(f - g))) <= 2 * MAX_ABS_ERROR
    sched = lv.FaultSchedule.of(lv.bias("core1", 0.0, 2.0, 3.0, 0.7, onset=0.0))
    t = jnp.linspace(0.0, 80.0, 4001, dtype=jnp.float32)
    delta = jnp.zeros(8, jnp.float32)
    bias = [
        jax.vmap(lambda tt, f=f: lv.faulted_deflections(tt, delta, sched, f)[0])(t)
        for f in (True, False)
    ]
    # The same argument in both: amp · (sin error) plus one rounding of the product.
    amp = np.radians(2.0)
    assert 0.0 < float(jnp.max(jnp.abs(bias[0] - bias[1]))) <= amp * (2 * MAX_ABS_ERROR + 2.0**-23)
    _fast_option_reaches_the_program_and_stays_close("lv-multi-fault")


@pytest.mark.slow
def test_hsv_fast_math_close_to_jnp_trig_and_block_invariant():
    """The hypersonic plant's float32 fast path (its default: sincos into a buffer per stage)
    against ``fast_math=False``: the shared trig within the polynomial's bound; the option reaches
    the compiled program (plant and controller model each); through the FANNC loop the same fail
    steps and metrics within 1e-4 of the batch's largest value; sample i alone equals sample i in
    the batch."""
    eta = jnp.asarray(np.random.default_rng(7).uniform(-1.5, 1.5, size=(4096, 3)), jnp.float32)
    fast = jax.vmap(lambda e: hsv.trig(e, True))(eta)
    slow = jax.vmap(lambda e: hsv.trig(e, False))(eta)
    for i in (0, 1, 2, 3, 5, 6):  # sin, cos of α, β, γv (tan β is their quotient)
        assert float(jnp.max(jnp.abs(fast[i] - slow[i]))) <= 2 * MAX_ABS_ERROR
    assert any(float(jnp.max(jnp.abs(f - g))) > 0.0 for f, g in zip(fast, slow, strict=True))
    _fast_option_reaches_the_program_and_stays_close("hsv-case3")


def test_materialize_is_the_identity_under_jit_vmap_and_grad():
    """The kernel boundary changes no value: jitted, vmapped (unbatched and batched t: the cond,
    then the select it becomes), differentiated; the RLV plant uses it (docs/performance.md)."""
    x = jnp.asarray(np.random.default_rng(3).standard_normal((5, 3)), jnp.float32)
    t = jnp.asarray(0.25, jnp.float32)

    def f(xx, tt):
        return materialize({"a": xx, "b": 2.0 * xx}, tt)

    got = jax.jit(jax.vmap(f, in_axes=(0, None)))(x, t)
    np.testing.assert_array_equal(got["a"], x)
    np.testing.assert_array_equal(got["b"], 2.0 * x)
    batched_t = jax.vmap(f)(x, jnp.full((5,), 0.25))
    np.testing.assert_array_equal(batched_t["a"], x)
    g = jax.grad(lambda xx: jnp.sum(materialize(xx * xx, t)))(x)
    np.testing.assert_array_equal(g, 2.0 * x)


def test_sincos_within_its_stated_error_over_its_range():
    """Against float64 sin/cos of the same float32 inputs, over |x| <= EXACT_RANGE (random and
    evenly spaced, dense near 0 where the RLV's angles live); NaN and ±inf give NaN; float64
    input is jnp.sin/jnp.cos itself; the derivative is the polynomial's (≈ cos, −sin)."""
    rng = np.random.default_rng(3)
    x = np.concatenate(
        [
            rng.uniform(-EXACT_RANGE, EXACT_RANGE, 1_000_000),
            np.linspace(-EXACT_RANGE, EXACT_RANGE, 1_000_001),
            rng.uniform(-4.0, 4.0, 1_000_000),
        ]
    ).astype(np.float32)
    s, c = jax.jit(sincos)(x)
    x64 = x.astype(np.float64)
    for got, want in ((s, np.sin(x64)), (c, np.cos(x64))):
        assert np.max(np.abs(np.asarray(got, np.float64) - want)) <= MAX_ABS_ERROR
    s, c = sincos(jnp.array([jnp.nan, jnp.inf, -jnp.inf], jnp.float32))
    assert np.isnan(np.asarray(s)).all() and np.isnan(np.asarray(c)).all()
    with jax.enable_x64(True):
        x = jnp.linspace(-3.0, 3.0, 7, dtype=jnp.float64)
        s, c = sincos(x)
        assert s.dtype == jnp.float64
        np.testing.assert_array_equal(s, jnp.sin(x))
        np.testing.assert_array_equal(c, jnp.cos(x))
    x = jnp.linspace(-7.0, 7.0, 301, dtype=jnp.float32)
    ds = jax.vmap(jax.grad(lambda a: sincos(a)[0]))(x)
    dc = jax.vmap(jax.grad(lambda a: sincos(a)[1]))(x)
    np.testing.assert_allclose(ds, np.cos(np.asarray(x, np.float64)), atol=2e-6)
    np.testing.assert_allclose(dc, -np.sin(np.asarray(x, np.float64)), atol=2e-6)


@pytest.mark.slow
def test_rlv_fast_math_close_to_jnp_trig_and_block_invariant():
    """The RLV plant's polynomial sin/cos (its default) against ``fast_math=False`` (jnp.sin,
    jnp.cos): the plant's shared trig within the polynomial's bound on states with wide angles;
    the option reaches the compiled program; through the whole guided, TV-HOSM-controlled loop
    the same fail steps and metrics within 1e-5 of the batch's largest value (on this loop's
    angles, |x| < π/2 mostly, the two agree to the bit); sample i alone equals sample i in the
    batch."""
    sc = scenarios.get("rlv-case1", t_final=1.0)
    samp = scenarios.sampler("rlv-case1")
    assert sc.params.fast_math
    plain = sc.replace(params=sc.params.replace(fast_math=False))
    rng = np.random.default_rng(5)
    x = jnp.asarray(rng.uniform(-7.0, 7.0, size=(4096, 12)), jnp.float32)
    trig = jax.vmap(reentry._trig, in_axes=(0,) * 7 + (None,))
    cols = (x[:, 0], x[:, 2], x[:, 4], x[:, 5], x[:, 6], x[:, 7], x[:, 8])
    fast, slow = trig(*cols, sc.params), trig(*cols, plain.params)
    for f, g in zip(fast[:2], slow[:2], strict=True):  # sin, cos; the density is shared
        assert 0.0 < float(jnp.max(jnp.abs(f - g))) <= 2 * MAX_ABS_ERROR
    # The option reaches the program, the plant's (params) and the controller model's (model)
    # each: every pair computed by sincos is two jnp.sin/jnp.cos fewer.
    plant_only = sc.replace(params=plain.params)
    plain = plain.replace(model=sc.model.replace(fast_math=False))
    sines = [
        jax.jit(rollout).lower(s).as_text().count("stablehlo.sine") for s in (sc, plant_only, plain)
    ]
    assert sines[0] < sines[1] < sines[2], sines
    _fast_close_to_plain_and_block_invariant(sc, plain, samp, 16, 1e-5, alone=5)
