"""The lockstep, without ROS: x_{k+1} = x_k + u_k once every agent's command of k is heard.

The hub wires it to its topics: it offers each decoded command (:meth:`Lockstep.offer`),
asks on its timer whether the iteration has waited too long (:meth:`Lockstep.overdue`), and
publishes the next iteration when :meth:`Lockstep.advance` says so.

Rules: only a command of the current iteration counts, once per agent (stale, early and
duplicate commands are ignored, never double-counted); a command longer than ``max_step``
or not finite is refused and does not count as heard. An agent that misses the timeout
becomes *absent*: it is held in place (u = 0) and no longer waited for, until any command
of it arrives again, from which iteration on it is waited for again.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


class Refused(ValueError):
    """A command that does not count as heard (its text says why)."""


@dataclass(frozen=True)
class Offered:
    """What one command did: ``rejoined`` (its agent was absent), ``complete`` (every
    agent not absent is now heard: advance)."""

    rejoined: bool = False
    complete: bool = False


#: The four answers, made once: the hub offers every command (a frozen dataclass costs
#: about 1.5 µs to make, a lookup 0.1 µs).
_OFFERED = {(r, c): Offered(r, c) for r in (False, True) for c in (False, True)}


class Lockstep:
    """See the module docstring.

    Args:
        x0: Initial positions, (n, d).
        iterations: K: iterations 0..K−1 are stepped, then the run is final.
        max_step: Longest accepted ‖u‖.
        clock: Monotonic seconds (tests pass their own).
    """

    def __init__(self, x0: npt.ArrayLike, iterations: int, max_step: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.x: FloatArray = np.array(x0, dtype=np.float64)
        self.n, self.d = self.x.shape
        self.iterations = iterations
        self.max_step = max_step
        self.clock = clock
        #: Iteration in progress; −1 before the start.
        self.k = -1
        self.u = np.zeros((self.n, self.d))
        self.have = np.zeros(self.n, bool)
        #: Agents heard in this iteration (the True entries of ``have``).
        self.heard = 0
        self.absent: set[int] = set()
        #: Agent-iterations held in place so far.
        self.held = 0
        self.sent_at = 0.0

    @property
    def final(self) -> bool:
        """Whether every iteration has been stepped (x holds the final positions)."""
        return self.k >= self.iterations

    def begin(self, k: int) -> None:
        """Iteration k's poses are out: wait for its commands from now on."""
        self.k = k
        self.u[:] = 0.0
        self.have[:] = False
        self.heard = 0
        self.sent_at = self.clock()

    def offer(self, i: int, k: int, u: FloatArray) -> Offered:
        """Agent i's command u of iteration k.

        Raises:
            Refused: If ‖u‖ is not finite or exceeds ``max_step``.
        """
        # hypot of the floats: 0.2 µs against 1.4 µs for np.linalg.norm of a 2-vector, and
        # max_step has room for the rounding in which the two may differ.
        norm = math.hypot(*u.tolist())
        if not (math.isfinite(norm) and norm <= self.max_step):
            raise Refused(f"iteration {k}: command of agent {i} has |u| = {norm:.6g} "
                          f"(max {self.max_step:.6g})")
        rejoined = i in self.absent
        self.absent.discard(i)  # alive again: waited for from now on
        if k != self.k or self.have[i] or self.final:
            return _OFFERED[rejoined, False]
        self.u[i] = u
        self.have[i] = True
        self.heard += 1
        # Complete when every agent is heard or absent: the two never overlap (only an
        # agent not heard becomes absent, and any command of it ends that), so a count
        # does, where a scan of all n per command made an iteration O(n²).
        return _OFFERED[rejoined, self.complete]

    def overdue(self, timeout: float, spared: Collection[int] = ()) -> list[int] | None:
        """The agents silent for ``timeout`` seconds in this iteration, now absent; None while
        the iteration has not waited that long. Agents in ``spared`` are still waited for
        (see :attr:`complete`)."""
        if self.k < 0 or self.final or self.clock() - self.sent_at <= timeout:
            return None
        silent = [i for i in range(self.n)
                  if not self.have[i] and i not in self.absent and i not in spared]
        self.absent.update(silent)
        return silent

    def wait_for_all(self) -> None:
        """Wait for every agent again from this iteration on, the absent ones too: what
        kept them silent is mended (the field answers again, and so they all can step)."""
        self.absent.clear()

    @property
    def complete(self) -> bool:
        """Whether every agent is heard or absent in this iteration."""
        return self.heard + len(self.absent) == self.n

    def unheard(self) -> list[int]:
        """The agents neither heard nor absent in this iteration."""
        return [i for i in range(self.n) if not self.have[i] and i not in self.absent]

    def advance(self) -> int:
        """x_{k+1} = x_k + u_k (u = 0 for whoever was not heard); returns k + 1."""
        held = ~self.have
        self.held += int(np.count_nonzero(held))
        self.u[held] = 0.0
        self.x = self.x + self.u
        return self.k + 1
