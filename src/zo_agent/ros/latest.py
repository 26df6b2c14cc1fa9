"""What one agent last heard, for real-time mode: the newest inputs, without ROS.

In real-time mode an agent does not wait for an iteration's inputs: its own timer fires and
it steps on the newest of what it holds. The node decodes each message and offers it here;
:meth:`LatestInputs.snapshot` gives what one step uses, with the stamp of every input, so
the step can be recomputed from a bag.

Rules:

* A pose and a reading count only as a pair of the same stamp (the field answers each pose
  with the reading at that pose): Λ needs where each reading was taken. Per source, the
  newest complete pair is kept; a newer pair replaces it, an older one is ignored. Poses
  wait at most ``MAX_PENDING`` stamps for their reading.
* The newest range reading is kept.
* Inputs older than ``max_age`` ticks, counted back from the newest tick heard on any input
  (the hub's time as this agent knows it), are stale: a stale neighbour is left out of the
  step (a missing value, as in lockstep); with a stale own pair or range reading there is no
  step.
* A "no reading" (NaN) pairs like any reading: the core treats it as a missing value.

Stamps are ticks: the hub's sensor ticks, k · period.
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from zo_msgs_py.topics import INPUT_LEFT_OUT

FloatArray = npt.NDArray[np.float64]

#: Poses per source waiting for their reading at most.
MAX_PENDING = 8
#: The stamp recorded for an input that was missing or stale (left out of the step).
NO_STAMP = INPUT_LEFT_OUT


@dataclass(frozen=True)
class Snapshot:
    """The inputs of one real-time step (neighbours in slot order, NaN where left out) and
    the tick each came from (``NO_STAMP`` where left out); ``tick`` is the newest tick heard,
    the step's own stamp."""

    tick: int
    x_self: FloatArray
    y_self: float
    x_nb: FloatArray
    y_nb: FloatArray
    proximity: FloatArray
    stamp_self: int
    stamp_proximity: int
    stamp_nb: tuple[int, ...]


class LatestInputs:
    """See the module docstring.

    Args:
        agent_id: This agent.
        neighbours: Its neighbours, in the order of its desired displacements.
        d: Dimension.
        max_age: Inputs older than this many ticks are stale.
    """

    def __init__(self, agent_id: int, neighbours: Sequence[int], d: int, max_age: int) -> None:
        if max_age < 0:
            raise ValueError(f"max_age must be ≥ 0 ticks, got {max_age!r}")
        self.agent_id = agent_id
        self.neighbours = list(neighbours)
        self.d = d
        self.max_age = max_age
        self.sources = [agent_id, *self.neighbours]
        self._poses: dict[int, dict[int, FloatArray]] = {j: {} for j in self.sources}
        self._readings: dict[int, dict[int, float]] = {j: {} for j in self.sources}
        #: Per source, the newest complete pair: (tick, x, y).
        self.pairs: dict[int, tuple[int, FloatArray, float]] = {}
        self._proximity: tuple[int, FloatArray] | None = None
        #: The newest tick heard on any input.
        self.now = -1

    def _heard(self, k: int) -> None:
        self.now = max(self.now, k)

    def _pair(self, j: int, k: int) -> None:
        x = self._poses[j].get(k)
        y = self._readings[j].get(k)
        if x is None or y is None:
            return
        held = self.pairs.get(j)
        if held is None or k > held[0]:
            self.pairs[j] = (k, x, y)
        for waiting in (self._poses[j], self._readings[j]):
            for old in [kk for kk in waiting if kk <= k]:
                del waiting[old]

    @staticmethod
    def _bounded(waiting: dict, k: int, value: object) -> None:  # type: ignore[type-arg]
        if k in waiting:
            return  # first wins
        if len(waiting) >= MAX_PENDING:
            del waiting[min(waiting)]
        waiting[k] = value

    def _newer(self, j: int, k: int) -> bool:
        held = self.pairs.get(j)
        return held is None or k > held[0]

    def pose(self, j: int, k: int, x: FloatArray) -> None:
        """Agent j's pose of tick k."""
        self._heard(k)
        if self._newer(j, k):
            self._bounded(self._poses[j], k, x)
            self._pair(j, k)

    def measurement(self, j: int, k: int, y: float) -> None:
        """Agent j's reading of tick k."""
        self._heard(k)
        if self._newer(j, k):
            self._bounded(self._readings[j], k, y)
            self._pair(j, k)

    def proximity(self, k: int, rel: FloatArray) -> None:
        """This agent's range reading of tick k."""
        self._heard(k)
        if self._proximity is None or k > self._proximity[0]:
            self._proximity = (k, rel)

    def _fresh(self, k: int) -> bool:
        return self.now - k <= self.max_age

    def snapshot(self) -> Snapshot | None:
        """The newest inputs for a step now, or None while the own pair or the range
        reading is missing or stale."""
        own = self.pairs.get(self.agent_id)
        prox = self._proximity
        if own is None or prox is None or not (self._fresh(own[0]) and self._fresh(prox[0])):
            return None
        m = len(self.neighbours)
        x_nb = np.full((m, self.d), np.nan)
        y_nb = np.full(m, np.nan)
        stamps = [NO_STAMP] * m
        for s, j in enumerate(self.neighbours):
            got = self.pairs.get(j)
            if got is not None and self._fresh(got[0]):
                stamps[s], x_nb[s], y_nb[s] = got
        return Snapshot(self.now, own[1], own[2], x_nb, y_nb, prox[1], own[0], prox[0],
                        tuple(stamps))


class EmulatedNetwork:
    """Input delay and loss emulated in the receiver (for a kernel without ``tc netem``).

    :meth:`send` drops a message with probability ``loss`` (a generator seeded by ``seed``)
    or holds it; :meth:`deliver` hands over every held message that arrived at least
    ``delay`` seconds ago, in arrival order. With neither, :meth:`send` hands over at once.

    Args:
        delay: Seconds each message is held.
        loss: Probability that a message is lost.
        seed: Seed of the loss draws.
        clock: Monotonic seconds (tests pass their own).
    """

    def __init__(self, delay: float, loss: float, seed: Sequence[int] | int,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.delay, self.loss, self.clock = delay, loss, clock
        self.rng = np.random.default_rng(seed)
        self.held: deque[tuple[float, Callable[..., None], tuple[object, ...]]] = deque()
        #: Messages lost so far.
        self.lost = 0

    def send(self, deliver: Callable[..., None], *args: object) -> None:
        if self.loss > 0 and float(self.rng.random()) < self.loss:
            self.lost += 1
            return
        if self.delay <= 0:
            deliver(*args)
            return
        self.held.append((self.clock(), deliver, args))

    def deliver(self) -> None:
        now = self.clock()
        while self.held and now - self.held[0][0] >= self.delay:
            _, fn, args = self.held.popleft()
            fn(*args)
