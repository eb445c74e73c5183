"""jaxsmc: JAX batch simulation of sliding-mode control for Monte-Carlo robustness studies.

    import jaxsmc as js
    sc = js.scenarios.get("flexarm-regulation", controller="asosmc")
    tr = js.simulate(sc)
    mc = js.monte_carlo(sc, n=1024, seed=0)
"""

__version__ = "0.1.0"

from jaxsmc import scenarios  # noqa: E402
from jaxsmc.montecarlo import MonteCarloResult, monte_carlo  # noqa: E402
from jaxsmc.sim.rollout import Trajectory, rollout, simulate  # noqa: E402
from jaxsmc.sim.scenario import Scenario  # noqa: E402

__all__ = [
    "__version__", "scenarios", "Scenario", "simulate", "rollout", "Trajectory",
    "monte_carlo", "MonteCarloResult",
]
