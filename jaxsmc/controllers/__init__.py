"""The generic laws: each a ``jaxsmc.sim.system.Controller`` with a frozen pytree of gains, written
against what a plant hands it, never against a plant.

- ``error_system``: ``ErrorSystem`` (s, drift F, input for ṡ = −v), the protocol of the sliding-mode
  laws: ``smc.first_order`` (ṡ = −k sw(s)), ``super_twisting.reaching`` (ṡ = −λ|s|^½ sw(s) + ν),
  ``adaptive_sta`` (paper A's adaptive super-twisting, with its ``fuzzy`` basis).
- ``switching``: the ``Switching`` (sign / sat / tanh, width ε; explicit or implicit) every
  sliding-mode law applies to its sign and |s|^p sign(s) terms (``gains.switching``;
  ``with_switching`` sets it); ``implicit``: the backward-Euler selections.
- ``tvhosm``: time-varying high-order sliding mode with a prescribed convergence time (paper C),
  on an output chain y^(r) = A_n + B_n u; ``differentiator``: Levant's robust differentiator.
- ``rbf``, ``fuzzy``: approximators; ``compose``: cascades of an outer and an inner loop.

Designs bound to one plant live with it, in ``jaxsmc.systems.<name>`` (paper B's FANNC / ANNC /
MRAC, paper D's laws on its eq. (31) and its MPC, paper C's guidance).
"""
