# The paper's simulation (Section V), with the corrections listed in the README.
name: default
dimension: 2
seed: 0
iterations: 3000
dt: 0.1
formation:
  shape: hexagon_centre     # 7 agents, side s = 4
  side: 4.0
field:
  kind: quadratic
  Q: [[3.89, 0.45], [0.45, 5.86]]
  path: {kind: circle, centre: [0.0, 0.0], radius: 10.0, speed: 0.05}
algorithm:
  lambda0: 1.0
  phi_bound: 1.0
  sigma: square
  c: 100.0
  potential: additive      # barrier terms summed pairwise: forming does not move the group
  r_safe: 1.0
  barrier_margin: 1.5
  barrier_offset: 1.0
  sensing_radius: 4.0
  step_fraction: 0.45
initial:
  kind: random_box
  low: [-30.0, -30.0]
  high: [-10.0, -10.0]
  min_separation: 1.5
