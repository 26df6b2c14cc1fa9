"""What one agent has heard, per iteration: the agent node's input buffer, without ROS.

The node decodes each message and offers it here; the buffer says when an iteration's
inputs are complete (own pose, reading and range reading, and every neighbour's pose and
reading), and, through :meth:`InputBuffer.overdue`, when its own inputs are complete but a
neighbour has stayed silent too long.

Rules: the first value per iteration and source wins (duplicates are ignored); inputs of an
iteration already acted on are ignored; inputs stamped beyond the run are refused; at most
``max_pending`` iterations are held, the oldest dropped first (a flood of bogus stamps cannot
exhaust memory, and a run that jumps ahead after a link cut is still followed).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Iterations buffered at most.
MAX_PENDING = 64


class Refused(ValueError):
    """An input the buffer does not take (its text says why)."""


@dataclass
class Inputs:
    """What agent i has received for one iteration ``k`` (neighbours in slot order)."""

    k: int
    m: int
    d: int
    since: float
    x_self: FloatArray | None = None
    y_self: float | None = None
    proximity: FloatArray | None = None
    #: Each neighbour's position and reading as heard (None: not yet), in slot order.
    xs: list[FloatArray | None] = field(init=False)
    ys: list[float | None] = field(init=False)
    have_x: list[bool] = field(init=False)
    have_y: list[bool] = field(init=False)
    #: Inputs still to come: own pose, reading and range reading, each neighbour's two.
    missing: int = field(init=False)

    def __post_init__(self) -> None:
        # Plain lists and a count: the buffer is asked after every message whether the
        # iteration is complete, and a numpy reduction per question cost more than the
        # rest of the bookkeeping (an iteration of 6 neighbours: 17.6 → 13.5 µs). The
        # arrays the step takes are made once, when it takes them (x_nb, y_nb).
        self.xs = [None] * self.m
        self.ys = [None] * self.m
        self.have_x = [False] * self.m
        self.have_y = [False] * self.m
        self.missing = 3 + 2 * self.m

    @property
    def x_nb(self) -> FloatArray:
        """The neighbours' positions, (m, d); NaN for one not heard."""
        if all(self.have_x):
            return np.array(self.xs, dtype=np.float64).reshape(self.m, self.d)
        out = np.full((self.m, self.d), np.nan)
        for s, x in enumerate(self.xs):
            if x is not None:
                out[s] = x
        return out

    @property
    def y_nb(self) -> FloatArray:
        """The neighbours' readings, (m,); NaN for one not heard."""
        return np.array([math.nan if y is None else y for y in self.ys], dtype=np.float64)

    def own_complete(self) -> bool:
        return self.x_self is not None and self.y_self is not None and self.proximity is not None

    def complete(self) -> bool:
        return self.missing == 0


class InputBuffer:
    """See the module docstring.

    Args:
        agent_id: This agent.
        neighbours: Its neighbours, in the order of its desired displacements.
        d: Dimension.
        k_max: Last iteration of the run (None: unknown); later stamps are refused.
        max_pending: Iterations held at most.
        clock: Seconds, monotonic (the watchdog's time; tests pass their own).
    """

    def __init__(self, agent_id: int, neighbours: Sequence[int], d: int,
                 k_max: int | None = None, max_pending: int = MAX_PENDING,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.agent_id = agent_id
        self.slot = {j: s for s, j in enumerate(neighbours)}
        self.d = d
        self.k_max = k_max
        self.max_pending = max_pending
        self.clock = clock
        self.pending: dict[int, Inputs] = {}
        #: The last iteration acted on (-1: none yet).
        self.last_done = -1

    def _at(self, k: int, what: str, j: int | None = None) -> Inputs | None:
        """The inputs of iteration k, for an input (``what``, of agent ``j``) heard now.
        The text is only put together for a refusal: this runs for every message."""
        got = self.pending.get(k)
        if got is not None:  # pending: later than the last done and within the run
            return got
        if k <= self.last_done:
            return None  # stale or duplicate: that iteration is done
        if self.k_max is not None and k > self.k_max:
            of = "" if j is None else f" of agent {j}"
            raise Refused(f"{what}{of} for iteration {k}, beyond the run's {self.k_max}")
        if len(self.pending) >= self.max_pending:
            del self.pending[min(self.pending)]  # bounded: the oldest goes first
        got = self.pending[k] = Inputs(k, len(self.slot), self.d, self.clock())
        return got

    def _ready(self, got: Inputs) -> int | None:
        """One more input heard: k if that completes the iteration."""
        got.missing -= 1
        return got.k if got.missing == 0 else None

    def pose(self, j: int, k: int, x: FloatArray) -> int | None:
        """Offer agent j's pose of iteration k; returns k if that iteration is now complete.

        Raises:
            Refused: For an iteration beyond the run.
        """
        got = self._at(k, "pose", j)
        if got is None:
            return None
        if j == self.agent_id:
            if got.x_self is not None:
                return None  # first wins
            got.x_self = x
        else:
            s = self.slot[j]
            if got.have_x[s]:
                return None
            got.xs[s] = x
            got.have_x[s] = True
        return self._ready(got)

    def measurement(self, j: int, k: int, y: float) -> int | None:
        """Offer agent j's reading of iteration k (as :meth:`pose`)."""
        got = self._at(k, "measurement", j)
        if got is None:
            return None
        if j == self.agent_id:
            if got.y_self is not None:
                return None
            got.y_self = y
        else:
            s = self.slot[j]
            if got.have_y[s]:
                return None
            got.ys[s] = y
            got.have_y[s] = True
        return self._ready(got)

    def proximity(self, k: int, rel: FloatArray) -> int | None:
        """Offer the range reading of iteration k (as :meth:`pose`)."""
        got = self._at(k, "range reading")
        if got is None or got.proximity is not None:
            return None
        got.proximity = rel
        return self._ready(got)

    def take(self, k: int) -> Inputs:
        """The inputs of iteration k, to act on now; k and every earlier iteration are done."""
        got = self.pending[k]
        self.last_done = k
        for old in [kk for kk in self.pending if kk <= k]:
            del self.pending[old]
        return got

    def next_complete(self) -> int | None:
        """The oldest pending iteration if it is complete (it became so while another
        waited), else None."""
        k = min(self.pending, default=None)
        return k if k is not None and self.pending[k].complete() else None

    def lacking(self) -> str:
        """What the oldest pending iteration still lacks, in words ("nothing heard" when no
        input has come yet): the agent's heartbeat says it while it has not acted."""
        if not self.pending:
            return "nothing heard"
        k = min(self.pending)
        got = self.pending[k]
        gaps = [name for name, have in (("own pose", got.x_self is not None),
                                        ("own reading", got.y_self is not None),
                                        ("range reading", got.proximity is not None))
                if not have]
        for j, s in self.slot.items():
            gaps += [f"{what} of agent {j}" for what, have in (("pose", got.have_x[s]),
                                                                ("reading", got.have_y[s]))
                     if not have]
        return f"iteration {k} lacks " + (", ".join(gaps) if gaps else "nothing")

    def overdue(self, timeout: float) -> tuple[int, list[int]] | None:
        """The oldest pending iteration and its silent neighbours, when its own inputs are
        complete but some neighbour has been silent for ``timeout`` seconds."""
        if not self.pending:
            return None
        k = min(self.pending)
        got = self.pending[k]
        if not got.own_complete() or self.clock() - got.since < timeout:
            return None
        return k, [j for j, s in self.slot.items() if not (got.have_x[s] and got.have_y[s])]
