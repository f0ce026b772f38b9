# The triangle's default disturbance (graph=triangle alone): the cohesion set.
defaults:
  - cohesion
  - _self_
