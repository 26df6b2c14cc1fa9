# 3-D formations (tetrahedron: 4 agents, octahedron: 6) tracking the minimiser of a 3-D
# quadratic along a circle, from a random start in a box (zo-sweep polyhedra --set
# formation.shape=tetrahedron,octahedron).
name: polyhedra
dimension: 3
seed: 0
iterations: 3000
dt: 0.1
formation:
  shape: octahedron
  side: 4.0
field:
  kind: quadratic
  Q: [[3.0, 0.2, 0.0], [0.2, 4.0, 0.0], [0.0, 0.0, 5.0]]
  path: {kind: circle, centre: [0.0, 0.0, 0.0], radius: 10.0, speed: 0.05}
algorithm:
  potential: additive
  weight: potential
initial:
  kind: random_box
  low: [-30.0, -30.0, -10.0]
  high: [-10.0, -10.0, 10.0]
  min_separation: 2.0
