# Paper, Section 5: 4 agents in 3D with the paper's initial positions; complete graph K4
# (|E| = 3n-6 = 6). Paper silent on the shape: a regular tetrahedron of side 300,
# vertices (+-s, +-s, +-s) with an even number of minus signs, s = 300 / (2 sqrt 2).
defaults:
  - /schema/framework_schema@_here_   # the typed schema of this group (flockgp/cli/configs.py)
  - _self_
_target_: flockgp.graphs.framework
name: tetra
dim: 3
edges: [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
shape:
  - [106.06601717798213, 106.06601717798213, 106.06601717798213]
  - [106.06601717798213, -106.06601717798213, -106.06601717798213]
  - [-106.06601717798213, 106.06601717798213, -106.06601717798213]
  - [-106.06601717798213, -106.06601717798213, 106.06601717798213]
q0: [[100.0, 0.0, 0.0], [0.0, 0.0, 200.0], [0.0, -300.0, 0.0], [100.0, 0.0, -300.0]]
# Paper silent on v0: each agent starts along one axis (a velocity disagreement to remove).
v0: [[10.0, 0.0, 0.0], [0.0, 10.0, 0.0], [0.0, 0.0, 10.0], [0.0, 0.0, 0.0]]
check_rank: auto
