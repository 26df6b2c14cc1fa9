"""The interface's one unit convention: a command carries the velocity u/dt.

An agent's step u (a displacement per iteration) travels as ``TwistStamped.linear`` = u/dt,
so that every ROS tool reads a velocity; the hub integrates linear · dt. Pure numpy, used by
the converters, the simulator and the bag tools alike.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def velocity_command(u: npt.ArrayLike, dt: float) -> FloatArray:
    """The velocity u/dt an agent sends for a step u (``TwistStamped.linear``)."""
    return np.asarray(u, dtype=np.float64) / dt


def displacement(velocity: npt.ArrayLike, dt: float) -> FloatArray:
    """The step velocity · dt the hub integrates. ``displacement(velocity_command(u))`` is
    u up to rounding, so the simulator applies both, exactly as the distributed run does."""
    return np.asarray(velocity, dtype=np.float64) * dt
