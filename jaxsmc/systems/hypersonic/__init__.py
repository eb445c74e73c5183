"""Paper B's hypersonic vehicle under an evasion manoeuvre, in one folder: the attitude dynamics
with its atmosphere and aerodynamics (``plant``), the designs bound to it (FANNC, ANNC, MRAC:
``controllers``) and the three uncertainty cases with their dispersions (``scenarios``).

``from jaxsmc.systems import hypersonic as hv`` gives the plant's public names.
"""

from jaxsmc.systems.hypersonic import plant
from jaxsmc.systems.hypersonic.plant import *  # noqa: F403 - the plant's public names

__all__ = plant.__all__
