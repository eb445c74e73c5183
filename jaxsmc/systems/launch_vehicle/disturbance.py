"""Disturbance torque D(t) of the launch vehicle's eq. (4) (paper A), N·m on [roll, yaw, pitch].

Three parts, summed:

- the paper's sinusoid ``D = 0.05 [sin t, cos 2t, sin 3t]`` (§3), written as ``amp ⊙ sin(freq t +
  phase)``; always on (its default amplitude is the paper's);
- propellant sloshing (paper A names it, does not model it): the free response of the dominant
  (first) slosh mode, ``e^{−ζ w t} (a_s ⊙ sin w t + a_c ⊙ cos w t)``: one frequency w and damping ζ,
  in-phase and quadrature amplitudes per axis (amplitude a and phase φ: a_s = a cos φ,
  a_c = a sin φ). Magnitude: a slosh mass m_s ≈ 10 t oscillating with amplitude A ≈ 5 cm at
  ≈ 0.7 Hz pushes the tank wall with m_s w² A ≈ 10 kN; on a 10-20 m arm from the centre of mass that
  is 1-2·10⁵ N·m about pitch and yaw (none about roll). Baffled tanks damp at ζ ≈ 0.01-0.03;
- aerodynamic moment ``q(t) S d [C_m + C_s ⊙ sin w_g t + C_c ⊙ cos w_g t]`` (gusts) with a
  dynamic-pressure pulse ``q(t) = q_max (1 − τ²)²`` for |τ| < 1, τ = (t − t_q)/w_q, else 0: zero
  at lift-off when w_q ≤ t_q, peaking at max-q (25-40 kPa for large launchers, 50-70 s into the
  flight), and a polynomial (no transcendental per RK4 stage). S and d are those of a 5 m core; the
  steady moment coefficient C_m comes from wind shear (C_Nα ≈ 2.5 /rad at α ≈ 2°, centre of
  pressure ~1.5 d ahead of the centre of mass: C_m ≈ 0.1 about pitch/yaw; roll asymmetry
  C_l ~ 10⁻³); gusts are one harmonic (in-phase/quadrature per axis). At max-q that is
  ≈ 3·10⁵-5·10⁵ N·m about pitch/yaw, about 1 % of the pitch channel's control authority per radian
  (3.6·10⁷ N·m/rad), i.e. under one degree of equivalent deflection.

One slosh and one gust frequency in in-phase/quadrature form cost one sin and one cos each for
all three axes: transcendentals dominate this plant's cost per RK4 stage.
Sloshing and aerodynamics are switched by static flags (default off, the paper's case), so the
paper's scenario pays for none of their transcendentals; the Monte-Carlo sampler switches them on.
"""

from __future__ import annotations

import dataclasses
import math

import jax.numpy as jnp

from jaxsmc.pytree import (
    check_finite,
    check_nonnegative,
    check_positive,
    check_shape,
    pytree_dataclass,
    static_field,
)
from jaxsmc.sim.fastmath import sincos
from jaxsmc.sim.fusion import materialize

__all__ = ["Disturbance", "torque", "torques"]


def _vec(*values):
    return dataclasses.field(default_factory=lambda: jnp.asarray(values, dtype=float))


@pytree_dataclass
class Disturbance:
    """Parameters of D(t) (N·m; frequencies rad/s; phases rad; times s)."""

    amp: jnp.ndarray = _vec(0.05, 0.05, 0.05)
    freq: jnp.ndarray = _vec(1.0, 2.0, 3.0)
    phase: jnp.ndarray = _vec(0.0, math.pi / 2, 0.0)  # cos 2t = sin(2t + π/2)
    slosh_sin: jnp.ndarray = _vec(0.0, 1.0e5, 1.0e5)
    slosh_cos: jnp.ndarray = _vec(0.0, 0.0, 0.0)
    slosh_freq: float = 2 * math.pi * 0.7
    slosh_damping: float = 0.02
    q_max: float = 35.0e3
    t_max_q: float = 55.0
    q_width: float = 45.0
    ref_area: float = math.pi * 2.5**2
    ref_length: float = 5.0
    cm: jnp.ndarray = _vec(0.002, 0.1, 0.1)
    gust_sin: jnp.ndarray = _vec(0.0, 0.03, 0.03)
    gust_cos: jnp.ndarray = _vec(0.0, 0.0, 0.0)
    gust_freq: float = 1.0
    slosh: bool = static_field(False)
    aero: bool = static_field(False)

    def validate(self) -> Disturbance:
        check_finite("Disturbance", self)
        for name in (
            "amp",
            "freq",
            "phase",
            "slosh_sin",
            "slosh_cos",
            "cm",
            "gust_sin",
            "gust_cos",
        ):
            check_shape(f"Disturbance.{name}", getattr(self, name), (3,))
        for name in ("freq", "slosh_freq", "gust_freq", "slosh_damping", "q_max"):
            check_nonnegative(f"Disturbance.{name}", getattr(self, name))
        for name in ("q_width", "ref_area", "ref_length"):
            check_positive(f"Disturbance.{name}", getattr(self, name))
        return self


def _mix(a_sin, a_cos, sin, cos):
    """a_sin ⊙ sin + a_cos ⊙ cos: one harmonic from its in-phase and quadrature amplitudes."""
    return a_sin * sin + a_cos * cos


def _sinusoid(t, d: Disturbance):
    """The paper's sinusoid amp ⊙ sin(freq t + phase)."""
    return d.amp * jnp.sin(d.freq * t + d.phase)


def _aero_gain(t, d: Disturbance):
    """q(t) S d: the dynamic-pressure pulse times the reference area and length."""
    tau = (t - d.t_max_q) / d.q_width
    q = d.q_max * jnp.square(jnp.maximum(1.0 - tau * tau, 0.0))
    return q * d.ref_area * d.ref_length


def torque(t, d: Disturbance):
    """D(t) of eq. (4) (N·m, (3,)): the paper's sinusoid + optional sloshing and aerodynamics."""
    out = _sinusoid(t, d)
    if d.slosh:
        w = d.slosh_freq
        decay = jnp.exp(-d.slosh_damping * w * t)
        out = out + decay * _mix(d.slosh_sin, d.slosh_cos, jnp.sin(w * t), jnp.cos(w * t))
    if d.aero:
        w = d.gust_freq
        coeff = d.cm + _mix(d.gust_sin, d.gust_cos, jnp.sin(w * t), jnp.cos(w * t))
        out = out + _aero_gain(t, d) * coeff
    return out


def _rotate(s0, c0, w, o):
    """(sin w(t + δ), cos w(t + δ)) from (sin wt, cos wt) by angle addition."""
    if o == 0.0:
        return s0, c0
    so, co = jnp.sin(w * o), jnp.cos(w * o)
    return s0 * co + c0 * so, c0 * co - s0 * so


def torques(t, offsets, d: Disturbance):
    """D(t + δ) for each δ of ``offsets`` (the integrator's stage offsets), equal to
    ``torque(t + δ, d)`` up to rounding: the slosh and gust harmonics by angle addition and the
    slosh decay as e^(−ζw(t+δ)) = e^(−ζwt) e^(−ζwδ). A step evaluates their transcendentals once,
    at t, into buffers that every stage reads (``materialize``: fused into each stage's kernel
    they were evaluated once per stage again); those of wδ and ζwδ do not change over a run, and
    XLA hoists them out of the loop. In float32 each pair at t comes from ``fastmath.sincos``.
    ``LVParams.fast_math`` selects this form (``launch_vehicle.stage_forcing``)."""
    rate = -d.slosh_damping * d.slosh_freq
    base = {}
    if d.slosh:
        base["slosh"] = (jnp.exp(rate * t), *sincos(d.slosh_freq * t))
    if d.aero:
        base["gust"] = sincos(d.gust_freq * t)
    if base:
        base = materialize(base, t)
    out = []
    for o in offsets:
        s = t + o
        torque = _sinusoid(s, d)
        if d.slosh:
            decay, s0, c0 = base["slosh"]
            e = decay if o == 0.0 else decay * jnp.exp(rate * o)
            torque = torque + e * _mix(d.slosh_sin, d.slosh_cos, *_rotate(s0, c0, d.slosh_freq, o))
        if d.aero:
            sn, cs = _rotate(*base["gust"], d.gust_freq, o)
            torque = torque + _aero_gain(s, d) * (d.cm + _mix(d.gust_sin, d.gust_cos, sn, cs))
        out.append(torque)
    return out
