"""The switching function of every sliding-mode law: the paper's sign, a boundary layer, or tanh.

A ``Switching`` is part of a controller's gains (``gains.switching``): ``kind`` is static (it
selects the law, so changing it compiles a new program), ``eps`` is a leaf (a width that can be
annealed, dispersed, batched and differentiated; changing it never recompiles).

- ``"sign"``: sign(s), the papers' law (the default; ``eps`` unused). Its derivative is 0: the
  discontinuity carries no gradient, so gains tuned by gradient need one of the other two.
- ``"sat"``: the boundary layer clip(s/ε, −1, 1).
- ``"tanh"``: tanh(s/ε), smooth everywhere (the gradient surrogate).

``discretization`` (static) says how the sampled law realises the switching:

- ``"explicit"`` (the default, the papers'): the switching is evaluated at the sample, sw(s_k),
  and held over the control period (sample and hold, forward Euler of the integral terms).
- ``"implicit"``: backward Euler of the law on the controller's nominal prediction of s one
  control period ahead: the selection of Sgn(s_{k+1}) (or sw(s_{k+1}) for sat/tanh) that is
  consistent with that prediction (``jaxsmc.controllers.implicit``; Acary & Brogliato 2010,
  Brogliato, Polyakov & Efimov 2020). Removes the numerical chattering of the sampled law; the
  controllers call ``implicit.first_order`` / ``implicit.super_twisting`` instead of ``switch``.

``switch(s, sw)`` replaces every sign(s) of a law and ``sig(s, p, sw)`` = |s|^p·switch(s) every
|s|^p sign(s) term, integral terms (ν̇ = −α sign(s), ż = sign(s)) included. ``with_switching``
sets the switching of any sliding-mode gains.

``unread(gains)`` lists the switching fields the law does not read — ``eps`` of the sign law,
``observer`` outside the implicit super-twisting laws (a gains class whose implicit law has the
predictor says so with the class attribute ``reads_observer = True``) — so that a setting of one
is refused rather than run without effect.

``jnp.sqrt(|s|)`` has an infinite derivative at 0 and ``s / |s|`` is 0/0; under ``jax.grad`` either
poisons a whole batch with NaN. The "double where" in ``sig`` keeps the untaken branch's argument
away from the singularity, so both the value and the gradient stay finite at s = 0.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmc.pytree import (
    check_choice,
    check_nonnegative,
    check_positive,
    pytree_dataclass,
    static_field,
)

__all__ = [
    "Switching",
    "KINDS",
    "DISCRETIZATIONS",
    "SIGN",
    "switch",
    "sig",
    "with_switching",
    "unread",
]

#: The switching laws ``Switching.kind`` accepts.
KINDS = ("sign", "sat", "tanh")
#: How a sampled law realises its switching (``Switching.discretization``).
DISCRETIZATIONS = ("explicit", "implicit")


@pytree_dataclass
class Switching:
    """Which function replaces sign(s): ``kind`` ∈ ``KINDS`` (static) and the width ``eps`` (ε,
    in the units of s; a scalar or one per channel; a leaf) of ``"sat"`` and ``"tanh"``;
    ``discretization`` ∈ ``DISCRETIZATIONS`` (static): ``"explicit"`` (sample and hold, the
    papers') or ``"implicit"`` (backward Euler on the nominal prediction of s).

    ``eps`` may be None for ``"sign"``, which does not use it; the controllers' default gains
    carry a width suited to their plant, so switching the kind alone is enough.

    ``observer`` (a leaf, in [0, 1]; None: ``implicit.OBSERVER_GAIN`` = 0.25) is the gain g of
    the implicit super-twisting laws' reconstruction of the perturbation (``jaxsmc.controllers.
    implicit``): g > 0 gives |s| = O(h²); g = 0 is the plain nominal prediction, O(h), which does
    not wind up when an actuator limit keeps the command from being applied. Unused otherwise.

    The discretization lives here, with the kind, because it is a property of how the switching
    is realised, not of any one law: every sliding-mode gains class already carries a
    ``switching``, so every controller, ``with_switching`` and ``--set`` get it without a new
    field anywhere, and each of the 3 × 2 combinations (kind, discretization) is well defined.
    """

    kind: str = static_field("sign")
    eps: Any = None
    discretization: str = static_field("explicit")
    observer: Any = None

    def validate(self, name: str = "Switching", channels: int | None = None):
        """Refuse an unknown kind, a missing or non-positive width; ``channels``: eps must be a
        scalar or have that many entries. ``name`` prefixes the field names in the message."""
        check_choice(f"{name}.kind", self.kind, KINDS)
        check_choice(f"{name}.discretization", self.discretization, DISCRETIZATIONS)
        if self.observer is not None:
            check_nonnegative(f"{name}.observer", self.observer)
            if not isinstance(self.observer, jax.core.Tracer) and np.any(
                np.asarray(self.observer) > 1
            ):
                raise ValueError(f"{name}.observer must be <= 1, got {self.observer!r}")
        if self.eps is None:
            if self.kind != "sign":
                raise ValueError(f"{name}.eps must be given (> 0) for kind {self.kind!r}, got None")
            return self
        check_positive(f"{name}.eps", self.eps)
        shape = np.shape(self.eps)
        if channels is not None and shape not in ((), (channels,)):
            raise ValueError(
                f"{name}.eps must be a number or have shape ({channels},) (one per channel), "
                f"got shape {shape}"
            )
        return self


def switch(s, sw: Switching):
    """sign(s), clip(s/ε, −1, 1) or tanh(s/ε) as ``sw.kind`` says; finite value and gradient
    everywhere, s = 0 included (sign: derivative 0).

    Only for the explicit discretisation: an implicit switching has no value at s_k alone (it
    is the selection at the predicted s⁺, ``jaxsmc.controllers.implicit``). A controller that
    evaluates it here has no implicit law, and is told so rather than silently run explicitly.
    """
    if sw.discretization != "explicit":
        raise ValueError(
            f"switching discretization {sw.discretization!r} is not available for this "
            "controller: its law evaluates sign(s) at the sample (explicit only); the built-in "
            "controllers with an implicit law are smc, smc-bl, sta, adaptive-sta (paper A) and "
            "sosmc, asmc, asosmc (paper D)"
        )
    if sw.kind == "sat":
        return jnp.clip(s / sw.eps, -1.0, 1.0)
    if sw.kind == "tanh":
        return jnp.tanh(s / sw.eps)
    if sw.kind == "sign":
        return jnp.sign(s)
    check_choice("Switching.kind", sw.kind, KINDS)


def _abs_pow(s, p):
    """|s|^p, 0 at s = 0 with a finite derivative (0) there for p > 0."""
    a = jnp.abs(s)
    nz = a > 0
    safe = jnp.where(nz, a, 1.0)
    return jnp.where(nz, jnp.sqrt(safe) if p == 0.5 else safe**p, 0.0)


#: The papers' switching, sign(s) (the default of every sliding-mode law).
SIGN = Switching()


def sig(s, p, sw: Switching = SIGN):
    """|s|^p · switch(s, sw): the |s|^p sign(s) term of super-twisting laws (sig(s)^p for the
    default sign switching); finite value and gradient at s = 0 for p > 0."""
    return _abs_pow(s, p) * switch(s, sw)


def unread(gains, prefix: str = "gains") -> dict[str, str]:
    """{path: why} of the switching fields of ``gains`` (nested gains included, e.g. a cascade's
    loops) that the law does not read: ``eps`` under ``"sign"``; ``observer`` unless the
    discretization is implicit and the gains class declares ``reads_observer = True`` (the
    implicit super-twisting laws' predictor). Paths as ``--set`` writes them
    (``gains.switching.eps``)."""
    if not dataclasses.is_dataclass(gains):
        return {}
    out = {}
    for f in dataclasses.fields(gains):
        v, path = getattr(gains, f.name), f"{prefix}.{f.name}"
        if isinstance(v, Switching):
            law = type(gains).__name__
            if v.kind == "sign":
                out[f"{path}.eps"] = (
                    f"the sign law of {law} has no width (eps is read by sat and tanh: set "
                    "switching=sat or tanh too)"
                )
            if v.discretization != "implicit":
                out[f"{path}.observer"] = (
                    f"{law}'s switching is explicit, and only an implicit super-twisting law "
                    "reads the observer (set discretization=implicit too)"
                )
            elif not getattr(type(gains), "reads_observer", False):
                out[f"{path}.observer"] = (
                    f"the implicit law of {law} has no observer (only the implicit "
                    "super-twisting laws reconstruct the perturbation)"
                )
        elif dataclasses.is_dataclass(v):
            out.update(unread(v, path))
    return out


def with_switching(
    gains, kind: str | None = None, eps=None, discretization: str | None = None, observer=None
):
    """``gains`` with its switching set to ``kind``, ``eps``, ``discretization`` and/or
    ``observer`` (None keeps the current one).

    A scalar ``eps`` given for gains whose width is per channel is broadcast to that shape, so the
    gains keep their leaf shapes. Raises ValueError when ``gains`` has no ``switching`` field (a
    controller that is not a sliding-mode law, e.g. the MPC), or for an unknown kind or a width
    that is not > 0.
    """
    names = {f.name for f in dataclasses.fields(gains)} if dataclasses.is_dataclass(gains) else ()
    if "switching" not in names:
        # a composite (a cascade's CascadeGains): every loop that has a switching gets it
        parts = {
            n: getattr(gains, n)
            for n in names
            if dataclasses.is_dataclass(getattr(gains, n))
            and "switching" in {f.name for f in dataclasses.fields(getattr(gains, n))}
        }
        if parts:
            return gains.replace(
                **{
                    n: with_switching(g, kind, eps, discretization, observer)
                    for n, g in parts.items()
                }
            )
        what = "switching nor discretization" if discretization is not None else "switching"
        raise ValueError(
            f"{type(gains).__name__} has no {what}: its controller is not a sliding-mode law "
            "(switching applies to smc, smc-bl, sta, adaptive-sta, sosmc, asmc, asosmc, fannc "
            "and tvhosm; the implicit discretisation to the first seven)"
        )
    old = gains.switching
    if eps is not None and old.eps is not None and np.ndim(eps) == 0 and np.ndim(old.eps) > 0:
        eps = jnp.broadcast_to(jnp.asarray(eps), np.shape(old.eps))
    new = Switching(
        kind=old.kind if kind is None else kind,
        eps=old.eps if eps is None else eps,
        discretization=old.discretization if discretization is None else discretization,
        observer=old.observer if observer is None else observer,
    ).validate(f"{type(gains).__name__}.switching")
    return gains.replace(switching=new)
