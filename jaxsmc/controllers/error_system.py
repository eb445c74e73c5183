"""The error system a plant hands a generic sliding-mode law.

A reaching law sees a plant only through its sliding variable ``s`` (m,), the drift ``F`` and the
input gain ``G`` of

    ṡ = F + G u        (on the controller's nominal model),

and asks for the input that makes ṡ = −v for its reaching term v: u = G⁻¹(−F − v). Every law of
``jaxsmc.controllers`` is written once against it: first-order sliding mode (sign, sat, tanh;
explicit or implicit: ``smc.first_order``), super-twisting (``super_twisting.reaching``), and the
adaptive super-twisting of paper A. A system builds it from its own terms: paper A's eq. (9)
(``jaxsmc.systems.launch_vehicle.plant.error_system``), paper D's eq. (31)
(``jaxsmc.systems.flexible_arm.controllers.error_system``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

__all__ = ["ErrorSystem"]


@dataclasses.dataclass(frozen=True)
class ErrorSystem:
    """ṡ = F + G u at one sample: ``s`` the sliding variable, ``drift`` F and ``input(v)``, the
    input that makes ṡ = −v on the nominal model, u = G⁻¹(−F − v). The system applies its G⁻¹
    as it can (a closed form, a diagonal; never a general solve unless it must) and in the
    order of operations its results were recorded with. Built and used inside one controller
    step, so not a pytree."""

    s: Any
    drift: Any
    input: Callable[[Any], Any]
