"""The written-out 3×3 algebra against NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsmc.sim.linalg import cross, inv3, mtv, mv
from jaxsmc.systems.reentry import plant as reentry


def test_products_and_inverse_match_numpy():
    rng = np.random.default_rng(0)
    with jax.enable_x64(True):
        for _ in range(5):
            m, a, b = rng.normal(size=(3, 3)), rng.normal(size=3), rng.normal(size=3)
            np.testing.assert_allclose(mv(jnp.asarray(m), jnp.asarray(a)), m @ a, rtol=1e-13)
            np.testing.assert_allclose(mtv(jnp.asarray(m), jnp.asarray(a)), m.T @ a, rtol=1e-13)
            np.testing.assert_allclose(cross(jnp.asarray(a), jnp.asarray(b)), np.cross(a, b))
            for scaled in (False, True):
                np.testing.assert_allclose(
                    inv3(jnp.asarray(m), scaled=scaled), np.linalg.inv(m), rtol=1e-10, atol=1e-12
                )


@pytest.mark.parametrize("scaled", [False, True])
def test_inverse_of_the_rlv_inertia_in_float32(scaled):
    J = np.asarray(reentry.Params().inertia, dtype=np.float64)
    got = np.asarray(inv3(jnp.asarray(J, dtype=jnp.float32), scaled=scaled), dtype=np.float64)
    np.testing.assert_allclose(
        got, np.linalg.inv(J), rtol=1e-5, atol=1e-6 * np.abs(np.linalg.inv(J)).max()
    )
