"""TV-HOSM attitude control of the reusable launch vehicle (paper C §3.3, eqs. (19)-(26), (46),
(48)-(50)), built from the generic pieces of ``jaxsmc.controllers.tvhosm``.

The inner loop of the reentry cascade: its reference is the guidance command Θn = (αn, 0, σn)
(``jaxsmc.systems.reentry.guidance``), its output the body moments M (ft·lbf). Z = Θ − Θn; the
controller-oriented model of eqs. (19)-(23) (translational and Earth-rate terms neglected, the
paper's simplification [43]; what it drops acts as the Δf of Assumption 1):

    Ż = R ω − Θ̇n,   Z̈ = Ṙ ω − R I⁻¹ Ω I ω − Θ̈n + R I⁻¹ M  =:  Ξ + R I⁻¹ M      (eq. (46))

with R(α, β) the kinematics matrix and I the controller's inertia (``model.inertia``); Θ̈ = a + B M
comes from ``reentry.attitude_affine(x, model, coupling=False)``, so Ξ = a − Θ̈n and B = R I⁻¹.

- ``case1`` (r = 2, tf = 2 s, G = 15, c = (5, 1)): ξ = (Z, Ż), A_n = Ξ, B_n = R I⁻¹ (eq. (46)):
  M = B_n⁻¹(−A_n + u_s) with u_s of eq. (40).
- ``case2`` (virtual control, r = 3, tf ∈ {2, 5, 10} s, G = 20, c_i = (200|300|400, 50, 1)):
  M̃ = R I⁻¹ M is the integral of the virtual control Ũ (eqs. (48)-(49)); ξ = (Z, Ż, Ξ + M̃),
  Z⃛ = Ξ̇ + Ũ, so A_n = Ξ̇ and B_n = I; M = I R⁻¹ M̃ (eq. (50)).

The derivatives the paper takes as known (its Remark 2) come from Levant differentiators
(``jaxsmc.controllers.differentiator``): Θ̇n, Θ̈n from one of order 2 on the command (the guidance
command is a slowly varying ramp), and in case 2 Ξ̇ from one of order 1 on Ξ. Their Lipschitz
constants are gains (``L_cmd``, ``L_xi``).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxsmc.controllers import differentiator as dif
from jaxsmc.controllers import tvhosm
from jaxsmc.controllers.switching import Switching
from jaxsmc.pytree import check_choice, check_positive, pytree_dataclass, static_field
from jaxsmc.sim.system import Controller
from jaxsmc.systems.reentry import plant as reentry

__all__ = ["AttitudeGains", "AttitudeState", "default_gains", "TASK_TF", "ATTITUDE"]

#: Convergence times the paper runs per task (its cases 1 and 2, §4.2).
TASK_TF = {"case1": (2.0,), "case2": (2.0, 5.0, 10.0)}


@pytree_dataclass
class AttitudeGains:
    """TV-HOSM gains of the attitude loop: ``c`` (3 × r, paper order), ``G``, ``tf`` (s), the
    ``switching`` (sat with the paper's 0.01 layer), the Lipschitz constants of the Levant
    differentiators: ``L_cmd`` (rad/s³, bound on the command's third derivative), ``L_z``
    (rad/s³, bound on Z⃛, case 2) and ``L_xi`` (rad/s⁴, bound on Ξ̈, case 2), and the static
    relative degree ``r`` (2: case 1; 3: case 2 with virtual control)."""

    c: Any
    G: Any
    tf: Any
    switching: Switching = tvhosm.default_switching()
    L_cmd: Any = 0.01
    L_z: Any = 100.0
    L_xi: Any = 10.0
    r: int = static_field(2)

    @property
    def law(self) -> tvhosm.TVHOSMGains:
        return tvhosm.TVHOSMGains(self.c, self.G, self.tf, self.switching, self.r)

    def validate(self):
        if self.r not in (2, 3):
            raise ValueError(f"AttitudeGains.r must be 2 (case 1) or 3 (case 2), got {self.r!r}")
        self.law.validate()
        for name in ("L_cmd", "L_z", "L_xi"):
            check_positive(f"AttitudeGains.{name}", getattr(self, name))
        return self


@pytree_dataclass
class AttitudeState:
    """``law``: the TV-HOSM state (initial errors, capture time, ∫Ũ in case 2); ``cmd``: the
    command differentiator (Θn, Θ̇n, Θ̈n); case 2 only (else None): ``zd`` the differentiator of
    Ż (its z_1 estimates Z̈) and ``xi`` that of Ξ (its z_1 estimates Ξ̇); ``started``: False
    until the first step, which captures the initial errors."""

    law: Any
    cmd: Any
    zd: Any = None
    xi: Any = None
    started: Any = False


def default_gains(task: str = "case1", tf: float | None = None) -> AttitudeGains:
    """The paper's gains (§4.2) for ``task`` ("case1": r = 2; "case2": r = 3), tf default 2 s."""
    check_choice("rlv attitude task", task, tuple(TASK_TF))
    g = tvhosm.default_gains(task, tf)
    return AttitudeGains(c=g.c, G=g.G, tf=g.tf, switching=g.switching, r=g.r)


def _z(y, cz):
    """(Z, Ż) at the measured state ``y[:12]``: Ż = R ω − Θ̇n (control-oriented model, eq. (23));
    ``cz`` (3, 3): the command and its first two derivatives."""
    x = y[:12]
    rmat = reentry.kinematics_matrix(x[6], x[7])
    return x[6:9] - cz[:, 0], jnp.sum(rmat * x[9:12][None, :], axis=1) - cz[:, 1]


def _errors(model, y, cz):
    """(Z, Ż, Ξ = a − Θ̈n, B = R I⁻¹), with Θ̈ = a + B M of the control-oriented model."""
    a, b = reentry.attitude_affine(y[:12], model, coupling=False)
    return (*_z(y, cz), a - cz[:, 2], b)


def _xi(gains: AttitudeGains, z, zdot, zdd):
    return jnp.stack([z, zdot] if gains.r == 2 else [z, zdot, zdd], axis=-1)


def _command(state: AttitudeState, ref):
    """The measured command itself, its derivatives from the differentiator."""
    return jnp.concatenate([jnp.asarray(ref, state.cmd.z.dtype)[:, None], state.cmd.z[:, 1:]], 1)


def _capture(gains: AttitudeGains, ref, z, zdot, xi_term, t):
    """The state that starts the polynomial at time ``t`` on the errors (Z, Ż, Ξ) just measured
    against the command ``ref`` (its derivatives 0), so s(t) = 0."""
    cmd = dif.init(jnp.asarray(ref, z.dtype), 2)
    zd = xs = integral = None
    if gains.r == 3:  # M̃ = 0 at the start, so Z̈ = Ξ there
        integral = jnp.zeros((3,), z.dtype)
        zd = dif.DifferentiatorState(jnp.stack([zdot, xi_term], axis=-1))
        xs = dif.init(xi_term, 1)
    law = tvhosm.init_state(_xi(gains, z, zdot, xi_term), t, integral)
    return AttitudeState(law, cmd, zd, xs, jnp.zeros((), bool))


def _init(gains: AttitudeGains, model, t0, y0, ref0, *, clock):
    dtype = jnp.result_type(jnp.asarray(y0).dtype, float)
    ref0 = jnp.asarray(ref0, dtype)
    cz = _command(AttitudeState(None, dif.init(ref0, 2)), ref0)
    z, zdot, xi_term, _ = _errors(model, y0, cz)
    return _capture(gains, ref0, z, zdot, xi_term, clock.t)


def _step(gains: AttitudeGains, model, state: AttitudeState, t, y, ref, dt, *, clock):
    # Before the first step the command derivatives are 0 (the init state's), so these errors are
    # also those of a fresh capture on this step's command.
    z, zdot, xi_term, b = _errors(model, y, _command(state, ref))
    # The polynomial starts at the first step, on the first command: in a cascade the command
    # exists only once the outer loop has run (at init the inner loop sees a placeholder).
    fresh = _capture(gains, ref, z, zdot, xi_term, clock.t)
    state = jax.tree_util.tree_map(
        lambda a, b: jnp.where(state.started, a, b), state.replace(started=True),
        fresh.replace(started=True),
    )  # fmt: skip
    zdd = None if gains.r == 2 else state.zd.z[:, 1]  # Z̈ estimated from the measured Ż
    u_s, _, _ = tvhosm.evaluate(gains.law, state.law, clock.t, _xi(gains, z, zdot, zdd))
    cmd = dif.update(_cmd_gains(gains), state.cmd, ref, dt, t=clock.t)
    if gains.r == 2:  # case 1: M = B⁻¹(−Ξ + u_s), eq. (32) with (46)
        moment = tvhosm.decoupling_control(u_s, xi_term, b)
        return moment, state.replace(cmd=cmd)
    u_virtual = u_s - state.xi.z[:, 1]  # Ũ = −Ξ̇ + u_s (B_n = I)
    law = tvhosm.integrate_virtual(state.law, u_virtual, dt)
    moment = tvhosm.decoupling_control(law.integral, None, b)  # M = I R⁻¹ M̃, eq. (50)
    zd = dif.update(_z_gains(gains), state.zd, zdot, dt, t=clock.t)
    xs = dif.update(_xi_gains(gains), state.xi, xi_term, dt, t=clock.t)
    return moment, state.replace(law=law, cmd=cmd, zd=zd, xi=xs)


def _cmd_gains(gains: AttitudeGains):
    return dif.levant_gains(2, gains.L_cmd)


def _z_gains(gains: AttitudeGains):
    return dif.levant_gains(1, gains.L_z)


def _xi_gains(gains: AttitudeGains):
    return dif.levant_gains(1, gains.L_xi)


def _signals(gains: AttitudeGains, model, state: AttitudeState, t, y, ref):
    z, zdot = _z(y, _command(state, ref))  # s needs no model terms: cheap at every step
    zdd = None if gains.r == 2 else state.zd.z[:, 1]
    _, s, pd = tvhosm.evaluate(gains.law, state.law, t, _xi(gains, z, zdot, zdd))
    return {"error": z, "s": s, "p": pd[:, 0]}


#: The attitude loop as a Controller; its default gains are those of the task ("case1" or
#: "case2"); the gains' static ``r`` selects the law (it uses the clock: the polynomial's time
#: origin is the first control sample).
ATTITUDE = Controller(
    "tvhosm",
    _init,
    _step,
    AttitudeGains,
    lambda task="": default_gains(task or "case1"),
    description="time-varying HOSM attitude control, convergence at tf (paper C eqs. 27-50)",
    signals=_signals,
    uses_clock=True,
)
