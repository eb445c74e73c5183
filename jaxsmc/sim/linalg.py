"""3×3 linear algebra written out as elementwise products and sums.

Under ``vmap`` a batched 3×3 ``dot`` or ``inv`` is a kernel (or a LAPACK call) of its own; written
out, XLA fuses it into the step around it, and the gradients are exact.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["mv", "mtv", "cross", "inv3"]


def mv(m, v):
    """m @ v."""
    return jnp.sum(m * v[None, :], axis=1)


def mtv(m, v):
    """mᵀ @ v."""
    return jnp.sum(m * v[:, None], axis=0)


def cross(a, b):
    """a × b of two 3-vectors."""
    return jnp.stack(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def inv3(m, scaled=False):
    """The inverse of a 3×3 matrix by cofactors (no LU).

    ``scaled`` divides ``m`` by its mean diagonal before the cofactors and the result after, which
    keeps the cofactors and the determinant near 1 in float32 (unscaled, a 1e8 slug ft² inertia
    tensor's determinant is 1e24).
    """
    if scaled:
        s = (m[0, 0] + m[1, 1] + m[2, 2]) / 3.0
        m = m / s
    a, b, c = m[0, 0], m[0, 1], m[0, 2]
    d, e, f = m[1, 0], m[1, 1], m[1, 2]
    g, h, i = m[2, 0], m[2, 1], m[2, 2]
    co = jnp.stack(
        [
            jnp.stack([e * i - f * h, c * h - b * i, b * f - c * e]),
            jnp.stack([f * g - d * i, a * i - c * g, c * d - a * f]),
            jnp.stack([d * h - e * g, b * g - a * h, a * e - b * d]),
        ]
    )
    det = a * co[0, 0] + b * co[1, 0] + c * co[2, 0]
    return co / (det * s) if scaled else co / det
