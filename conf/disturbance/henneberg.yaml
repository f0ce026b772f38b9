# No paper disturbance goes with this graph: f = 0 (add terms with disturbance.agents=...).
defaults:
  - none
  - _self_
