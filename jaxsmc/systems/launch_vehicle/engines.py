"""The launch vehicle's eight gimballed engines: allocation and per-engine actuator faults (A).

Engines are ordered as the columns of the allocation matrix ``A = [Q, Q]`` (eq. (1) of paper A, read
as ``δ = Q δ^z + Q δ^x``): ``booster1..booster4`` (δ^z_1..4), then ``core1..core4`` (δ^x_1..4).
The controller's three equivalent channels ``δ = [δφ, δψ, δγ]`` (roll, yaw, pitch) are split over
the engines by the minimum-norm allocation ``δ_eng = A⁺ δ``; each engine then applies its fault

    δ_eng,f = ρ ⊙ δ_eng + θ(t)                     (per-engine form of eq. (7))

and the vehicle feels the equivalent deflection ``δ_f = A δ_eng,f``. A fault-free schedule gives
``δ_f = A A⁺ δ = δ``.

A ``FaultSchedule`` is data: fixed-shape arrays with one slot per engine (kind code, onset time and
the kind's parameters), so thousands of different schedules vmap through one compiled program.
"""

from __future__ import annotations

import dataclasses
import math
import numbers

import jax.numpy as jnp
import numpy as np

from jaxsmc.pytree import (
    check_finite,
    check_integer,
    check_nonnegative,
    check_shape,
    pytree_dataclass,
)
from jaxsmc.sim.fastmath import sincos

__all__ = [
    "ENGINE_NAMES",
    "N_ENGINES",
    "Q",
    "ALLOCATION",
    "ALLOCATION_PINV",
    "NONE",
    "BIAS",
    "LOSS",
    "STUCK",
    "FLOAT",
    "KIND_NAMES",
    "Fault",
    "bias",
    "loss",
    "stuck",
    "floating",
    "FaultSchedule",
    "EngineState",
    "allocate",
    "equivalent",
    "faulted_deflections",
    "engine_step",
]

ENGINE_NAMES = ("booster1", "booster2", "booster3", "booster4", "core1", "core2", "core3", "core4")
N_ENGINES = len(ENGINE_NAMES)

# eq. (1) of paper A: rows are the roll, yaw and pitch equivalent channels.
Q = np.array([[-0.25, -0.25, 0.25, 0.25], [0.5, 0.0, 0.5, 0.0], [0.0, 0.5, 0.0, 0.5]])
ALLOCATION = np.concatenate([Q, Q], axis=1)  # (3, 8)
# A Aᵀ = 2 Q Qᵀ = diag(1/2, 1, 1) (Q's rows are orthogonal): A⁺ = Aᵀ diag(2, 1, 1) in closed form.
ALLOCATION_PINV = ALLOCATION.T * np.array([2.0, 1.0, 1.0])[None, :]  # (8, 3)

# Fault kind codes (one fault per engine).
NONE, BIAS, LOSS, STUCK, FLOAT = 0, 1, 2, 3, 4
KIND_NAMES = ("none", "bias", "loss", "stuck", "float")


def _engine_index(engine) -> int:
    if isinstance(engine, str):
        if engine not in ENGINE_NAMES:
            raise ValueError(f"unknown engine {engine!r}; choose one of {list(ENGINE_NAMES)}")
        return ENGINE_NAMES.index(engine)
    if not _is_whole(engine) or not 0 <= int(engine) < N_ENGINES:
        raise ValueError(
            f"engine must be a name in {list(ENGINE_NAMES)} or an integer index in "
            f"0..{N_ENGINES - 1}, got {engine!r}"
        )
    return int(engine)


def _is_whole(value) -> bool:
    """An int (not a bool), or a float/NumPy number with no fractional part."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        return False
    return math.isfinite(value) and float(value) == int(value)


@dataclasses.dataclass(frozen=True)
class Fault:
    """One engine's fault, as the user writes it (host-side; ``FaultSchedule.of`` packs them).

    Angles in radians, ``freq`` in rad/s, ``onset`` in seconds.
    """

    engine: int
    kind: int
    onset: float
    bias: float = 0.0
    amp: float = 0.0
    freq: float = 0.0
    phase: float = 0.0
    efficiency: float = 1.0

    def __post_init__(self):
        if not _is_whole(self.engine) or not 0 <= int(self.engine) < N_ENGINES:
            raise ValueError(
                f"Fault.engine must be an integer index in 0..{N_ENGINES - 1} "
                f"({', '.join(ENGINE_NAMES)}), got {self.engine!r}"
            )
        if not _is_whole(self.kind) or not BIAS <= int(self.kind) <= FLOAT:
            raise ValueError(
                f"Fault.kind must be an integer code in {BIAS}..{FLOAT} "
                f"(1 bias, 2 loss, 3 stuck, 4 float), got {self.kind!r}"
            )
        object.__setattr__(self, "engine", int(self.engine))
        object.__setattr__(self, "kind", int(self.kind))
        name = f"{KIND_NAMES[self.kind]} fault on {ENGINE_NAMES[self.engine]}"
        for field in ("onset", "bias", "amp", "freq", "phase", "efficiency"):
            value = getattr(self, field)
            if isinstance(value, bool) or not isinstance(value, numbers.Real):
                raise ValueError(f"{name}: {field} must be a number, got {value!r}")
            if not math.isfinite(getattr(self, field)):
                raise ValueError(f"{name}: {field} must be finite, got {getattr(self, field)!r}")
        if self.onset < 0:
            raise ValueError(f"{name}: onset must be >= 0 s, got {self.onset!r}")
        if not 0.0 <= self.efficiency <= 1.0:
            raise ValueError(f"{name}: efficiency must be in [0, 1], got {self.efficiency!r}")


def bias(
    engine,
    deg: float,
    amp_deg: float = 0.0,
    freq: float = 0.0,
    phase: float = 0.0,
    onset: float = 0.0,
) -> Fault:
    """Bias fault θ(t) = deg + amp_deg·sin(freq·t + phase) (degrees; t absolute, as in §3.2)."""
    return Fault(
        _engine_index(engine),
        BIAS,
        float(onset),
        bias=math.radians(deg),
        amp=math.radians(amp_deg),
        freq=float(freq),
        phase=float(phase),
    )


def loss(engine, efficiency: float, onset: float = 0.0) -> Fault:
    """Loss of effectiveness: the engine deflects ``efficiency``·(command) (ρ of eq. (7))."""
    return Fault(_engine_index(engine), LOSS, float(onset), efficiency=float(efficiency))


def stuck(engine, onset: float = 0.0) -> Fault:
    """Lock-in-place: the engine stays at the deflection it held just before ``onset``."""
    return Fault(_engine_index(engine), STUCK, float(onset))


def floating(engine, onset: float = 0.0) -> Fault:
    """Floating actuator: zero effectiveness (ρ = 0), the nozzle no longer follows the command."""
    return Fault(_engine_index(engine), FLOAT, float(onset), efficiency=0.0)


@pytree_dataclass
class FaultSchedule:
    """Per-engine fault slots, shape (8,) each (engine order: ``ENGINE_NAMES``).

    ``kind`` (int: NONE, BIAS, LOSS, STUCK, FLOAT), ``onset`` (s), ``bias``/``amp`` (rad), ``freq``
    (rad/s), ``phase`` (rad), ``efficiency`` (ρ, used by LOSS). A slot is active for t >= onset.
    """

    kind: jnp.ndarray
    onset: jnp.ndarray
    bias: jnp.ndarray
    amp: jnp.ndarray
    freq: jnp.ndarray
    phase: jnp.ndarray
    efficiency: jnp.ndarray

    @classmethod
    def none(cls) -> FaultSchedule:
        """The fault-free schedule."""
        return cls.of()

    @classmethod
    def of(cls, *faults: Fault) -> FaultSchedule:
        """Pack faults (at most one per engine) into a schedule; other engines are fault-free."""
        cols = {
            f.name: np.zeros(N_ENGINES)
            for f in dataclasses.fields(Fault)
            if f.name not in ("engine", "kind")
        }
        cols["efficiency"][:] = 1.0
        kind = np.zeros(N_ENGINES, dtype=np.int32)
        for f in faults:
            if not isinstance(f, Fault):
                raise ValueError(
                    f"FaultSchedule.of takes lv.bias/loss/stuck/floating faults, got {f!r}"
                )
            if kind[f.engine] != NONE:
                raise ValueError(
                    f"engine {ENGINE_NAMES[f.engine]} has two faults; a schedule holds one per "
                    "engine"
                )
            kind[f.engine] = f.kind
            for name in cols:
                cols[name][f.engine] = getattr(f, name)
        return cls(kind=jnp.asarray(kind), **{k: jnp.asarray(v) for k, v in cols.items()})

    def validate(self) -> FaultSchedule:
        for name in ("kind", "onset", "bias", "amp", "freq", "phase", "efficiency"):
            check_shape(f"FaultSchedule.{name}", getattr(self, name), (N_ENGINES,))
        check_finite("FaultSchedule", self)
        check_nonnegative("FaultSchedule.onset", self.onset)
        check_integer("FaultSchedule.kind (fault kind codes)", self.kind)
        kind = np.asarray(self.kind)
        if not np.all((kind >= NONE) & (kind <= FLOAT)):
            raise ValueError(f"FaultSchedule.kind must be in {NONE}..{FLOAT}, got {kind}")
        eff = np.asarray(self.efficiency)
        if not np.all((eff >= 0) & (eff <= 1)):
            raise ValueError(f"FaultSchedule.efficiency must be in [0, 1], got {eff}")
        return self

    def after(self, t_final: float) -> list[str]:
        """'engine kind at onset' for each fault whose onset is at or after ``t_final`` (it never
        acts in a run of that length)."""
        kind, onset = np.asarray(self.kind), np.asarray(self.onset)
        if kind.shape != (N_ENGINES,) or onset.shape != (N_ENGINES,):
            return []
        return [
            f"{ENGINE_NAMES[i]} {KIND_NAMES[int(kind[i])]} at {float(onset[i]):g} s"
            for i in np.flatnonzero((kind != NONE) & (onset >= t_final))
            if NONE <= int(kind[i]) <= FLOAT
        ]

    def describe(self) -> list[str]:
        """One line per faulty engine (host-side, for reports)."""
        out = []
        for i in np.flatnonzero(np.asarray(self.kind) != NONE):
            k = int(np.asarray(self.kind)[i])
            text = f"{ENGINE_NAMES[i]}: {KIND_NAMES[k]} from t = {float(self.onset[i]):g} s"
            if k == BIAS:
                text += f", {math.degrees(float(self.bias[i])):g} deg"
                if float(self.amp[i]) != 0.0:
                    text += (
                        f" + {math.degrees(float(self.amp[i])):g} deg sin("
                        f"{float(self.freq[i]):g} t + {float(self.phase[i]):g})"
                    )
            elif k == LOSS:
                text += f", efficiency {float(self.efficiency[i]):g}"
            out.append(text)
        return out


@pytree_dataclass
class EngineState:
    """Actuator state carried between control samples: each engine's applied deflection (rad) and
    the sample time it was applied (for the rate limit)."""

    deflection: jnp.ndarray
    time: jnp.ndarray


def allocate(delta):
    """Minimum-norm allocation δ_eng = A⁺ δ of the 3 equivalent channels to the 8 engines."""
    return jnp.asarray(ALLOCATION_PINV, dtype=delta.dtype) @ delta


def equivalent(delta_eng):
    """Equivalent channel deflections δ = A δ_eng (eq. (1) with A = [Q, Q])."""
    return jnp.asarray(ALLOCATION, dtype=delta_eng.dtype) @ delta_eng


def _sin(x, fast):
    return sincos(x)[0] if fast else jnp.sin(x)


def faulted_deflections(t, delta_eng, sched: FaultSchedule, fast=False):
    """Per-engine eq. (7): ρ ⊙ δ_eng + θ(t), and the mask of engines locked in place at ``t``;
    ``fast``: the bias faults' sine from ``fastmath.sincos`` (float32; ``LVParams.fast_math``)."""
    kind = jnp.where(t >= sched.onset, sched.kind, NONE)
    rho = jnp.where(kind == LOSS, sched.efficiency, jnp.where(kind == FLOAT, 0.0, 1.0))
    theta = jnp.where(
        kind == BIAS, sched.bias + sched.amp * _sin(sched.freq * t + sched.phase, fast), 0.0
    )
    return rho * delta_eng + theta, kind == STUCK


def engine_step(t, delta, state: EngineState, sched: FaultSchedule, limits=None, fast=False):
    """Command ``delta`` (3 equivalent channels) to the engines at sample time ``t``.

    Returns (δ_f, new state), δ_f = A δ_eng,f the equivalent deflection the vehicle feels.
    ``limits`` = (max_deflection, max_rate) applies each engine's gimbal stop and slew-rate limit to
    its (faulted) motion since the previous sample; None: ideal actuators (the paper's).
    A locked engine keeps the deflection it had at the previous sample, i.e. the last one before
    the onset. ``fast``: see ``faulted_deflections``.
    """
    target, locked = faulted_deflections(t, allocate(delta), sched, fast)
    if limits is not None:
        max_deflection, max_rate = limits
        step = max_rate * (t - state.time)
        target = jnp.clip(
            state.deflection + jnp.clip(target - state.deflection, -step, step),
            -max_deflection,
            max_deflection,
        )
    applied = jnp.where(locked, state.deflection, target)
    return equivalent(applied), EngineState(applied, jnp.asarray(t, applied.dtype))
