"""6-DOF reentry of a reusable launch vehicle (RLV), paper C eqs. (1)-(15), (47), Table 1.

English units as the paper: ft, slug, s, lbf, rad inside (degrees only at the edges, e.g. the
constants ``X0_DEG``). State x (12,), order ``STATE_NAMES``:

    (h [ft], θ longitude, φ latitude, V [ft/s], γ flight-path angle, χ heading (from north,
     positive to the east), α angle of attack, β sideslip, σ bank, p, q, r body rates [rad/s])

The altitude h, not the radius, is the state (float32: ulp(2.6e5 ft) = 0.03 ft, ulp(RE) = 2 ft).
Input u = M = (Mx, My, Mz) (ft·lbf), the body moments (the paper leaves surface allocation open).

Translational motion, eqs. (1)-(6): Vinh's equations of a point mass over a rotating spherical
Earth (relative velocity V, heading χ from north, r = RE + h, g = μ/r²):

    ḣ = V sin γ,   θ̇ = V cos γ sin χ / (r cos φ),   φ̇ = V cos γ cos χ / r,
    V̇ = −D/m − g sin γ + Ω² r cos φ (sin γ cos φ − cos γ sin φ cos χ),
    γ̇ = L cos σ/(mV) + (V/r − g/V) cos γ + 2Ω cos φ sin χ + Ω² r cos φ (cos γ cos φ
         + sin γ sin φ cos χ)/V,
    χ̇ = L sin σ/(mV cos γ) + (V/r) cos γ sin χ tan φ − 2Ω (tan γ cos φ cos χ − sin φ)
         + Ω² r sin φ cos φ sin χ/(V cos γ).

The paper's text calls φ the latitude and θ the longitude but its eqs. (2)-(6) use them the other
way round (its θ̇ has no 1/cos, its V̇ has cos θ); the equations above are the paper's (and Betts')
with the standard names. Ω = 0 gives the non-rotating Earth. Exponential atmosphere (17)
ρ = ρ0 e^{−k h}; q = ρ V²/2; L = q S C_L, D = q S C_D, C_L = C_L0 + C_Lα α,
C_D = C_D0 + C_Dα α + C_Dα2 α² (α in rad; Table 1 = Betts' Space Shuttle data converted from
degrees). β does not enter the forces: Table 1 has no side force and no β-dependence, and lift and
drag act in the wind frame, which σ alone fixes; β only orients the body.

Frames (used for the kinematics and checked against direction-cosine matrices in the tests): the
local NED frame L at (θ, φ); the velocity frame V = R_y(γ) R_z(χ) L; the wind frame
W = R_x(σ) V; the body frame B = R_y(α) R_z(−β) W (R_i passive elementary rotations). Lift acts
along −z_W, drag along −x_W: σ > 0 tilts the lift to the right and turns the heading to the east
(the +L sin σ of eq. (6)). (p, q, r) is the body's angular velocity relative to inertial space, in
body axes.

Rotational motion, eqs. (7)-(9), for a full inertia tensor J (3×3, symmetric positive definite;
the paper's Ixz enters as J[0, 2] = J[2, 0] = −Ixz):  ω̇ = J_t⁻¹(M + ΔD(t) − ω × J_t ω),
J_t = J + ΔJ the truth (ΔJ = 0.1 J, Table 1), J the controller's model. ΔD of eq. (47).

Attitude kinematics, eqs. (10)-(12), derived from the frame chain above with
ω_V = ω_{V/I} in V axes (Λ = θ̇ + Ω):

    ω_V = (−χ̇ sγ − φ̇ sχ cγ + Λ(cφ cχ cγ + sφ sγ),  γ̇ − φ̇ cχ − Λ cφ sχ,
           χ̇ cγ − φ̇ sχ sγ + Λ(cφ cχ sγ − sφ cγ)),
    a2 = ω_V,2 cσ + ω_V,3 sσ,  a3 = −ω_V,2 sσ + ω_V,3 cσ,
    α̇ = q − tan β (p cα + r sα) − a2/cos β,
    β̇ = p sα − r cα + a3,
    σ̇ = (p cα + r sα)/cos β + a2 tan β − ω_V,1   (= p cα cβ + q sβ + r sα cβ − α̇ sβ − ω_V,1).

The paper's (10) and (12) are these with σ → −σ (and (11)'s Λ-terms have the sign opposite to its
own (10)); with the paper's translational (5)-(6) as printed (and Betts') only this sign makes the
6-DOF model consistent, so σ here is the σ of eqs. (5)-(6) throughout.

Outputs, eqs. (13)-(15): Q̇ = (h0 + h1 α + h2 α² + h3 α³) C ρ^N V^M (BTU/ft²/s) with α in RAD:
Table 1's h1..h3 are Betts' per-degree coefficients times 180/π, 180²/π², 180³/π³ and
C = 17 700 · 10^{−4·3.07} (checked in the tests); q = ρ V²/2 (lbf/ft²; the paper's "slug/ft²" is a
unit slip); n = √(L² + D²)/(m g0), g0 = 32.174049 ft/s² (the standard gravity that turns Betts'
203 000 lb into m = 6309 slug).

Inertia (eq. 47) as printed, diag(1 997 922, 276 629 966.8, 28 383 800) slug ft², is the default,
but the middle value is almost certainly damaged: a rigid body's principal moments obey
Iyy ≤ Ixx + Izz (= 3.04e7 here, against 2.77e8), and a slender vehicle has Iyy ≈ Izz
(``INERTIA_GUESS`` = 27 662 996.68, the printed digits with the decimal point moved, is offered
as a guess only). ``physical_inertia`` tests the triangle inequality; ``validate()`` does not
enforce it, so the paper's value stays usable.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxsmc.pytree import (
    check_finite,
    check_nonnegative,
    check_positive,
    pytree_dataclass,
    static_field,
)
from jaxsmc.sim.fastmath import sincos
from jaxsmc.sim.fusion import materialize
from jaxsmc.sim.linalg import cross, inv3, mv

__all__ = [
    "STATE_NAMES",
    "TRANSLATIONAL_NAMES",
    "ATTITUDE_NAMES",
    "INPUT_NAMES",
    "PATH_NAMES",
    "UNITS",
    "SI_UNITS",
    "MU",
    "RE",
    "OMEGA",
    "AREA",
    "MASS",
    "RHO0",
    "K_ATM",
    "G0",
    "INERTIA",
    "INERTIA_GUESS",
    "DI_FRACTION",
    "DIST_AMP",
    "QDOT_MAX",
    "QBAR_MAX",
    "N_MAX",
    "PATH_LIMITS",
    "X0",
    "X0_DEG",
    "TAEM_ALTITUDE",
    "TAEM_SPEED",
    "TAEM_GAMMA",
    "H_MAX",
    "ALPHA_BOUND",
    "BETA_BOUND",
    "LAT_BOUND",
    "RATE_BOUND",
    "Params",
    "physical_inertia",
    "density",
    "dynamic_pressure",
    "aero_coefficients",
    "aero_forces",
    "gravity",
    "translational",
    "kinematics_matrix",
    "attitude_rate",
    "attitude_affine",
    "disturbance",
    "true_inertia",
    "rotational",
    "dynamics",
    "heating_rate",
    "load_factor",
    "path",
    "within_bounds",
    "to_si",
]

STATE_NAMES = ("h", "lon", "lat", "V", "gamma", "chi", "alpha", "beta", "sigma", "p", "q", "r")
TRANSLATIONAL_NAMES = STATE_NAMES[:6]
ATTITUDE_NAMES = ("alpha", "beta", "sigma")
INPUT_NAMES = ("Mx", "My", "Mz")
PATH_NAMES = ("heating_rate", "dynamic_pressure", "load_factor")

# -- Table 1 (English units) ---------------------------------------------------------------------
MU = 1.4076539e16  # ft³/s²
RE = 20902900.0  # ft
OMEGA = 7.2722e-5  # rad/s
AREA = 2690.0  # ft²
MASS = 6309.0  # slug
RHO0 = 0.002378  # slug/ft³
K_ATM = 4.20168e-5  # 1/ft
#: Standard gravity (ft/s²) of the load factor n = √(L² + D²)/(m g0).
G0 = 32.174049
#: Eq. (47) as printed (slug ft²); the middle value is flagged (module docstring).
INERTIA = ((1997922.0, 0.0, 0.0), (0.0, 276629966.8, 0.0), (0.0, 0.0, 28383800.0))
#: A guess at the undamaged eq. (47) (Iyy's decimal point moved one place); not the default.
INERTIA_GUESS = ((1997922.0, 0.0, 0.0), (0.0, 27662996.68, 0.0), (0.0, 0.0, 28383800.0))
DI_FRACTION = 0.1
#: Amplitude of ΔD of eq. (47) on each axis (ft·lbf).
DIST_AMP = 1.0e6

#: Path limits (paper C §3.1): heating rate (BTU/ft²/s), dynamic pressure (lbf/ft²), load factor.
QDOT_MAX = 200.0
QBAR_MAX = 280.0
N_MAX = 2.5
PATH_LIMITS = {"heating_rate": QDOT_MAX, "dynamic_pressure": QBAR_MAX, "load_factor": N_MAX}

#: Initial state (paper C §4.1; MODELS.md), degrees for the angles.
X0_DEG = {
    "h": 260000.0,
    "lon": 0.0,
    "lat": 0.0,
    "V": 24061.0,
    "gamma": -1.064,
    "chi": 0.0,
    "alpha": 12.60,
    "beta": -11.46,
    "sigma": -57.29,
    "p": 0.0,
    "q": 0.0,
    "r": 0.0,
}
_ANGLES = ("lon", "lat", "gamma", "chi", "alpha", "beta", "sigma")
#: The initial state in the model's units (ft, ft/s, rad, rad/s), float64 NumPy (12,).
X0 = np.array(
    [math.radians(X0_DEG[n]) if n in _ANGLES else X0_DEG[n] for n in STATE_NAMES], dtype=np.float64
)
#: TAEM interface (Betts; the paper's §3.1 prints v = 25 000 ft/s, a typo for 2 500).
TAEM_ALTITUDE = 80000.0
TAEM_SPEED = 2500.0
TAEM_GAMMA = math.radians(-5.0)

#: within_bounds: 0 <= h <= H_MAX (ft), V > 0, |γ| < 90°, |α| < ALPHA_BOUND, |β| < BETA_BOUND,
#: |φ| < LAT_BOUND (rad; cos φ and cos β divide), |p|, |q|, |r| < RATE_BOUND (rad/s).
H_MAX = 400000.0
ALPHA_BOUND = math.radians(90.0)
BETA_BOUND = math.radians(60.0)
LAT_BOUND = math.radians(85.0)
RATE_BOUND = 20.0

# -- units ---------------------------------------------------------------------------------------
#: English (model) unit of every named quantity.
UNITS = {
    "h": "ft",
    "lon": "rad",
    "lat": "rad",
    "V": "ft/s",
    "gamma": "rad",
    "chi": "rad",
    "alpha": "rad",
    "beta": "rad",
    "sigma": "rad",
    "p": "rad/s",
    "q": "rad/s",
    "r": "rad/s",
    "Mx": "ft*lbf",
    "My": "ft*lbf",
    "Mz": "ft*lbf",
    "heating_rate": "BTU/ft^2/s",
    "dynamic_pressure": "lbf/ft^2",
    "load_factor": "1",
    "lift": "lbf",
    "drag": "lbf",
    "disturbance": "ft*lbf",
    "mass": "slug",
    "area": "ft^2",
    "density": "slug/ft^3",
    "inertia": "slug*ft^2",
    "mu": "ft^3/s^2",
    "time": "s",
}
_FT = 0.3048
_LBF = 4.4482216152605
_SLUG = _LBF / _FT
_BTU = 1055.05585262  # J, International Table
#: English unit -> (SI unit, factor): value_SI = factor · value.
SI_UNITS = {
    "ft": ("m", _FT),
    "ft/s": ("m/s", _FT),
    "rad": ("rad", 1.0),
    "rad/s": ("rad/s", 1.0),
    "ft*lbf": ("N*m", _FT * _LBF),
    "BTU/ft^2/s": ("W/m^2", _BTU / _FT**2),
    "lbf/ft^2": ("Pa", _LBF / _FT**2),
    "1": ("1", 1.0),
    "lbf": ("N", _LBF),
    "slug": ("kg", _SLUG),
    "ft^2": ("m^2", _FT**2),
    "slug/ft^3": ("kg/m^3", _SLUG / _FT**3),
    "slug*ft^2": ("kg*m^2", _SLUG * _FT**2),
    "ft^3/s^2": ("m^3/s^2", _FT**3),
    "s": ("s", 1.0),
}


def _unit(name: str) -> tuple[str, float]:
    if name not in UNITS:
        raise ValueError(f"unknown quantity {name!r}; known: {sorted(UNITS)}")
    return SI_UNITS[UNITS[name]]


def to_si(name_or_names, values):
    """Convert ``values`` of the named quantity (a ``UNITS`` key) from the model's English units
    to SI: returns ``(values_si, unit_si)``. With a sequence of names, the last axis of ``values``
    runs over them (e.g. a (T, 12) trajectory with ``STATE_NAMES``) and ``unit_si`` is a tuple.
    Angles stay in rad. NumPy in, NumPy out; JAX arrays (and tracers) stay JAX."""
    if isinstance(values, (list, tuple)):
        values = np.asarray(values, dtype=float)
    if isinstance(name_or_names, str):
        unit, factor = _unit(name_or_names)
        return values * factor, unit
    names = tuple(name_or_names)
    pairs = [_unit(n) for n in names]
    if np.shape(values)[-1:] != (len(names),):
        raise ValueError(
            f"to_si: values' last axis must have length {len(names)} (the names), "
            f"got shape {np.shape(values)}"
        )
    factors = np.array([f for _, f in pairs]).reshape((1,) * (np.ndim(values) - 1) + (-1,))
    return values * factors, tuple(u for u, _ in pairs)


# -- parameters ----------------------------------------------------------------------------------
def _mat(rows):
    return dataclasses.field(default_factory=lambda: jnp.array(rows, dtype=float))


def _vec(*values):
    return dataclasses.field(default_factory=lambda: jnp.array(values, dtype=float))


def _concrete(v):
    if isinstance(v, jax.core.Tracer):
        return None
    return np.asarray(v, dtype=float)


def _fmt(v) -> str:
    a = np.asarray(v)
    return repr(a.item()) if a.size == 1 else np.array2string(a, threshold=9)


def _check_spd(name: str, J) -> None:
    arr = _concrete(J)
    if arr is None:
        return
    if arr.shape != (3, 3):
        raise ValueError(f"{name} must have shape (3, 3), got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {_fmt(arr)}")
    scale = max(np.abs(arr).max(), 1e-300)
    if np.abs(arr - arr.T).max() > 1e-6 * scale:
        raise ValueError(f"{name} must be symmetric, got {_fmt(arr)}")
    eig = np.linalg.eigvalsh(0.5 * (arr + arr.T))
    if not eig.min() > 0:
        raise ValueError(
            f"{name} must be positive definite, got {_fmt(arr)} (eigenvalues {_fmt(eig)})"
        )


def physical_inertia(J) -> bool:
    """True when the principal moments of ``J`` obey the triangle inequality I1 <= I2 + I3 (every
    rigid body does). False for the paper's printed eq. (47)."""
    eig = np.linalg.eigvalsh(np.asarray(J, dtype=float))
    return bool(np.all(eig > 0) and 2.0 * eig.max() <= eig.sum() * (1.0 + 1e-12))


@pytree_dataclass
class Params:
    """Table 1 (English units) and eq. (47).

    Earth: ``mu`` (ft³/s²), ``RE`` (ft), ``Omega`` (rad/s; 0 = non-rotating). Vehicle: ``S`` (ft²),
    ``m`` (slug). Atmosphere ρ = ``rho0`` e^{−``k`` h} (slug/ft³, 1/ft; ``rho0`` = 0 is vacuum).
    Aerodynamics (α in rad): ``CL0``, ``CLa``, ``CD0``, ``CDa``, ``CDa2``. Heating (eq. 13):
    ``heat_poly`` (h0, h1, h2, h3) (α in rad), ``heat_C``, ``heat_N``, ``heat_M``. ``g0`` (ft/s²)
    of the load factor. ``inertia`` J (3, 3) slug ft², the controller's model (eq. 47 printed; see
    the module docstring); ``dI`` ΔJ (3, 3), the truth is J + ΔJ (Table 1: 0.1 J; change both
    with ``with_inertia``). ``dist_amp`` (3,) ft·lbf: ΔD_i(t) = dist_amp_i [1 + sin(πt/125) +
    sin(πt/250)] (eq. 47; 0 switches it off). ``fast_math`` (static, default True): the sin and
    cos of the attitude and flight-path angles from one range reduction and two polynomials in
    float32 (``jaxsmc.sim.fastmath.sincos``, within 2·2⁻²⁴ of the exact values; on this loop's
    angles mostly the same bits as ``jnp.sin``/``jnp.cos``, which ``fast_math=False`` uses):
    +24 % on the reentry loop against ``False`` (docs/performance.md, "Performance II", round
    4). Float64 is unaffected.
    """

    mu: float = MU
    RE: float = RE
    Omega: float = OMEGA
    S: float = AREA
    m: float = MASS
    rho0: float = RHO0
    k: float = K_ATM
    CL0: float = -0.207
    CLa: float = 1.676
    CD0: float = 0.0785
    CDa: float = -0.3529
    CDa2: float = 2.04
    heat_poly: jnp.ndarray = _vec(1.067, -1.101, 0.6988, -0.1903)
    heat_C: float = 9.289e-9
    heat_N: float = 0.5
    heat_M: float = 3.07
    g0: float = G0
    inertia: jnp.ndarray = _mat(INERTIA)
    dI: jnp.ndarray = _mat((DI_FRACTION * np.asarray(INERTIA)).tolist())
    dist_amp: jnp.ndarray = _vec(DIST_AMP, DIST_AMP, DIST_AMP)
    fast_math: bool = static_field(True)

    def with_inertia(self, inertia, dI_fraction: float = DI_FRACTION) -> Params:
        """A copy with J = ``inertia`` and ΔJ = ``dI_fraction`` · J."""
        J = jnp.asarray(inertia, dtype=float)
        return self.replace(inertia=J, dI=dI_fraction * J)

    def validate(self) -> Params:
        """Refuse non-physical values, naming the field and the value: μ, RE, S, m, k, g0, C > 0;
        ρ0, N, M >= 0; the others finite; J and J + ΔJ symmetric positive definite (3, 3);
        ΔJ symmetric; ``heat_poly`` (4,), ``dist_amp`` (3,)."""
        for name in ("mu", "RE", "S", "m", "k", "g0", "heat_C"):
            check_positive(f"Params.{name}", getattr(self, name))
        for name in ("rho0", "heat_N", "heat_M"):
            check_nonnegative(f"Params.{name}", getattr(self, name))
        for name in ("Omega", "CL0", "CLa", "CD0", "CDa", "CDa2"):
            check_finite(f"Params.{name}", getattr(self, name))
            v = _concrete(getattr(self, name))
            if v is not None and v.shape != ():
                raise ValueError(f"Params.{name} must be a scalar, got shape {v.shape}")
        for name, shape in (("heat_poly", (4,)), ("dist_amp", (3,))):
            v = _concrete(getattr(self, name))
            if v is not None and v.shape != shape:
                raise ValueError(f"Params.{name} must have shape {shape}, got shape {v.shape}")
            check_finite(f"Params.{name}", getattr(self, name))
        _check_spd("Params.inertia", self.inertia)
        dI = _concrete(self.dI)
        if dI is not None:
            if dI.shape != (3, 3):
                raise ValueError(f"Params.dI must have shape (3, 3), got shape {dI.shape}")
            check_finite("Params.dI", self.dI)
            if np.abs(dI - dI.T).max() > 1e-6 * max(np.abs(dI).max(), 1e-300):
                raise ValueError(f"Params.dI must be symmetric, got {_fmt(dI)}")
            J = _concrete(self.inertia)
            if J is not None:
                _check_spd("Params.inertia + Params.dI (the true inertia)", J + dI)
        return self


def density(h, p: Params):
    """ρ = ρ0 e^{−k h} (slug/ft³), eq. (17)."""
    return p.rho0 * jnp.exp(-p.k * h)


def dynamic_pressure(h, V, p: Params):
    """q = ρ V²/2 (lbf/ft²), eq. (14)."""
    return 0.5 * density(h, p) * V * V


def aero_coefficients(alpha, p: Params):
    """(C_L, C_D) at α (rad): C_L0 + C_Lα α, C_D0 + C_Dα α + C_Dα2 α² (Table 1)."""
    return p.CL0 + p.CLa * alpha, p.CD0 + (p.CDa + p.CDa2 * alpha) * alpha


def aero_forces(h, V, alpha, p: Params):
    """(L, D) = q S (C_L, C_D) (lbf); β = 0 in the aerodynamics (no side force in Table 1)."""
    qs = dynamic_pressure(h, V, p) * p.S
    cl, cd = aero_coefficients(alpha, p)
    return qs * cl, qs * cd


def gravity(h, p: Params):
    """g = μ/r², r = RE + h (ft/s²)."""
    r = p.RE + h
    return (p.mu / r) / r


# -- translational motion, eqs. (1)-(6) ----------------------------------------------------------
def _trig(h, lat, gam, chi, alpha, beta, sigma, p: Params):
    """(sin, cos, ρ): sin and cos (6,) of (γ, χ, φ, σ, α, β) and the density, the
    transcendentals ``_translational`` and ``_attitude_rate`` share (``_unpack``)."""
    a = jnp.stack([gam, chi, lat, sigma, alpha, beta])
    sin, cos = sincos(a) if p.fast_math else (jnp.sin(a), jnp.cos(a))
    return sin, cos, density(h, p)


def _unpack(tr):
    """``_trig``'s (sin γ, cos γ, sin χ, cos χ, sin φ, cos φ, sin σ, cos σ, sin α, cos α, sin β,
    cos β)."""
    sin, cos, _ = tr
    return tuple(v for i in range(6) for v in (sin[i], cos[i]))


def _translational(xt, alpha, p: Params, tr):
    """``translational`` with ``tr = _trig(...)`` already evaluated."""
    h, V = xt[0], xt[3]
    sg, cg, sc, cc, sp, cp, ss, cs = _unpack(tr)[:8]
    r = p.RE + h
    g = (p.mu / r) / r
    qs = 0.5 * tr[2] * V * V * p.S
    cl, cd = aero_coefficients(alpha, p)
    L, D = qs * cl, qs * cd
    W = p.Omega
    w2r = W * W * r
    h_dot = V * sg
    lon_dot = V * cg * sc / (r * cp)
    lat_dot = V * cg * cc / r
    V_dot = -D / p.m - g * sg + w2r * cp * (sg * cp - cg * sp * cc)
    gam_dot = (
        L * cs / (p.m * V)
        + (V / r - g / V) * cg
        + 2.0 * W * cp * sc
        + w2r * cp * (cg * cp + sg * sp * cc) / V
    )
    chi_dot = (
        L * ss / (p.m * V * cg)
        + (V / r) * cg * sc * (sp / cp)
        - 2.0 * W * ((sg / cg) * cp * cc - sp)
        + w2r * sp * cp * sc / (V * cg)
    )
    return jnp.stack([h_dot, lon_dot, lat_dot, V_dot, gam_dot, chi_dot])


def translational(xt, alpha, sigma, p: Params):
    """ẋt of eqs. (1)-(6) (Vinh), xt = (h, θ lon, φ lat, V, γ, χ) shape (6,), α and σ (rad).

    Point mass over a spherical Earth rotating at ``p.Omega``, V relative to the Earth, χ from
    north positive to the east, g = μ/r². Jittable, vmappable, differentiable."""
    tr = _trig(xt[0], xt[2], xt[4], xt[5], alpha, jnp.zeros_like(alpha), sigma, p)
    return _translational(xt, alpha, p, tr)


# -- attitude kinematics, eqs. (10)-(12) ---------------------------------------------------------
def kinematics_matrix(alpha, beta):
    """R(α, β) = ∂Θ̇/∂ω (3, 3), Θ = (α, β, σ): rows (−cα tβ, 1, −sα tβ), (sα, 0, −cα),
    (cα/cβ, 0, sα/cβ); det R = −1/cos β. The paper's eq. (25) prints the third row as
    −(cα cβ, sβ, sα cβ), which drops its own (12)'s α̇ sin β and has the opposite bank sign
    (module docstring)."""
    sa, ca = jnp.sin(alpha), jnp.cos(alpha)
    sb, cb = jnp.sin(beta), jnp.cos(beta)
    tb = sb / cb
    z, one = jnp.zeros_like(sa), jnp.ones_like(sa)
    return jnp.stack(
        [
            jnp.stack([-ca * tb, one, -sa * tb]),
            jnp.stack([sa, z, -ca]),
            jnp.stack([ca / cb, z, sa / cb]),
        ]
    )


def _attitude_rate(xt, dxt, theta, omega, p: Params, coupling: bool = True, tr=None):
    """Θ̇ (3,); ``tr``: ``_trig`` at (xt, θ) when already evaluated."""
    if tr is None:
        tr = _trig(xt[0], xt[2], xt[4], xt[5], theta[0], theta[1], theta[2], p)
    sg, cg, sc, cc, sp, cp, ss, cs, sa, ca, sb, cb = _unpack(tr)
    P, Q, Rr = omega[0], omega[1], omega[2]
    tb = sb / cb
    pr = P * ca + Rr * sa
    if coupling:
        lon_dot, lat_dot, gam_dot, chi_dot = dxt[1], dxt[2], dxt[4], dxt[5]
        lam = lon_dot + p.Omega
        w1 = -chi_dot * sg - lat_dot * sc * cg + lam * (cp * cc * cg + sp * sg)
        w2 = gam_dot - lat_dot * cc - lam * cp * sc
        w3 = chi_dot * cg - lat_dot * sc * sg + lam * (cp * cc * sg - sp * cg)
        a2 = w2 * cs + w3 * ss
        a3 = -w2 * ss + w3 * cs
    else:
        w1 = a2 = a3 = jnp.zeros_like(pr)
    alpha_dot = Q - tb * pr - a2 / cb
    beta_dot = P * sa - Rr * ca + a3
    sigma_dot = pr / cb + a2 * tb - w1
    return jnp.stack([alpha_dot, beta_dot, sigma_dot])


def attitude_rate(x, p: Params, coupling: bool = True):
    """Θ̇ = (α̇, β̇, σ̇) of eqs. (10)-(12) at the 12-state x, with the translational and
    Earth-rate terms (γ̇, χ̇, θ̇, φ̇, Ω from eqs. (1)-(6)). ``coupling=False``: the paper's
    control-oriented model (19)-(21), Θ̇ = R(α, β) ω (those terms neglected)."""
    xt = x[:6]
    dxt = translational(xt, x[6], x[8], p) if coupling else None
    return _attitude_rate(xt, dxt, x[6:9], x[9:12], p, coupling)


def _nominal_rates(x, p: Params, coupling: bool):
    """ẋ of the controller's model at M = 0: J (not J + ΔJ), no ΔD."""
    J = jnp.asarray(p.inertia)
    omega = x[9:12]
    wdot = mv(inv3(J, scaled=True), -cross(omega, mv(J, omega)))
    if coupling:
        dxt = translational(x[:6], x[6], x[8], p)
    else:
        dxt = jnp.zeros_like(x[:6])
    dth = _attitude_rate(x[:6], dxt, x[6:9], omega, p, coupling)
    return jnp.concatenate([dxt, dth, wdot])


def attitude_affine(x, p: Params, coupling: bool = True):
    """(a (3,), B (3, 3)) with Θ̈ = a + B M for the controller's nominal model (J = ``p.inertia``,
    ΔJ = 0, ΔD = 0), computed exactly: a = the jvp of ``attitude_rate`` along ẋ(x, M = 0) (every
    state's motion, translational included), B = R(α, β) J⁻¹ (M enters only ω̇, and Θ̇ is
    affine in ω with matrix R). ``coupling=False``: the control-oriented model (19)-(21)
    (translational and Earth-rate terms dropped, translational state frozen)."""
    x = jnp.asarray(x)
    xdot = _nominal_rates(x, p, coupling)
    _, a = jax.jvp(lambda xx: attitude_rate(xx, p, coupling), (x,), (xdot,))
    # R J⁻¹ as broadcast products, not a matmul: under vmap XLA:CPU gives the (N·3, 3) @ (3, 3)
    # dot to YNNPACK, a kernel of its own (RLV loop +8 %: docs/performance.md, round 3).
    rmat, jinv = kinematics_matrix(x[6], x[7]), inv3(jnp.asarray(p.inertia), scaled=True)
    B = rmat[:, :1] * jinv[None, 0] + rmat[:, 1:2] * jinv[None, 1] + rmat[:, 2:] * jinv[None, 2]
    return a, B


# -- rotational motion, eqs. (7)-(9), (47) -------------------------------------------------------
def disturbance(t, p: Params):
    """ΔD(t) = dist_amp · [1 + sin(πt/125) + sin(πt/250)] (3,) ft·lbf, eq. (47)."""
    w = 1.0 + jnp.sin(math.pi * t / 125.0) + jnp.sin(math.pi * t / 250.0)
    return jnp.asarray(p.dist_amp) * w


def true_inertia(p: Params):
    """J + ΔJ (slug ft²), the plant's inertia."""
    return jnp.asarray(p.inertia) + jnp.asarray(p.dI)


def rotational(t, omega, M, p: Params, dD=None):
    """ω̇ = J_t⁻¹(M + ΔD(t) − ω × J_t ω), J_t = J + ΔJ (eqs. (7)-(9) with a full tensor);
    ``dD``: ΔD(t) when already evaluated."""
    J = true_inertia(p)
    rhs = M + (disturbance(t, p) if dD is None else dD) - cross(omega, mv(J, omega))
    return mv(inv3(J, scaled=True), rhs)


def dynamics(t, x, u, p: Params, dD=None):
    """ẋ (12,) of the 6-DOF model: eqs. (1)-(6), (10)-(12) and (7)-(9) with u = M (3,) ft·lbf
    and the true inertia and disturbance; ``dD``: ΔD(t) when already evaluated (the plant's
    ``forcing``)."""
    xt, theta, omega = x[:6], x[6:9], x[9:12]
    # The shared transcendentals, then the translational rates (which the attitude rows read),
    # each evaluated once per call instead of once per ẋ row that reads them (``materialize``).
    tr = materialize(_trig(xt[0], xt[2], xt[4], xt[5], theta[0], theta[1], theta[2], p), t)
    dxt = materialize(_translational(xt, theta[0], p, tr), t)
    dth = _attitude_rate(xt, dxt, theta, omega, p, tr=tr)
    return jnp.concatenate([dxt, dth, rotational(t, omega, u, p, dD)])


# -- path outputs, eqs. (13)-(15) ----------------------------------------------------------------
def heating_rate(h, V, alpha, p: Params):
    """Q̇ = (h0 + h1 α + h2 α² + h3 α³) C ρ^N V^M (BTU/ft²/s), α in rad, eq. (13)."""
    c = jnp.asarray(p.heat_poly)
    poly = c[0] + alpha * (c[1] + alpha * (c[2] + alpha * c[3]))
    return poly * p.heat_C * density(h, p) ** p.heat_N * V**p.heat_M


def load_factor(h, V, alpha, p: Params):
    """n = √(L² + D²)/(m g0), eq. (15)."""
    L, D = aero_forces(h, V, alpha, p)
    return jnp.hypot(L, D) / (p.m * p.g0)


def path(x, p: Params) -> dict:
    """{"heating_rate" (BTU/ft²/s), "dynamic_pressure" (lbf/ft²), "load_factor" (1)} at the
    12-state x (eqs. (13)-(15)); compare with ``PATH_LIMITS``. For a translational state and a
    separate α use ``heating_rate``, ``dynamic_pressure`` and ``load_factor``."""
    h, V, alpha = x[0], x[3], x[6]
    return {
        "heating_rate": heating_rate(h, V, alpha, p),
        "dynamic_pressure": dynamic_pressure(h, V, p),
        "load_factor": load_factor(h, V, alpha, p),
    }


def within_bounds(x, p: Params):
    """False for a diverged state: non-finite, h outside [0, H_MAX], V <= 0, |γ| >= 90°,
    |φ| >= LAT_BOUND, |α| >= ALPHA_BOUND, |β| >= BETA_BOUND, a body rate >= RATE_BOUND."""
    ok = jnp.all(jnp.isfinite(x))
    ok = ok & (x[0] >= 0.0) & (x[0] <= H_MAX) & (x[3] > 0.0)
    ok = ok & (jnp.abs(x[4]) < 0.5 * math.pi) & (jnp.abs(x[2]) < LAT_BOUND)
    ok = ok & (jnp.abs(x[6]) < ALPHA_BOUND) & (jnp.abs(x[7]) < BETA_BOUND)
    return ok & jnp.all(jnp.abs(x[9:12]) < RATE_BOUND)
