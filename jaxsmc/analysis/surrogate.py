"""The smooth surrogate a sign law trains on, and the law trained and deployed in words.

During training every sign(s) of a sign law is ``tanh(s/ε)`` (or ``sat``), with ε annealed over
the steps (``width_schedule``); ε is a traced leaf, so annealing never recompiles. A law whose
switching is already continuous (sat or tanh: the design, not a stand-in for sign) trains as
deployed. Every reported number uses the true controller; ``training_law`` says what was trained
and whether it is the deployed law.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

__all__ = [
    "has_switching",
    "gains_at",
    "law_text",
    "training_law",
    "default_width",
    "width_schedule",
]


def has_switching(gains) -> bool:
    """Whether ``gains`` is a dataclass with a ``switching`` field (the law has switching terms)."""
    return dataclasses.is_dataclass(gains) and any(
        f.name == "switching" for f in dataclasses.fields(gains)
    )


def gains_at(space, surrogate, theta, base, eps):
    """``base`` at θ (``space.gains``) with its switching, if any, replaced by ``surrogate`` at
    width ``eps`` (``surrogate`` None: its own switching). Jittable: ε is a traced leaf."""
    g = space.gains(theta, base)
    if surrogate is not None and has_switching(g):
        sw = g.switching
        width = jnp.broadcast_to(jnp.asarray(eps, theta.dtype), np.shape(sw.eps))
        g = g.replace(switching=sw.replace(kind=surrogate, eps=width))
    return g


def law_text(sw, eps=None) -> str:
    """The switching ``sw`` in words (``eps``: a width schedule (start, end) in its place)."""
    if sw is None:
        return "no switching terms"
    if eps is not None:
        a, b = (float(x) for x in eps)
        width = f"ε = {a:.3g}" if a == b else f"ε {a:.3g} → {b:.3g} (annealed)"
    elif sw.kind != "sign":
        e = np.asarray(sw.eps, np.float64)
        width = f"ε = {e.item():.3g}" if e.ndim == 0 else f"ε = {np.array2string(e, precision=3)}"
    text = "sign(s)" if eps is None and sw.kind == "sign" else f"{sw.kind}(s/ε), {width}"
    return text + (", implicit" if sw.discretization == "implicit" else "")


def training_law(gains, surrogate, schedule) -> dict:
    """What the gradient steps trained and what every reported number deploys, and whether they
    are the same law (``as_deployed``)."""
    sw = gains.switching if has_switching(gains) else None
    deployed = law_text(sw)
    trained = deployed
    if surrogate is not None and sw is not None:
        trained = law_text(sw.replace(kind=surrogate), (schedule[0], schedule[-1]))
    same = trained == deployed
    text = (
        f"trained as deployed: {deployed}"
        if same
        else f"trained on {trained}; deployed (every reported number): {deployed}"
    )
    return {"trained": trained, "deployed": deployed, "as_deployed": same, "text": text}


def default_width(gains) -> float:
    """The controller's own boundary-layer width (the largest entry; 1.0 without one)."""
    if not has_switching(gains) or gains.switching.eps is None:
        return 1.0
    return float(np.max(np.asarray(gains.switching.eps)))


def width_schedule(eps, steps):
    """ε_k, k = 0 … steps−1, geometric from eps[0] to eps[1] (a number: constant)."""
    if callable(eps):
        return np.asarray([float(eps(k)) for k in range(steps)])
    if np.ndim(eps) == 0:
        return np.full(steps, float(eps))
    a, b = (float(x) for x in eps)
    if steps == 1:
        return np.asarray([b])
    return a * (b / a) ** (np.arange(steps) / (steps - 1))
