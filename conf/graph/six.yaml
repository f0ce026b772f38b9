# Paper, Section 5: 6 agents in 2D with the paper's initial positions q_i(0).
# The paper gives no edges or shape. Chosen: a Henneberg (type I) triangle strip, 9 = 2n-3 edges,
# whose target is four equilateral triangles of side 300 (1-based agents):
#   1-2-3, 1-2-4, 1-3-6, 3-6-5. The initial positions have the same chirality as the target.
defaults:
  - /schema/framework_schema@_here_   # the typed schema of this group (flockgp/cli/configs.py)
  - _self_
_target_: flockgp.graphs.framework
name: six
dim: 2
edges: [[0, 1], [0, 2], [1, 2], [0, 3], [1, 3], [0, 5], [2, 5], [4, 5], [2, 4]]
shape:
  - [0.0, 0.0]
  - [300.0, 0.0]
  - [150.0, 259.8076211353316]
  - [150.0, -259.8076211353316]
  - [0.0, 519.6152422706632]
  - [-150.0, 259.8076211353316]
q0: [[450.0, 200.0], [510.0, 100.0], [590.0, 300.0], [450.0, 0.0], [250.0, 650.0], [265.0, 400.0]]
# Paper silent on v0: a small common drift plus a per-agent disagreement.
v0: [[10.0, 0.0], [5.0, 5.0], [0.0, 10.0], [10.0, 5.0], [-5.0, 5.0], [0.0, 0.0]]
check_rank: auto
