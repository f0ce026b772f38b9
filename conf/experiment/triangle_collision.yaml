# @package _global_
# Paper, Section 5 (3 agents in 2D): the separation disturbance (agents 2 and 3) from initial
# conditions under which the nominal law collides, as the paper says it does, while learning
# keeps the agents apart. With the default triangle no collision occurs (docs/results.md, "The paper's
# results, reproduced"); these initial conditions were found by a seeded search over 3,072
# perturbed starts of triangle_separation (the nominal law's closest approach: agents 2 and 3,
# 10 units = 3% of d_k at t = 2.2 s, from 98 units apart at t = 0). Runs learning with `known`
# and `nominal` beside it, as the other presets.
defaults:
  - override /graph: triangle
  - override /disturbance: separation
  - override /controller: learning

graph:
  q0: [[38.1, -69.0], [226.8, 147.1], [213.5, 50.2]]
  v0: [[10.6, -9.7], [40.3, 27.9], [18.1, -33.6]]

compare: [known, nominal]
