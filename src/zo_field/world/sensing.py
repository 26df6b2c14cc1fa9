"""The range-sensor model: what each agent senses of the others.

One function, used by the hub (which publishes it on ``/agent_i/proximity``) and by the
reference simulator, so both give an agent the same relative positions.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def sensed_relative(x: FloatArray, i: int, radius: float) -> FloatArray:
    """What agent i's range sensor reports: x_k − x_i of every other agent within
    ``radius``, in agent-index order, shape (s, d)."""
    rel = x - x[i]
    dist = np.linalg.norm(rel, axis=1)
    mask = dist <= radius
    mask[i] = False
    return np.asarray(rel[mask])
