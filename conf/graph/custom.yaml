# Everything from config: edges (0-based [i, j]), q0 (n x d), and either distances (one per
# edge) or a target shape (n x d). Example: a unit-free 2D triangle; override the keys.
_target_: flockgp.graphs.framework
name: custom
dim: 2
edges: [[0, 1], [1, 2], [0, 2]]
distances: [300.0, 300.0, 300.0]
shape: null
q0: [[0.0, 0.0], [250.0, 30.0], [100.0, 230.0]]
v0: null
check_rank: auto
