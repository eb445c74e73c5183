"""Gradients through the whole closed loop agree with central finite differences.

For one controller per plant, every gain (each leaf of the gains pytree, along a random direction
of its own shape) is checked: d ISE/d gain from ``jax.grad`` through ``js.rollout`` against a
Richardson-extrapolated central difference, in float64, with the tanh surrogate of every sign term
and a short horizon started off the sliding surface (on it the loss is ~0 and says nothing).

The launch vehicle is checked at γ_P = 10⁶: at the paper's γ_P = 1 the fuzzy compensator's
estimate P̂ grows from 0 so slowly that its gains (γ_P, centres, widths, input scales) move the ISE
of a 0.3 s run by ~1e-12 of its value, below what float64 differences resolve.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxsmc as js

CASES = [
    # scenario, controller, horizon (s), initial-state offset, switching width, gain changes
    pytest.param(  # the long tier: 11 s (the arm's case keeps a gain gradient in make test)
        "lv-multi-fault",
        "adaptive-sta",
        0.3,
        {0: 0.1, 1: -0.08, 2: 0.09},
        5e-3,
        {"gamma_p": 1e6},
        marks=pytest.mark.slow,
    ),
    ("flexarm-tracking", "asosmc", 0.2, {0: 0.05, 2: -0.04}, 0.5, {}),
]


def _leaves_with_names(tree):
    flat, _ = jax.tree_util.tree_flatten_with_path(tree)
    return [(jax.tree_util.keystr(p), leaf) for p, leaf in flat]


@pytest.mark.parametrize("name, ctrl, t_final, offset, eps, scaled", CASES)
def test_every_gain_gradient_matches_central_differences(name, ctrl, t_final, offset, eps, scaled):
    with jax.enable_x64(True):
        sc = js.scenarios.get(
            name, controller=ctrl, t_final=t_final, switching="tanh", switching_eps=eps
        ).astype(jnp.float64)
        x0 = np.asarray(sc.x0).copy()
        for i, dx in offset.items():
            x0[i] += dx
        changes = {k: getattr(sc.gains, k) * v for k, v in scaled.items()}
        sc = sc.replace(x0=jnp.asarray(x0), gains=sc.gains.replace(**changes))
        leaves, treedef = jax.tree_util.tree_flatten(sc.gains)
        names = [n for n, _ in _leaves_with_names(sc.gains)]

        def loss(flat):
            g = jax.tree_util.tree_unflatten(treedef, flat)
            return jnp.sum(js.rollout(sc.replace(gains=g)).metrics["ise"])

        f = jax.jit(loss)
        grads = jax.jit(jax.grad(loss))(leaves)
        rng = np.random.default_rng(0)
        checked = 0
        for j, (leaf, g) in enumerate(zip(leaves, grads)):
            if not jnp.issubdtype(jnp.asarray(leaf).dtype, jnp.floating):
                continue
            v = rng.standard_normal(np.shape(leaf))
            h = 3e-4 * float(np.max(np.abs(leaf)))

            def diff(h, j=j, v=v):
                plus = [x + h * v if i == j else x for i, x in enumerate(leaves)]
                minus = [x - h * v if i == j else x for i, x in enumerate(leaves)]
                return (float(f(plus)) - float(f(minus))) / (2 * h)

            fd = (4 * diff(h / 2) - diff(h)) / 3
            ad = float(np.sum(np.asarray(g) * v))
            assert ad != 0.0, names[j]
            assert abs(ad - fd) <= 1e-4 * max(abs(fd), abs(ad)), (names[j], ad, fd)
            checked += 1
        assert checked == sum(jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) for x in leaves)
        assert float(f(leaves)) > 0
