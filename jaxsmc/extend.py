"""Everything a module of one's own needs to add a system to jaxsmc, from one place.

A user's plant, controller and scenario import from here only (docs/extending.md,
notebooks/bring_your_own_plant.py), so they survive the next move of the package's rooms::

    from jaxsmc.extend import Controller, Dispersion, Plant, Scenario, Uncertain, register
    from jaxsmc.extend import pytree_dataclass, static_field, check_positive, switch, Switching

The names are the package's own (``jaxsmc.extend.Plant is jaxsmc.sim.system.Plant``): one
documented face, no second implementation.
"""

from jaxsmc.controllers import compose
from jaxsmc.controllers.error_system import ErrorSystem, OutputChain
from jaxsmc.controllers.switching import Switching, sig, switch, with_switching
from jaxsmc.metrics import (
    DEFAULT_METRICS,
    Chattering,
    ControlEffort,
    IntegralErrors,
    Lag,
    Metric,
    PeakError,
    SettlingTime,
)
from jaxsmc.pytree import (
    InputWarning,
    check_choice,
    check_finite,
    check_integer,
    check_nonnegative,
    check_positive,
    check_shape,
    pytree_dataclass,
    static_field,
    structure_field,
)
from jaxsmc.scenarios import Entry, register
from jaxsmc.sim.dispersion import Dispersion, Uncertain
from jaxsmc.sim.scenario import Scenario
from jaxsmc.sim.system import Clock, Controller, Plant, no_actuator

__all__ = [
    # the closed loop
    "Plant",
    "Controller",
    "Clock",
    "no_actuator",
    "Scenario",
    "compose",
    # what is uncertain, and the name it is run under
    "Dispersion",
    "Uncertain",
    "register",
    "Entry",
    # what a generic law reads of a plant, and the sign terms of a sliding-mode law
    "ErrorSystem",
    "OutputChain",
    "Switching",
    "switch",
    "sig",
    "with_switching",
    # metrics
    "Metric",
    "DEFAULT_METRICS",
    "IntegralErrors",
    "PeakError",
    "SettlingTime",
    "ControlEffort",
    "Chattering",
    "Lag",
    # frozen pytrees and their checks
    "pytree_dataclass",
    "static_field",
    "structure_field",
    "check_positive",
    "check_nonnegative",
    "check_finite",
    "check_shape",
    "check_choice",
    "check_integer",
    "InputWarning",
]
