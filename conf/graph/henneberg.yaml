# A random minimally rigid graph grown by Henneberg type-I additions, at a generic target shape
# with neighbours ~scale apart. q0 = shape + N(0, (spread*scale)^2), v0 ~ N(0, speed^2).
defaults:
  - /schema/henneberg_schema@_here_   # the typed schema of this group (flockgp/cli/configs.py)
  - _self_
_target_: flockgp.graphs.henneberg
n: 6         # agents; small: the law's slowest shape mode slows as the formation grows (docs: choices)
dim: 2       # 2 or 3
seed: 0      # of the graph, its shape and its initial state
scale: 300.0 # neighbours' distance in the target shape
spread: 0.3  # std of q0 about the shape, x scale
speed: 10.0  # std of each component of v0
growth:          # how each new vertex is placed
  _target_: flockgp.graphs.Growth
  jitter: 0.1      # apex jitter (x scale): keeps the shape generic
  candidates: 8    # random bases tried per added vertex; the most central apex wins
check_rank: auto
