# Paper, Section 5: 3 agents in 2D, complete graph (|E| = 2n-3 = 3).
# Paper is silent on the shape, initial positions and velocities. Chosen: an equilateral target
# of side 300 (the scale of the paper's disturbances) and a skewed initial triangle.
defaults:
  - /schema/framework_schema@_here_   # the typed schema of this group (flockgp/cli/configs.py)
  - _self_
_target_: flockgp.graphs.framework
name: triangle
dim: 2
edges: [[0, 1], [1, 2], [0, 2]]
shape: [[0.0, 0.0], [300.0, 0.0], [150.0, 259.8076211353316]]
q0: [[0.0, 0.0], [220.0, -60.0], [120.0, 200.0]]
v0: [[10.0, 0.0], [0.0, 10.0], [-5.0, -5.0]]
check_rank: auto
