# No paper disturbance goes with this graph: f = 0.
defaults:
  - none
  - _self_
