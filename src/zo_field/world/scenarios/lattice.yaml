# A hexagonal lattice (rings 2: 19 agents; 3: 37; 4: 61) on the paper's field and path,
# from a random start in a box beside the path. The robustness sweeps of docs/robustness.md
# vary rings, seed, barrier, lambda rule and start (zo-sweep lattice --set formation.rings=2,3,4).
name: lattice
dimension: 2
seed: 0
iterations: 3000
dt: 0.1
formation:
  shape: lattice
  rings: 2
  side: 4.0
field:
  kind: quadratic
  Q: [[3.89, 0.45], [0.45, 5.86]]
  path: {kind: circle, centre: [0.0, 0.0], radius: 10.0, speed: 0.05}
algorithm:
  potential: additive
  weight: potential         # the paper's lambda rule crawls far from the source
initial:
  kind: random_box
  low: [-40.0, -40.0]
  high: [-15.0, -15.0]
  min_separation: 2.0
  assign: nearest           # slots by minimum total distance: no agent crosses the crowd
