"""The reference simulator and the numbers of a run.

:mod:`.simulator` runs every agent's core step centrally (the distributed run equals it);
:mod:`.metrics` summarises a run, simulated or read back from a bag.
"""

from zo_field.sim.metrics import first_stays, metrics, pairwise_min_distance, prop1_neighbourhoods
from zo_field.sim.simulator import (
    BATCH_METHODS,
    ENGINES,
    METHODS,
    TWO_POINT_MU,
    SimResult,
    certified_bound,
    method_params,
    simulate,
)

__all__ = ["BATCH_METHODS", "ENGINES", "METHODS", "TWO_POINT_MU", "SimResult",
           "certified_bound", "first_stays", "method_params", "metrics",
           "pairwise_min_distance", "prop1_neighbourhoods", "simulate"]
