"""Paper A's eight-engine launch vehicle, in one folder: the attitude dynamics (``plant``), the
engines with their faults as data (``engines``), the wind and sloshing disturbance
(``disturbance``) and the scenarios with their dispersion and default gains (``scenarios``).

``from jaxsmc.systems import launch_vehicle as lv`` gives the plant's public names:
``lv.FaultSchedule.of(lv.stuck("core3", onset=15.0))``.
"""

from jaxsmc.systems.launch_vehicle import plant
from jaxsmc.systems.launch_vehicle.plant import *  # noqa: F403 - the plant's public names

__all__ = plant.__all__
