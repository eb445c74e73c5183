"""``sincos``: sin and cos of one float32 angle from one range reduction and two short polynomials.

XLA:CPU evaluates float32 ``sin`` and ``cos`` separately, each with its own range reduction, at
about 2.5 ns per element (docs/performance.md). Where the pair of the same angle is needed and
the result is written to a buffer anyway (the RLV plant's ``_trig``, behind ``materialize``),
one Cody-Waite reduction by π/2 and Cephes' minimax polynomials on [−π/4, π/4] give both.

Accuracy against float64 on float32 inputs: see ``MAX_ABS_ERROR``, checked by
``tests/test_fastpaths.py`` over the whole range below. Beyond ``EXACT_RANGE`` the reduction
loses accuracy gracefully (still finite); NaN and ±inf give NaN, as ``jnp.sin`` does.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["sincos", "EXACT_RANGE", "MAX_ABS_ERROR"]

#: |x| up to which q·PIO2_A and q·PIO2_B are exact in float32 (q = round(2x/π) < 2¹³).
EXACT_RANGE = 8192.0
#: The absolute error bound the test checks, over |x| ≤ EXACT_RANGE (float32 ulp at 1 is 2⁻²³).
MAX_ABS_ERROR = 2.0 * 2.0**-24

# π/2 in three parts (Cephes' DP1..DP3 for π/4, doubled): the first two have short mantissas.
_PIO2_A = 1.5703125
_PIO2_B = 4.837512969970703125e-4
_PIO2_C = 7.54978995489188216e-8
_TWO_OVER_PI = 0.63661977236758134


def sincos(x):
    """(sin x, cos x) for float32 ``x`` (any shape), one shared range reduction.

    Float64 inputs get ``jnp.sin``/``jnp.cos`` (the polynomials are float32's)."""
    x = jnp.asarray(x)
    if x.dtype != jnp.float32:
        return jnp.sin(x), jnp.cos(x)
    q = jnp.round(x * jnp.float32(_TWO_OVER_PI))
    r = ((x - q * jnp.float32(_PIO2_A)) - q * jnp.float32(_PIO2_B)) - q * jnp.float32(_PIO2_C)
    z = r * r
    s = ((-1.9515295891e-4 * z + 8.3321608736e-3) * z - 1.6666654611e-1) * z * r + r
    c = ((2.443315711809948e-5 * z - 1.388731625493765e-3) * z + 4.166664568298827e-2) * z * z
    c = c - 0.5 * z + 1.0
    # Quadrant n = q mod 4: (sin, cos) = (s, c), (c, −s), (−s, −c), (−c, s).
    n = q.astype(jnp.int32)
    odd = (n & 1) == 1
    sin = jnp.where(odd, c, s)
    cos = jnp.where(odd, s, c)
    sin = jnp.where((n & 2) == 2, -sin, sin)
    cos = jnp.where(((n + 1) & 2) == 2, -cos, cos)
    return sin, cos
