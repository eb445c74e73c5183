"""Uniform switching (issue 10 item 3): sign / sat / tanh reach every sign and sig term of the
seven sliding-mode controllers, the default (sign) is unchanged, and d/dε is right."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsmc as js
from jaxsmc.controllers.switching import KINDS, Switching, sig, switch, with_switching

LV, ARM = "lv-multi-fault", "flexarm-tracking"
CONTROLLERS = [(LV, c) for c in ("smc", "sta", "adaptive-sta")] + [
    (ARM, c) for c in ("smc", "sosmc", "asmc", "asosmc")
]
#: Controllers whose state holds an integral of the switching (ν of eq. (15), z of eq. (19)).
INTEGRAL = {"sta": "nu", "adaptive-sta": "nu", "sosmc": "z", "asosmc": "z"}
#: Body-rate offsets (rad/s) that put the launch vehicle off its surfaces: s ≈ 1e-3 rad/s.
LV_RATES = (1e-3, -2e-3, 1.5e-3)


# --- (a) the switching functions ------------------------------------------------------------------
def test_switch_matches_its_closed_form():
    s = jnp.asarray([-3.0, -0.5, -1e-3, 0.0, 2e-4, 0.7, 4.0])
    eps = 0.8
    np.testing.assert_array_equal(switch(s, Switching()), np.sign(s))
    np.testing.assert_allclose(
        switch(s, Switching("sat", eps)), np.clip(np.asarray(s) / eps, -1, 1), rtol=1e-6
    )
    np.testing.assert_allclose(
        switch(s, Switching("tanh", eps)), np.tanh(np.asarray(s) / eps), rtol=1e-6
    )
    per_channel = jnp.asarray([0.1, 1.0, 10.0])
    s3 = jnp.asarray([0.05, -0.5, 20.0])
    np.testing.assert_allclose(
        switch(s3, Switching("sat", per_channel)), [0.5, -0.5, 1.0], rtol=1e-6
    )
    for kind in KINDS:
        sw = Switching(kind, eps)
        want = np.abs(np.asarray(s)) ** 0.5 * np.asarray(switch(s, sw))
        np.testing.assert_allclose(sig(s, 0.5, sw), want, rtol=1e-6)
        np.testing.assert_allclose(
            sig(s, 0.7, sw), np.abs(np.asarray(s)) ** 0.7 * np.asarray(switch(s, sw)), rtol=1e-6
        )


@pytest.mark.parametrize("kind", KINDS)
def test_value_and_gradient_are_finite_at_zero(kind):
    eps = 0.3
    for f in (
        lambda s, e: switch(s, Switching(kind, e)),
        lambda s, e: sig(s, 0.5, Switching(kind, e)),
    ):
        assert f(0.0, eps) == 0.0
        ds, de = jax.grad(f, argnums=(0, 1))(0.0, eps)
        assert np.isfinite(ds) and np.isfinite(de)
    # The boundary layers have slope 1/ε at 0; sign and sig(·)^½ carry no gradient there.
    slope = jax.grad(lambda s: switch(s, Switching(kind, eps)))(0.0)
    assert slope == pytest.approx(0.0 if kind == "sign" else 1 / eps)
    assert jax.grad(lambda s: sig(s, 0.5, Switching(kind, eps)))(0.0) == 0.0


def test_validate_names_the_field_and_the_value():
    with pytest.raises(ValueError, match=r"Switching\.kind 'smooth'"):
        Switching("smooth", 0.1).validate()
    with pytest.raises(ValueError, match=r"Switching\.eps must be > 0, got -0\.1"):
        Switching("tanh", -0.1).validate()
    with pytest.raises(ValueError, match=r"Switching\.eps must be > 0, got 0\.0"):
        Switching("sign", 0.0).validate()
    with pytest.raises(ValueError, match=r"Switching\.eps must be given .* 'sat', got None"):
        Switching("sat").validate()
    with pytest.raises(
        ValueError, match=r"G\.switching\.eps must be a number or have shape \(3,\)"
    ):
        Switching("tanh", jnp.ones(2)).validate("G.switching", channels=3)
    Switching().validate()
    Switching("tanh", jnp.ones(3)).validate(channels=3)
    # ... and through every controller's gains, i.e. Scenario.validate.
    for name, c in CONTROLLERS:
        sc = js.scenarios.get(name, controller=c)
        bad = sc.replace(gains=sc.gains.replace(switching=Switching("tanh", 0.0)))
        with pytest.raises(ValueError, match=rf"{type(sc.gains).__name__}\.switching\.eps"):
            bad.validate()


def test_with_switching():
    g = js.scenarios.get(LV, controller="sta").gains
    assert g.switching.kind == "sign" and np.shape(g.switching.eps) == (3,)
    t = with_switching(g, "tanh")
    assert t.switching.kind == "tanh" and t.switching.eps is g.switching.eps
    t = with_switching(g, "tanh", 1e-2)  # a scalar width is broadcast to the per-channel one
    np.testing.assert_array_equal(t.switching.eps, np.full(3, 1e-2, np.float32))
    assert with_switching(t, eps=jnp.asarray([1.0, 2.0, 3.0])).switching.kind == "tanh"
    arm = js.scenarios.get(ARM).gains
    assert with_switching(arm, "sat").switching == Switching("sat", 0.2)
    with pytest.raises(ValueError, match=r"STAGains\.switching\.kind 'smooth'"):
        with_switching(g, "smooth")
    with pytest.raises(ValueError, match=r"STAGains\.switching\.eps must be > 0"):
        with_switching(g, "tanh", -1.0)
    mpc = js.scenarios.get(ARM, controller="mpc").gains
    with pytest.raises(ValueError, match="MPCGains has no switching"):
        with_switching(mpc, "tanh")


# --- (b) switching reaches every sign of the seven controllers -----------------------------------
@partial(jax.jit, static_argnums=0)
def _step(ctrl, gains, model, x, ref, t):
    state = ctrl.init(gains, model, t, x, ref)
    s = ctrl.surface(gains, model, state, t, x, ref)
    u, new = ctrl.step(gains, model, state, t, x, ref, 1e-3)
    return s, u, new


def _off_surface(name, c):
    """A scenario, a state with every s ≠ 0 and the reference there."""
    sc = js.scenarios.get(name, controller=c)
    x = jnp.asarray(sc.x0)
    if name == LV:
        x = x.at[3:6].add(jnp.asarray(LV_RATES))
    t = 0.5
    return sc, x, sc.reference(t, x, sc.ref_params), t


@pytest.mark.parametrize("name,c", CONTROLLERS, ids=[f"{n}-{c}" for n, c in CONTROLLERS])
def test_control_changes_with_eps_and_tends_to_sign(name, c):
    sc, x, ref, t = _off_surface(name, c)
    ctrl, model = sc.controller, sc.model

    def run(sw):
        return _step(ctrl, sc.gains.replace(switching=sw), model, x, ref, t)

    s, u_sign, st_sign = run(Switching())
    abs_s = jnp.abs(s)
    assert np.all(np.asarray(abs_s) > 0)
    outs = {f: run(Switching("tanh", f * abs_s)) for f in (1e-7, 0.3, 3.0)}
    # A width comparable to |s| changes the control (the |s|^½ and k sign terms) ...
    _, u_wide, st_wide = outs[3.0]
    _, u_mid, st_mid = outs[0.3]
    assert np.all(np.abs(np.asarray(u_wide) - np.asarray(u_mid)) > 1e-6 * np.abs(u_mid))
    assert not np.allclose(u_wide, u_sign, rtol=1e-3)
    # ... and a vanishing one gives the sign law back: the control and the integral terms.
    _, u_thin, st_thin = outs[1e-7]
    np.testing.assert_allclose(u_thin, u_sign, rtol=1e-6, atol=1e-9)
    if c in INTEGRAL:
        key = INTEGRAL[c]
        z_sign, z_wide = getattr(st_sign, key), getattr(st_wide, key)
        np.testing.assert_allclose(getattr(st_thin, key), z_sign, rtol=1e-6)
        # ż = sw(s): with ε = 3|s| each channel integrates tanh(1/3) instead of ±1.
        np.testing.assert_allclose(
            np.asarray(z_wide), np.tanh(1 / 3) * np.asarray(z_sign), rtol=1e-5
        )


@pytest.mark.slow
def test_tanh_rollout_runs_and_differs_from_sign():
    """``js.simulate`` of lv-multi-fault (adaptive-sta) with tanh switching, ε = 1e-3 rad/s,
    selected by name (the API and ``--set`` path), without forking the controller."""
    sc = js.scenarios.get(LV, t_final=0.05)
    tanh = js.scenarios.get(LV, t_final=0.05, switching="tanh", switching_eps=1e-3)
    assert tanh.gains.switching.kind == "tanh" and tanh.controller is sc.controller
    a, b = js.simulate(sc), js.simulate(tanh)
    assert b.fail_step == -1 and np.all(np.isfinite(b.u_cmd))
    assert not np.array_equal(a.u_cmd, b.u_cmd)
    # A different ε reuses the compiled program (ε is a leaf) and changes the control again.
    c = js.simulate(sc.replace(gains=with_switching(sc.gains, "tanh", 2e-3)))
    assert not np.array_equal(b.u_cmd, c.u_cmd)


# --- (c) the default is the paper's sign law, bit for bit ----------------------------------------
@pytest.mark.parametrize("name,c", [(LV, "sta"), (ARM, "asosmc")])
def test_default_is_an_explicit_sign_switching(name, c):
    sc = js.scenarios.get(name, controller=c).replace(t_final=0.05)
    assert sc.gains.switching.kind == "sign"
    explicit = sc.replace(gains=sc.gains.replace(switching=Switching("sign", 0.5)))
    a, b = js.simulate(sc), js.simulate(explicit)
    np.testing.assert_array_equal(a.u_cmd, b.u_cmd)
    np.testing.assert_array_equal(a.x, b.x)


def test_smc_bl_is_smc_with_a_boundary_layer():
    bl = js.scenarios.get(LV, controller="smc-bl").replace(t_final=0.05)
    assert bl.gains.switching.kind == "sat"
    np.testing.assert_array_equal(bl.gains.switching.eps, np.full(3, 1e-3, np.float32))
    smc = bl.replace(controller="smc")
    smc = smc.replace(gains=with_switching(smc.gains, "sat"))
    a, b = js.simulate(bl), js.simulate(smc)
    np.testing.assert_array_equal(a.u_cmd, b.u_cmd)
    np.testing.assert_array_equal(a.x, b.x)


# --- (d) d/dε through a rollout ------------------------------------------------------------------
@pytest.mark.parametrize(
    "name,c,eps", [pytest.param(LV, "sta", 5e-3, marks=pytest.mark.slow), (ARM, "sosmc", 0.2)]
)
def test_gradient_wrt_eps_matches_central_differences(name, c, eps):
    """d ISE/dε over 0.05 s, float64, tanh switching, against a central difference (h = 1e-4 ε):
    agree to ~1e-7 relative (the launch vehicle starts off the surface, as in ``_off_surface``)."""
    with jax.enable_x64(True):
        sc = js.scenarios.get(name, controller=c).replace(t_final=0.05).astype(jnp.float64)
        if name == LV:
            sc = sc.replace(x0=sc.x0.at[3:6].add(jnp.asarray(LV_RATES, jnp.float64)))

        def ise(e):
            g = with_switching(sc.gains, "tanh", e)
            return jnp.sum(js.rollout(sc.replace(gains=g)).metrics["ise"])

        value_and_grad = jax.jit(jax.value_and_grad(ise))  # one program for both
        e0, h = jnp.float64(eps), 1e-4 * eps
        grad = float(value_and_grad(e0)[1])
        fd = float((value_and_grad(e0 + h)[0] - value_and_grad(e0 - h)[0]) / (2 * h))
        assert np.isfinite(grad) and grad != 0.0
        assert grad == pytest.approx(fd, rel=1e-4)


@pytest.mark.slow
def test_whole_paper_run_with_tanh_and_the_command_line():
    """The issue's example, the full 60 s run, and ``--set switching=...`` as typed."""
    import subprocess
    import sys

    tr = js.simulate(js.scenarios.get(LV, switching="tanh", switching_eps=1e-3), log_every=1000)
    assert tr.fail_step == -1 and np.all(np.isfinite(tr.metrics["iae"]))
    r = subprocess.run(
        [sys.executable, "-m", "jaxsmc.cli", "simulate", ARM, "--set", "t_final=0.05",
         "--set", "switching=tanh", "--set", "switching_eps=0.01"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "jaxsmc.cli", "simulate", ARM, "--controller", "mpc",
         "--set", "switching=tanh"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 2 and "MPCGains has no switching" in r.stderr
