# @package _global_
# The tetra preset at the paper's unit gains, k_v = k_e = 1, in nondimensional units: lengths in
# units of the desired distance d = 300 and times in seconds, so that d_k = 1. The closed loop
# q'' = -k_v L q' - k_e R(z)^T e + f is the same physical system in the paper's units with
# k_v = 1 /s and k_e = 1 / d^2 (e is a squared length), and its metrics are in the paper's units
# (tests/test_experiments.py checks the scaling against a simulation in nondimensional units).
# The default k_e = 2e-5 is the same law at a length unit of 1 / sqrt(2e-5) = 224.
# Data: the event-triggered policy (Umlauft and Hirche, TAC 2020), stopped at 15 s (Assumption
# 2). At these gains the flock's velocities keep changing after the `first` policy's budget is
# full (5 s), and the 4- and 6-agent flocks then leave their data (docs/results.md, "The paper's results,
# reproduced, at the paper's unit gains": learning only 2-6x better on |delta| there under
# `first`). The triangles keep `first`, under which they do better.
defaults:
  - tetra
  - override /gp/data: variance
  - _self_

controller:
  k_v: 1.0
  k_e: 1.1111111111111112e-05  # 1 / 300^2

gp:
  data:
    acquire_until: 15.0
