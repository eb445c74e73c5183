"""Paper D's two-link flexible manipulator, in one folder: the dynamics (``plant``), its SMC,
super-twisting and adaptive designs (``controllers``), the MPC (``mpc``) and the regulation and
tracking scenarios with their dispersion (``scenarios``).

``from jaxsmc.systems import flexible_arm as fa`` gives the plant's public names.
"""

from jaxsmc.systems.flexible_arm import plant
from jaxsmc.systems.flexible_arm.plant import *  # noqa: F403 - the plant's public names

__all__ = plant.__all__
