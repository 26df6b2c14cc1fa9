"""Formation shapes: desired positions, neighbour sets and desired displacements c_ij.

A :class:`Formation` holds, for n agents in d dimensions, the desired positions P
(shape (n, d)) and an undirected neighbour graph; c_ij = P_i − P_j, so that
γ_i = Σ_j ‖x_i − x_j − c_ij‖² vanishes exactly at any translate of P.

Shapes: ``hexagon`` (6, ring), ``hexagon_centre`` (7, ring with spokes, the paper's
formation), ``lattice`` (hexagonal lattice of 19, 37 or 61 agents: ``rings`` = 2, 3, 4),
``tetrahedron`` (4, d = 3), ``octahedron`` (6, d = 3), and ``custom``.

:func:`validate` checks Assumption 1 (undirected, connected, |N_i| ≥ d) and that every
agent's desired neighbour directions span R^d, naming the offending agent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Condition limit for an agent's desired neighbour directions (same as Λ's).
DIRECTION_COND_LIMIT = 1e4


class FormationError(ValueError):
    """A formation violates Assumption 1 or has degenerate neighbour directions."""


@dataclass(frozen=True)
class Formation:
    """Desired geometry and communication graph.

    Attributes:
        name: Shape name.
        positions: Desired positions P, shape (n, d).
        neighbours: neighbours[i] is the sorted tuple of agent i's neighbours.
    """

    name: str
    positions: FloatArray
    neighbours: tuple[tuple[int, ...], ...]

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])

    @property
    def dimension(self) -> int:
        return int(self.positions.shape[1])

    def displacements(self, i: int) -> FloatArray:
        """c_ij = P_i − P_j for j in neighbours[i], shape (|N_i|, d)."""
        nb = list(self.neighbours[i])
        return np.asarray(self.positions[i] - self.positions[nb], dtype=np.float64)

    def edges(self) -> list[tuple[int, int]]:
        """Undirected edges (i, j) with i < j."""
        return [(i, j) for i, nb in enumerate(self.neighbours) for j in nb if i < j]


def _from_distance(name: str, positions: FloatArray, side: float) -> Formation:
    """Neighbours = pairs at the nearest-neighbour distance ``side`` (to 1e-6)."""
    n = positions.shape[0]
    dist = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=2)
    adj = np.abs(dist - side) <= 1e-6 * side
    np.fill_diagonal(adj, False)
    nbs = tuple(tuple(int(j) for j in np.flatnonzero(adj[i])) for i in range(n))
    return Formation(name, positions, nbs)


def hexagon(side: float = 4.0) -> Formation:
    """Six agents on a regular hexagon of the given side, each with its two ring neighbours."""
    ang = np.arange(6) * math.pi / 3.0
    pos = side * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return _from_distance("hexagon", pos, side)


def hexagon_centre(side: float = 4.0) -> Formation:
    """The paper's formation: agent 0 at the centre, 1–6 on the hexagon; edges at ``side``."""
    ring = hexagon(side).positions
    pos = np.vstack([np.zeros((1, 2)), ring])
    return _from_distance("hexagon_centre", pos, side)


def lattice(rings: int, side: float = 4.0) -> Formation:
    """Hexagonal (triangular-lattice) patch: 1 + 3 rings (rings + 1) agents.

    rings = 2, 3, 4 give 19, 37, 61 agents; neighbours are lattice nearest neighbours.
    """
    if rings < 1:
        raise FormationError(f"lattice needs rings ≥ 1, got {rings}")
    pts = []
    for a in range(-rings, rings + 1):
        for b in range(-rings, rings + 1):
            if max(abs(a), abs(b), abs(a + b)) <= rings:
                pts.append((a + 0.5 * b, b * math.sqrt(3.0) / 2.0))
    pos = side * np.asarray(pts)
    order = np.lexsort((np.arctan2(pos[:, 1], pos[:, 0]), np.round(np.hypot(*pos.T), 9)))
    return _from_distance(f"lattice{rings}", pos[order], side)


def tetrahedron(side: float = 4.0) -> Formation:
    """Four agents on a regular tetrahedron (d = 3), each a neighbour of every other."""
    pos = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    pos *= side / (2.0 * math.sqrt(2.0))
    return _from_distance("tetrahedron", pos, side)


def octahedron(side: float = 4.0) -> Formation:
    """Six agents on a regular octahedron (d = 3); each has the four non-opposite vertices."""
    pos = np.vstack([np.eye(3), -np.eye(3)]) * side / math.sqrt(2.0)
    return _from_distance("octahedron", pos, side)


def custom(positions: npt.ArrayLike, edges: list[tuple[int, int]] | list[list[int]]) -> Formation:
    """A formation from explicit desired positions and undirected edges.

    Raises:
        FormationError: If an edge names an agent that does not exist or a self-loop.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2:
        raise FormationError(f"custom positions must be an n×d list, got shape {pos.shape}")
    n = pos.shape[0]
    nbs: list[set[int]] = [set() for _ in range(n)]
    for e in edges:
        if len(e) != 2:
            raise FormationError(f"edge {list(e)} must name two agents")
        i, j = int(e[0]), int(e[1])
        if not (0 <= i < n and 0 <= j < n):
            raise FormationError(f"edge {[i, j]} names an agent outside 0..{n - 1}")
        if i == j:
            raise FormationError(f"edge {[i, j]} is a self-loop")
        nbs[i].add(j)
        nbs[j].add(i)
    return Formation("custom", pos, tuple(tuple(sorted(s)) for s in nbs))


SHAPES = ("hexagon", "hexagon_centre", "lattice", "tetrahedron", "octahedron", "custom")


def validate(formation: Formation) -> None:
    """Check Assumption 1 and non-degenerate desired directions.

    Raises:
        FormationError: Naming the first agent that breaks a condition.
    """
    n, d = formation.n, formation.dimension
    if n < 2:
        raise FormationError(f"a formation needs at least 2 agents, got {n}")
    if not np.all(np.isfinite(formation.positions)):
        raise FormationError("desired positions must be finite")
    for i, nb in enumerate(formation.neighbours):
        for j in nb:
            if not 0 <= j < n:
                raise FormationError(f"agent {i} lists neighbour {j}, not in 0..{n - 1}")
            if j == i:
                raise FormationError(f"agent {i} lists itself as a neighbour")
            if i not in formation.neighbours[j]:
                raise FormationError(
                    f"graph is not undirected: {j} is a neighbour of agent {i} but not "
                    f"{i} of agent {j}"
                )
        if len(nb) < d:
            raise FormationError(f"agent {i} has {len(nb)} neighbours, needs at least {d}")
    seen = {0}
    frontier = [0]
    while frontier:
        i = frontier.pop()
        for j in formation.neighbours[i]:
            if j not in seen:
                seen.add(j)
                frontier.append(j)
    if len(seen) != n:
        missing = sorted(set(range(n)) - seen)
        raise FormationError(f"graph is not connected: agents {missing} cannot reach agent 0")
    for i in range(n):
        c = formation.displacements(i)
        norms = np.linalg.norm(c, axis=1)
        if np.any(norms <= 0.0):
            j = formation.neighbours[i][int(np.argmin(norms))]
            raise FormationError(f"agent {i} and neighbour {j} have the same desired position")
        v = c / norms[:, None]
        w = np.linalg.eigvalsh(v.T @ v)
        if w[0] < w[-1] / DIRECTION_COND_LIMIT:
            raise FormationError(
                f"agent {i}'s desired neighbour directions do not span R^{d} "
                f"(collinear or coplanar neighbours {list(formation.neighbours[i])})"
            )


def build(shape: str, side: float = 4.0, rings: int = 2) -> Formation:
    """A named shape (not ``custom``), validated.

    Raises:
        FormationError: For an unknown shape name.
    """
    makers = {
        "hexagon": lambda: hexagon(side),
        "hexagon_centre": lambda: hexagon_centre(side),
        "lattice": lambda: lattice(rings, side),
        "tetrahedron": lambda: tetrahedron(side),
        "octahedron": lambda: octahedron(side),
    }
    if shape not in makers:
        raise FormationError(f"unknown formation shape {shape!r}; known: {sorted(makers)}")
    f = makers[shape]()
    validate(f)
    return f
