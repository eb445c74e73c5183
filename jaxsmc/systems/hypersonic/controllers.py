"""Paper B's attitude controllers for the hypersonic vehicle: FANNC, ANNC and an MRAC.

All three are two-loop (backstepping) designs on the plant (``jaxsmc.systems.hypersonic.plant``): an
inner (kinematic) loop turns the attitude error into a virtual rate command ω_v, an outer
(dynamic) loop turns the rate error e_ω = ω − ω_v into deflections δ. Each cancels the terms it
knows from its *nominal* ``model`` (A12 CF, g, f(ω), B̄ (CM0 + CM1 η + CM2 ω), B) and adapts the
rest. Every adaptive law and internal state advances by explicit Euler over the control period,
from the values at the sample (δ is computed from the state before the update).

FANNC (``fannc``, paper B's proposal, eqs. (13)-(43)):
- Super-twisting predictor, eq. (13), with e_σ = η_σ − η_d:
      η̇_σ = −k11 e_σ/‖e_σ‖^½ − k12 e_σ + ς,      ς̇ = −k21 e_σ/‖e_σ‖ − k22 e_σ;
  ς converges to η̇_d in finite time (Lemma 2); the predicted command is η_p = Tp ς + η_d
  (eq. (15)), whose rate Tp ς̇ + ς is fed forward. The unit vectors go through the gains'
  ``switching`` (``unit``, ``vsig``), safe at e = 0 in value and gradient.
- Inner loop, eqs. (17)-(19), e_η = η − η_p, Φη = Φ(η) (9 RBF nodes), φ(e) = e/√(eᵀe + ε²):
      ω_c = A11⁻¹[−k1 e_η − A12 (CF0 + CF1 η) − ξ̂η φη(e_η) − Θ̂ηᵀ Φη − g + Tp ς̇ + ς],
      ω_v = ω_c + ω_a,  ω_a = −Ŵ_A ω_c.
- Outer loop, eqs. (35)-(37), e_ω = ω − ω_v, Φω = Φ(η, ω):
      δ_c = B⁻¹[−k2 e_ω − c ϑ̂ e_ω − f(ω) − B̄(CM0 + CM1 η + CM2 ω) − Θ̂ωᵀ Φω − ξ̂ω φω(e_ω) + ω̇_v],
      δ = δ_c + δ_a,  δ_a = −Ŵ_B δ_c.
- σ-modified adaptive laws, eqs. (27) and (43):
      Θ̂̇η = ΓΘη(Φη e_ηᵀ − σΘη Θ̂η),     Ŵ̇_A = ΓWA(A11ᵀ e_η ω_cᵀ − σWA Ŵ_A),
      ξ̂̇η = Γξη(e_ηᵀ φη(e_η) − σξη ξ̂η),
      Θ̂̇ω = ΓΘω(Φω e_ωᵀ − σΘω Θ̂ω),     Ŵ̇_B = ΓWB(Bᵀ e_ω δ_cᵀ − σWB Ŵ_B),
      ξ̂̇ω = Γξω(e_ωᵀ φω(e_ω) − σξω ξ̂ω), ϑ̂̇ = Γϑ(c e_ωᵀ e_ω − σϑ ϑ̂).
  Eq. (27) prints ω_c e_ηᵀ A11 and eq. (43) δ_c e_ωᵀ B: the transposes of what cancels the
  terms −e_ηᵀ A11 Λ_A W̃_A ω_c and −e_ωᵀ B Λ_B W̃_B δ_c in eqs. (24), (42) (tr(W̃ᵀ Λ M) =
  aᵀ Λ W̃ b needs M = a bᵀ); the Lyapunov-consistent forms are used.
- ω̇_v (needed by eq. (35), not available): a second-order command filter,
      ω̈_f = ω_n²(ω_v − ω_f) − 2ζ ω_n ω̇_f,  ω̇_v ≈ ω̇_f  (ω_n = 100 rad/s, ζ = 1),
  advanced by symplectic Euler with the current ω_v, started at ω_f = ω_v(0), ω̇_f = 0. A filter,
  not a derivative along the nominal model: the predictor's ς̇ is discontinuous (its switching
  flips every sample in the sliding mode) and its derivative does not exist.

ANNC (``annc``): FANNC without the predictor: η_p = η_d and no command-rate feed-forward
(``command_rate="none"``; the controller receives only η_d, as FANNC; ``"exact"`` feeds the
analytic η̇_d forward instead, an ablation).

MRAC (``mrac``, the paper gives no equations; a standard Lyapunov MRAC of the same two-loop
structure): reference model η̇_m = a_m(η_d − η_m), η_m(0) = η(0), a_m = k1 (the inner loop's
target bandwidth); e_η = η − η_m, linear-in-parameters regressors φη = (η/s_η, 1),
φω = (η/s_η, ω/s_ω, 1) and the same input-uncertainty compensation:
      ω_c = A11⁻¹[−k1 e_η − A12 CF − g − Θ̂ηᵀ φη + η̇_m],      ω_v = (I − Ŵ_A) ω_c,
      δ_c = B⁻¹[−k2 e_ω − A11ᵀ e_η − f(ω) − B̄(CM0 + CM1 η + CM2 ω) − Θ̂ωᵀ φω + ω̇_v],
      δ = (I − Ŵ_B) δ_c,
      Θ̂̇η = Γ(φη e_ηᵀ − σ Θ̂η), Θ̂̇ω = Γ(φω e_ωᵀ − σ Θ̂ω), Ŵ_A, Ŵ_B as FANNC.
With V = ½|e_η|² + ½|e_ω|² + Σ ½Γ⁻¹ tr(Θ̃ᵀΘ̃) + ... and Λ_A = Λ_B = I this gives
V̇ = −k1|e_η|² − k2|e_ω|² + σ-terms (the −A11ᵀ e_η term cancels the coupling e_ηᵀ A11 e_ω, as
in adaptive backstepping); σ-modification keeps every estimate bounded. ω̇_v as FANNC.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxsmc.controllers import rbf
from jaxsmc.controllers.switching import Switching, switch
from jaxsmc.metrics.accumulator import safe_sqrt
from jaxsmc.pytree import (
    check_choice,
    check_positive,
    check_shape,
    pytree_dataclass,
    static_field,
    structure_field,
)
from jaxsmc.sim.linalg import inv3, mtv, mv
from jaxsmc.sim.system import Controller
from jaxsmc.systems.hypersonic.plant import (
    a11,
    a11_inv,
    a12,
    b_matrix,
    base_moments,
    dynamic_pressure,
    force_coefficients,
    gravity,
    inertia_terms,
    trig,
)

__all__ = [
    "TASKS",
    "NODES",
    "EPS",
    "norm",
    "unit",
    "vsig",
    "smooth_unit",
    "predictor_rates",
    "FANNCGains",
    "ANNCGains",
    "MRACGains",
    "HSVState",
    "FANNC",
    "ANNC",
    "MRAC",
]

TASKS = ("evasion",)
#: RBF nodes per network (paper B: Θ̂(0) = 0_{9×3}).
NODES = 9
#: Default width ε (rad, units of e_σ) of the predictor's sat/tanh switching. Sampled at 1 ms the
#: predictor linearised in the layer (ς̇ ≈ −(k21/ε) e_σ) is Euler-stable only for
#: ε > k21 dt/(k12 − k22 dt) ≈ 1.7e-3 rad with the paper's gains; 0.01 keeps a 6× margin.
EPS = 0.01
#: Input scales of the networks and MRAC regressors: 0.2 rad (≈ 11°, the command's peak is 8.8°)
#: and 0.5 rad/s.
SCALE_ETA = 0.2
SCALE_OMEGA = 0.5


# -- vector switching (the multivariable sign of eq. (13)) ---------------------------------------
def norm(v):
    """‖v‖ with value 0 and gradient 0 (not NaN) at v = 0."""
    return safe_sqrt(jnp.sum(v * v))


def unit(e, sw: Switching):
    """e/‖e‖ through the switching: switch(‖e‖, sw)·e/‖e‖, i.e. e/‖e‖ (``"sign"``, the paper's),
    e/max(‖e‖, ε) (``"sat"``) or tanh(‖e‖/ε)·e/‖e‖ (``"tanh"``).

    At e = 0 the value is 0 and the gradient finite: the e → 0 limit I/ε for sat and tanh (their
    true derivative), 0 for sign (which has none). A double ``where`` keeps 1/‖e‖ from being
    evaluated at 0.
    """
    n = norm(e)
    nz = n > 0
    safe = jnp.where(nz, n, 1.0)
    limit = 0.0 if sw.kind == "sign" else 1.0 / sw.eps
    h = jnp.where(nz, switch(safe, sw) / safe, limit)
    return e * h


def vsig(e, p, sw: Switching):
    """‖e‖^p · unit(e, sw): e/‖e‖^(1−p) for the sign switching (p = ½: the e/‖e‖^½ of eq. (13));
    0 with a finite gradient at e = 0 for p > 0."""
    if p == 0:
        return unit(e, sw)
    n = norm(e)
    nz = n > 0
    safe = jnp.where(nz, n, 1.0)
    np_ = jnp.where(nz, jnp.sqrt(safe) if p == 0.5 else safe**p, 0.0)
    return np_ * unit(e, sw)


def smooth_unit(e, eps):
    """φ(e) = e/√(eᵀe + ε²) of eqs. (17), (35) (Lemma 1): smooth, |φ| < 1."""
    return e / jnp.sqrt(jnp.sum(e * e) + eps * eps)


def predictor_rates(g, eta_sigma, varsigma, eta_d):
    """(η̇_σ, ς̇) of the super-twisting predictor, eq. (13), with the gains' switching."""
    e = eta_sigma - eta_d
    sw = g.switching
    d_sigma = -g.k11 * vsig(e, 0.5, sw) - g.k12 * e + varsigma
    d_varsigma = -g.k21 * vsig(e, 0, sw) - g.k22 * e
    return d_sigma, d_varsigma


# -- gains ----------------------------------------------------------------------------------------
_ADAPT_NN = ("theta_eta", "w_a", "xi_eta", "theta_omega", "w_b", "xi_omega", "vartheta")
_ADAPT_MRAC = ("theta_eta", "w_a", "theta_omega", "w_b")


def _check_common(g, adapt):
    cls = type(g).__name__
    for f in ("k1", "k2", "filter_wn", "filter_zeta"):
        check_positive(f"{cls}.{f}", getattr(g, f))
    for a in adapt:
        check_positive(f"{cls}.gamma_{a}", getattr(g, f"gamma_{a}"))
        check_positive(f"{cls}.sigma_{a}", getattr(g, f"sigma_{a}"))
    check_shape(f"{cls}.scale_eta", g.scale_eta, (3,))
    check_shape(f"{cls}.scale_omega", g.scale_omega, (3,))
    check_positive(f"{cls}.scale_eta", g.scale_eta)
    check_positive(f"{cls}.scale_omega", g.scale_omega)


@pytree_dataclass
class _NNGains:
    """Inner/outer-loop gains k1, k2, c, adaptation rates Γ and σ-modification constants σ of
    eqs. (27), (43) (one pair per estimate: Θ̂η, Ŵ_A, ξ̂η, Θ̂ω, Ŵ_B, ξ̂ω, ϑ̂), the widths ε_ξ,η,
    ε_ξ,ω of φ, the RBF networks (centres (9, 3) and (9, 6), widths (9,), input scales: structure,
    never tuned), and the command filter (ω_n rad/s, ζ) that gives ω̇_v."""

    k1: float
    k2: float
    c: float
    gamma_theta_eta: float
    gamma_w_a: float
    gamma_xi_eta: float
    gamma_theta_omega: float
    gamma_w_b: float
    gamma_xi_omega: float
    gamma_vartheta: float
    sigma_theta_eta: float
    sigma_w_a: float
    sigma_xi_eta: float
    sigma_theta_omega: float
    sigma_w_b: float
    sigma_xi_omega: float
    sigma_vartheta: float
    eps_xi_eta: float
    eps_xi_omega: float
    centres_eta: jnp.ndarray = structure_field()
    widths_eta: jnp.ndarray = structure_field()
    centres_omega: jnp.ndarray = structure_field()
    widths_omega: jnp.ndarray = structure_field()
    scale_eta: jnp.ndarray = structure_field()
    scale_omega: jnp.ndarray = structure_field()
    filter_wn: float
    filter_zeta: float

    def _validate_nn(self):
        cls = type(self).__name__
        _check_common(self, _ADAPT_NN)
        for f in ("c", "eps_xi_eta", "eps_xi_omega"):
            check_positive(f"{cls}.{f}", getattr(self, f))
        for net, q in (("eta", 3), ("omega", 6)):
            w = getattr(self, f"widths_{net}")
            m = jnp.shape(w)
            if len(m) != 1:
                raise ValueError(f"{cls}.widths_{net} must be 1-D (one per node), got shape {m}")
            check_shape(f"{cls}.centres_{net}", getattr(self, f"centres_{net}"), (m[0], q))
            check_positive(f"{cls}.widths_{net}", w)


def _nn_defaults() -> dict:
    """Paper B section 4: k1 = 12, k2 = 18, c = 1, every Γ = 5, every σ = 3; ε_ξ, the RBF layout
    and the command filter are our choices (see the module docstring)."""
    ce, we = rbf.diagonal_centres(3, NODES)
    co, wo = rbf.diagonal_centres(6, NODES)
    out = dict(k1=12.0, k2=18.0, c=1.0)
    for a in _ADAPT_NN:
        out[f"gamma_{a}"] = 5.0
        out[f"sigma_{a}"] = 3.0
    out.update(
        eps_xi_eta=0.01,
        eps_xi_omega=0.01,
        centres_eta=ce,
        widths_eta=we,
        centres_omega=co,
        widths_omega=wo,
        scale_eta=jnp.full((3,), SCALE_ETA),
        scale_omega=jnp.full((3,), SCALE_OMEGA),
        filter_wn=100.0,
        filter_zeta=1.0,
    )
    return out


def _check_task(task):
    check_choice("task", task, TASKS)


@pytree_dataclass
class FANNCGains(_NNGains):
    """FANNC: the NN loops' gains plus the predictor's Tp (s), k11, k12, k21, k22 (eq. (13)) and
    the ``switching`` of its e/‖e‖^½ and e/‖e‖ (default sign, the paper's; width ε in rad)."""

    Tp: float = 0.01
    k11: float = 0.5
    k12: float = 3.0
    k21: float = 5.0
    k22: float = 10.0
    switching: Switching = Switching()

    def validate(self) -> FANNCGains:
        self._validate_nn()
        for f in ("Tp", "k11", "k12", "k21", "k22"):
            check_positive(f"FANNCGains.{f}", getattr(self, f))
        self.switching.validate("FANNCGains.switching")
        return self


def _fannc_defaults(task: str = "evasion") -> FANNCGains:
    _check_task(task)
    return FANNCGains(**_nn_defaults(), switching=Switching("sign", EPS))


@pytree_dataclass
class ANNCGains(_NNGains):
    """ANNC: the NN loops' gains; ``command_rate`` (static): ``"none"`` (default: no command-rate
    feed-forward, as the controller receives only η_d) or ``"exact"`` (the analytic η̇_d)."""

    command_rate: str = static_field("none")

    def validate(self) -> ANNCGains:
        self._validate_nn()
        check_choice("ANNCGains.command_rate", self.command_rate, ("none", "exact"))
        return self


def _annc_defaults(task: str = "evasion") -> ANNCGains:
    _check_task(task)
    return ANNCGains(**_nn_defaults())


@pytree_dataclass
class MRACGains:
    """MRAC: k1, k2, the reference-model rate a_m (1/s), Γ and σ of Θ̂η, Ŵ_A, Θ̂ω, Ŵ_B, the
    regressors' input scales (structure, never tuned) and the command filter."""

    k1: float
    k2: float
    am: float
    gamma_theta_eta: float
    gamma_w_a: float
    gamma_theta_omega: float
    gamma_w_b: float
    sigma_theta_eta: float
    sigma_w_a: float
    sigma_theta_omega: float
    sigma_w_b: float
    scale_eta: jnp.ndarray = structure_field()
    scale_omega: jnp.ndarray = structure_field()
    filter_wn: float
    filter_zeta: float

    def validate(self) -> MRACGains:
        _check_common(self, _ADAPT_MRAC)
        check_positive("MRACGains.am", self.am)
        return self


def _mrac_defaults(task: str = "evasion") -> MRACGains:
    """The paper's k1, k2, Γ = 5, σ = 3 (the same as FANNC's); a_m = k1."""
    _check_task(task)
    nn = _nn_defaults()
    keep = {k: nn[k] for k in ("k1", "k2", "scale_eta", "scale_omega", "filter_wn")}
    keep["filter_zeta"] = nn["filter_zeta"]
    for a in _ADAPT_MRAC:
        keep[f"gamma_{a}"] = nn[f"gamma_{a}"]
        keep[f"sigma_{a}"] = nn[f"sigma_{a}"]
    return MRACGains(am=nn["k1"], **keep)


# -- state ---------------------------------------------------------------------------------------
@pytree_dataclass
class HSVState:
    """Controller state: ``theta_eta`` Θ̂η, ``theta_omega`` Θ̂ω (network / regressor weights),
    ``w_a`` Ŵ_A, ``w_b`` Ŵ_B (3, 3), ``xi_eta`` ξ̂η, ``xi_omega`` ξ̂ω, ``vartheta`` ϑ̂ (scalars;
    FANNC, ANNC), ``eta_sigma`` η_σ and ``varsigma`` ς (FANNC's predictor), ``eta_m`` (MRAC's
    reference model), ``wf``, ``wfd`` (the command filter: ω_f, ω̇_f). None where a law has none."""

    theta_eta: jnp.ndarray
    theta_omega: jnp.ndarray
    w_a: jnp.ndarray
    w_b: jnp.ndarray
    wf: jnp.ndarray
    wfd: jnp.ndarray
    xi_eta: jnp.ndarray | None = None
    xi_omega: jnp.ndarray | None = None
    vartheta: jnp.ndarray | None = None
    eta_sigma: jnp.ndarray | None = None
    varsigma: jnp.ndarray | None = None
    eta_m: jnp.ndarray | None = None


def _filter(st, target, g, dt):
    """One symplectic-Euler step of the second-order command filter towards ``target``."""
    wn = g.filter_wn
    wfd = st.wfd + dt * (wn * wn * (target - st.wf) - 2.0 * g.filter_zeta * wn * st.wfd)
    return st.wf + dt * wfd, wfd


def _outer_known(model, eta, omega, q):
    """f(ω) + B̄ (CM0 + CM1 η + CM2 ω): the outer loop's known drift (eqs. (34)-(35))."""
    return inertia_terms(omega, model) + base_moments(eta, omega, model, q)


def _inner_known(model, eta, tr, q):
    """A12 (CF0 + CF1 η) + g: the inner loop's known drift (eqs. (16)-(17))."""
    a = a12(eta, model, tr, q)
    return mv(a, force_coefficients(eta, model)) + gravity(eta, model, tr)


def _op(a, b):
    """The outer product a bᵀ."""
    return a[:, None] * b[None, :]


# -- FANNC and ANNC -------------------------------------------------------------------------------
def _command(kind, g, st, ref):
    """(η_p, its rate fed forward, (η̇_σ, ς̇) or None): eqs. (13), (15) for FANNC; η_d and 0 (or
    η̇_d) for ANNC."""
    if kind == "fannc":
        rates = predictor_rates(g, st.eta_sigma, st.varsigma, ref.pos)
        return g.Tp * st.varsigma + ref.pos, g.Tp * rates[1] + st.varsigma, rates
    ff = ref.vel if g.command_rate == "exact" else jnp.zeros_like(ref.pos)
    return ref.pos, ff, None


def _nn_virtual(kind, g, model, st, y, ref):
    """The inner loop, eqs. (17)-(19): (e_η, Φη, φη(e_η), ω_c, ω_v, predictor rates, trig(η),
    q)."""
    eta = y[:3]
    tr, q = trig(eta, model.fast_math), dynamic_pressure(model)
    eta_p, ff, rates = _command(kind, g, st, ref)
    e_eta = eta - eta_p
    phi = rbf.basis(eta, g.centres_eta, g.widths_eta, g.scale_eta)
    ue = smooth_unit(e_eta, g.eps_xi_eta)
    est = rbf.weighted(st.theta_eta, phi) + st.xi_eta * ue
    omega_c = mv(a11_inv(eta, tr), -g.k1 * e_eta - _inner_known(model, eta, tr, q) - est + ff)
    omega_v = omega_c - mv(st.w_a, omega_c)
    return e_eta, phi, ue, omega_c, omega_v, rates, tr, q


def _nn_zero_state(kind, y0):
    dt = y0.dtype
    z3, z33, zs = jnp.zeros((3,), dt), jnp.zeros((3, 3), dt), jnp.zeros((), dt)
    pred = kind == "fannc"
    return HSVState(
        theta_eta=jnp.zeros((NODES, 3), dt),
        theta_omega=jnp.zeros((NODES, 3), dt),
        w_a=z33,
        w_b=z33,
        wf=z3,
        wfd=z3,
        xi_eta=zs,
        xi_omega=zs,
        vartheta=zs,
        eta_sigma=z3 if pred else None,
        varsigma=z3 if pred else None,
    )


def _nn_init(kind):
    def init(g, model, t0, y0, ref0):
        """All adaptive states and the predictor start at 0 (paper B section 4); the command
        filter starts at ω_f = ω_v(0), ω̇_f = 0."""
        st = _nn_zero_state(kind, y0)
        omega_v = _nn_virtual(kind, g, model, st, y0, ref0)[4]
        return st.replace(wf=omega_v.astype(y0.dtype))

    return init


def _nn_step(kind):
    def step(g, model, st, t, y, ref, dt):
        """Eqs. (13)-(19), (35)-(37) for δ, then eqs. (13), (27), (43) and the filter advance."""
        eta, omega = y[:3], y[3:]
        e_eta, phi_eta, ue, omega_c, omega_v, rates, tr, q = _nn_virtual(kind, g, model, st, y, ref)
        wf, wfd = _filter(st, omega_v, g, dt)
        e_om = omega - omega_v
        z = jnp.concatenate([eta, omega])
        scale = jnp.concatenate([g.scale_eta, g.scale_omega])
        phi_om = rbf.basis(z, g.centres_omega, g.widths_omega, scale)
        uo = smooth_unit(e_om, g.eps_xi_omega)
        B = b_matrix(model, q)
        v = (
            -g.k2 * e_om
            - g.c * st.vartheta * e_om
            - _outer_known(model, eta, omega, q)
            - rbf.weighted(st.theta_omega, phi_om)
            - st.xi_omega * uo
            + wfd
        )
        delta_c = mv(inv3(B), v)
        delta = delta_c - mv(st.w_b, delta_c)
        A11 = a11(eta, tr)
        new = st.replace(
            theta_eta=st.theta_eta
            + dt * g.gamma_theta_eta * (_op(phi_eta, e_eta) - g.sigma_theta_eta * st.theta_eta),
            w_a=st.w_a + dt * g.gamma_w_a * (_op(mtv(A11, e_eta), omega_c) - g.sigma_w_a * st.w_a),
            xi_eta=st.xi_eta
            + dt * g.gamma_xi_eta * (jnp.dot(e_eta, ue) - g.sigma_xi_eta * st.xi_eta),
            theta_omega=st.theta_omega
            + dt * g.gamma_theta_omega * (_op(phi_om, e_om) - g.sigma_theta_omega * st.theta_omega),
            w_b=st.w_b + dt * g.gamma_w_b * (_op(mtv(B, e_om), delta_c) - g.sigma_w_b * st.w_b),
            xi_omega=st.xi_omega
            + dt * g.gamma_xi_omega * (jnp.dot(e_om, uo) - g.sigma_xi_omega * st.xi_omega),
            vartheta=st.vartheta
            + dt * g.gamma_vartheta * (g.c * jnp.dot(e_om, e_om) - g.sigma_vartheta * st.vartheta),
            wf=wf,
            wfd=wfd,
        )
        if rates is not None:
            new = new.replace(
                eta_sigma=st.eta_sigma + dt * rates[0], varsigma=st.varsigma + dt * rates[1]
            )
        return delta, new

    return step


def _fro(m):
    return safe_sqrt(jnp.sum(m * m))


def _common_signals(st):
    return {
        "theta_eta_norm": _fro(st.theta_eta),
        "theta_omega_norm": _fro(st.theta_omega),
        "w_a_norm": _fro(st.w_a),
        "w_b_norm": _fro(st.w_b),
    }


def _nn_signals(g, model, st, t, y, ref):
    """‖Θ̂η‖, ‖Θ̂ω‖, ‖Ŵ_A‖, ‖Ŵ_B‖ (Frobenius; Fig. 5), ξ̂η, ξ̂ω, ϑ̂ (Fig. 6), the filter's ω̇_f;
    FANNC adds the predictor's ς, η_σ and the predicted command η_p = Tp ς + η_d."""
    out = _common_signals(st)
    out.update(xi_eta=st.xi_eta, xi_omega=st.xi_omega, vartheta=st.vartheta, omega_dot_v=st.wfd)
    if st.varsigma is not None:
        out.update(varsigma=st.varsigma, eta_sigma=st.eta_sigma, eta_p=g.Tp * st.varsigma + ref.pos)
    return out


# -- MRAC ----------------------------------------------------------------------------------------
def _mrac_regressors(g, eta, omega):
    one = jnp.ones((1,), eta.dtype)
    phi_eta = jnp.concatenate([eta / g.scale_eta, one])
    phi_om = jnp.concatenate([eta / g.scale_eta, omega / g.scale_omega, one])
    return phi_eta, phi_om


def _mrac_virtual(g, model, st, y, ref):
    eta, omega = y[:3], y[3:]
    tr, q = trig(eta, model.fast_math), dynamic_pressure(model)
    phi_eta, phi_om = _mrac_regressors(g, eta, omega)
    eta_m_dot = g.am * (ref.pos - st.eta_m)
    e_eta = eta - st.eta_m
    v = (
        -g.k1 * e_eta
        - _inner_known(model, eta, tr, q)
        - rbf.weighted(st.theta_eta, phi_eta)
        + eta_m_dot
    )
    omega_c = mv(a11_inv(eta, tr), v)
    omega_v = omega_c - mv(st.w_a, omega_c)
    return e_eta, phi_eta, phi_om, eta_m_dot, omega_c, omega_v, tr, q


def _mrac_init(g, model, t0, y0, ref0):
    """Estimates start at 0, the reference model at the measured attitude, the filter at ω_v(0)."""
    dt = y0.dtype
    z33 = jnp.zeros((3, 3), dt)
    st = HSVState(
        theta_eta=jnp.zeros((4, 3), dt),
        theta_omega=jnp.zeros((7, 3), dt),
        w_a=z33,
        w_b=z33,
        wf=jnp.zeros((3,), dt),
        wfd=jnp.zeros((3,), dt),
        eta_m=y0[:3],
    )
    omega_v = _mrac_virtual(g, model, st, y0, ref0)[5]
    return st.replace(wf=omega_v.astype(dt))


def _mrac_step(g, model, st, t, y, ref, dt):
    """The MRAC of the module docstring: δ from the current state, then the laws advance."""
    eta, omega = y[:3], y[3:]
    e_eta, phi_eta, phi_om, eta_m_dot, omega_c, omega_v, tr, q = _mrac_virtual(g, model, st, y, ref)
    wf, wfd = _filter(st, omega_v, g, dt)
    e_om = omega - omega_v
    A11 = a11(eta, tr)
    B = b_matrix(model, q)
    v = (
        -g.k2 * e_om
        - mtv(A11, e_eta)
        - _outer_known(model, eta, omega, q)
        - rbf.weighted(st.theta_omega, phi_om)
        + wfd
    )
    delta_c = mv(inv3(B), v)
    delta = delta_c - mv(st.w_b, delta_c)
    new = st.replace(
        theta_eta=st.theta_eta
        + dt * g.gamma_theta_eta * (_op(phi_eta, e_eta) - g.sigma_theta_eta * st.theta_eta),
        w_a=st.w_a + dt * g.gamma_w_a * (_op(mtv(A11, e_eta), omega_c) - g.sigma_w_a * st.w_a),
        theta_omega=st.theta_omega
        + dt * g.gamma_theta_omega * (_op(phi_om, e_om) - g.sigma_theta_omega * st.theta_omega),
        w_b=st.w_b + dt * g.gamma_w_b * (_op(mtv(B, e_om), delta_c) - g.sigma_w_b * st.w_b),
        eta_m=st.eta_m + dt * eta_m_dot,
        wf=wf,
        wfd=wfd,
    )
    return delta, new


def _mrac_signals(g, model, st, t, y, ref):
    """‖Θ̂η‖, ‖Θ̂ω‖, ‖Ŵ_A‖, ‖Ŵ_B‖, the reference model η_m and the filter's ω̇_f."""
    return {**_common_signals(st), "eta_m": st.eta_m, "omega_dot_v": st.wfd}


FANNC = Controller(
    "fannc",
    _nn_init("fannc"),
    _nn_step("fannc"),
    FANNCGains,
    _fannc_defaults,
    description="fast adaptive NN control with a super-twisting predictor, eqs. (13)-(43) of "
    "paper B",
    signals=_nn_signals,
)
ANNC = Controller(
    "annc",
    _nn_init("annc"),
    _nn_step("annc"),
    ANNCGains,
    _annc_defaults,
    description="adaptive NN control (FANNC without the predictor), paper B",
    signals=_nn_signals,
)
MRAC = Controller(
    "mrac",
    _mrac_init,
    _mrac_step,
    MRACGains,
    _mrac_defaults,
    description="Lyapunov model-reference adaptive control of the same two-loop structure "
    "(paper B's comparison; our equations)",
    signals=_mrac_signals,
)
