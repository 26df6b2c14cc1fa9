"""Formations and their validation (Assumption 1, non-degenerate directions)."""

from __future__ import annotations

import numpy as np
import pytest

from zo_field.world import shapes


@pytest.mark.parametrize(
    ("shape", "rings", "n", "d"),
    [("hexagon", 2, 6, 2), ("hexagon_centre", 2, 7, 2), ("lattice", 2, 19, 2),
     ("lattice", 3, 37, 2), ("lattice", 4, 61, 2), ("tetrahedron", 2, 4, 3),
     ("octahedron", 2, 6, 3)],
)
def test_named_shapes(shape: str, rings: int, n: int, d: int) -> None:
    f = shapes.build(shape, side=4.0, rings=rings)
    assert (f.n, f.dimension) == (n, d)
    for i in range(n):
        c = f.displacements(i)
        assert np.allclose(np.linalg.norm(c, axis=1), 4.0)
        for j, cij in zip(f.neighbours[i], c, strict=True):
            k = f.neighbours[j].index(i)
            assert np.allclose(f.displacements(j)[k], -cij)  # c_ji = −c_ij


def test_paper_formation_degrees() -> None:
    f = shapes.hexagon_centre()
    assert [len(nb) for nb in f.neighbours] == [6, 3, 3, 3, 3, 3, 3]


@pytest.mark.parametrize(
    ("positions", "edges", "message"),
    [
        ([[0, 0], [1, 0], [0, 1], [5, 5], [6, 5], [5, 6]],
         [[0, 1], [1, 2], [2, 0], [3, 4], [4, 5], [5, 3]], r"not connected: agents \[3, 4, 5\]"),
        ([[0, 0], [1, 0], [2, 0]], [[0, 1], [1, 2], [0, 2]], "agent 0's desired neighbour "
         "directions do not span"),
        ([[0, 0], [1, 0], [0, 1], [1, 1]], [[0, 1], [0, 2], [1, 3], [2, 3]],
         None),
        ([[0, 0], [1, 0], [0, 1]], [[0, 1], [0, 2]], "agent 1 has 1 neighbours, needs at least 2"),
        ([[0, 0], [0, 0], [0, 1]], [[0, 1], [1, 2], [0, 2]], "same desired position"),
    ],
)
def test_validation_names_the_agent(positions, edges, message) -> None:
    f = shapes.custom(positions, edges)
    if message is None:
        shapes.validate(f)
        return
    with pytest.raises(shapes.FormationError, match=message):
        shapes.validate(f)


def test_directed_graph_is_rejected() -> None:
    f = shapes.Formation("x", np.array([[0.0, 0], [1, 0], [0, 1]]), ((1, 2), (0, 2), (0,)))
    msg = "not undirected: 2 is a neighbour of agent 1 but not 1 of agent 2"
    with pytest.raises(shapes.FormationError, match=msg):
        shapes.validate(f)


def test_custom_rejects_bad_edges() -> None:
    with pytest.raises(shapes.FormationError, match=r"edge \[0, 5\] names an agent outside"):
        shapes.custom([[0, 0], [1, 0]], [[0, 5]])
    with pytest.raises(shapes.FormationError, match="self-loop"):
        shapes.custom([[0, 0], [1, 0]], [[1, 1]])
