"""Radial-basis-function networks of paper B (section 2.2, eq. (12)).

Φ(z) = [φ_1(z), ..., φ_l(z)]ᵀ with Gaussian nodes φ_i(z) = exp(−‖z − v_i‖² / b_i²) (the paper's
"width of the sigmoid function" b_i, centre v_i); the network's output is Θᵀ Φ(z) with the weight
matrix Θ (l, n_out). Unlike paper A's fuzzy basis the nodes are *not* normalised (eq. (12)).

The paper gives no centres or widths. ``diagonal_centres`` places l nodes on the diagonal of the
input space scaled to order one (z_scaled = z / scale, centres v_i = c_i·1 with c_i evenly
spaced in [−span, span]), the usual choice in adaptive-NN control papers, as paper A's fuzzy rules.
"""

from __future__ import annotations

import jax.numpy as jnp

__all__ = ["basis", "diagonal_centres", "weighted"]


def basis(z, centres, widths, scale):
    """Φ(z / scale), shape (l,): input ``z`` (q,), ``centres`` (l, q) and ``widths`` (l,) in the
    scaled coordinates, ``scale`` (q,)."""
    d = (z / scale)[None, :] - centres
    return jnp.exp(-_sum_columns(d * d) / (widths * widths))


def _sum_columns(a):
    """Σ_k a[:, k] as explicit adds: under vmap XLA:CPU hands a small ``jnp.sum`` to YNNPACK as
    a kernel of its own, slower than the adds fused into their consumer (docs/performance.md)."""
    out = a[:, 0]
    for k in range(1, a.shape[1]):
        out = out + a[:, k]
    return out


def weighted(theta, phi):
    """Θᵀ Φ = Σ_j Φ_j Θ[j, :] for ``theta`` (l, n) and ``phi`` (l,), as explicit adds (see
    ``_sum_columns``)."""
    out = phi[0] * theta[0]
    for j in range(1, theta.shape[0]):
        out = out + phi[j] * theta[j]
    return out


def diagonal_centres(q: int, nodes: int = 9, span: float = 1.0, width: float = 1.0):
    """(centres (nodes, q), widths (nodes,)): centres c_i·1, c_i = linspace(−span, span)."""
    levels = jnp.linspace(-span, span, nodes)
    return levels[:, None] * jnp.ones((1, q)), jnp.full((nodes,), width)
