"""A kernel boundary for XLA:CPU: ``materialize`` (docs/performance.md, "Performance II").

On XLA:CPU a vmapped ẋ compiles to one loop fusion whose root concatenates its rows, and the
elemental emitter evaluates each row's expression separately: a subexpression shared by several
rows (sin/cos of the state's angles, an exp, a division) is recomputed for every row that reads
it. ``jax.lax.optimization_barrier`` does not prevent that (XLA:CPU removes it before fusion). A
``cond`` whose predicate XLA cannot fold does: its operands are evaluated once, into buffers.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["materialize"]


def materialize(tree, t):
    """``tree`` unchanged (bit for bit), computed into buffers of its own: a kernel boundary.

    ``t`` is the (unbatched) time of the call: ``t > −∞`` is true for every non-NaN t but XLA
    cannot fold it (a NaN t gives zeros, and a NaN time makes the step non-finite anyway). Under
    ``vmap`` t must stay unbatched, as the rollout's is, else the cond becomes a select and fuses
    again (still correct, without the boundary). Jittable, differentiable, vmappable. Use it only
    where a measurement shows a gain: each boundary is a kernel and a buffer of its own (on the
    RLV plant +68 % sample-steps per CPU-second; on the hypersonic plant −1 %). What is computed
    from ``tree`` can change in its last bits: XLA:CPU rounds an expression fused across the
    boundary differently from the same expression split at a buffer (the RLV's differentiator,
    docs/performance.md, "Session 16")."""
    return jax.lax.cond(
        jnp.asarray(t) > -jnp.inf,
        lambda a: a,
        lambda a: jax.tree_util.tree_map(jnp.zeros_like, a),
        tree,
    )
